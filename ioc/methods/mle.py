"""Maximum likelihood (docs/design.md §3.8): the errors-in-variables estimate of the cost from the samples.

The data model is :mod:`ioc.equations.likelihood`'s: each trajectory the exact LQR closed loop from
its own initial state (the probe modelled between samples by its hold; discrete time, the
difference equation), every recorded channel (each state, each input, the utility; per trajectory)
that loop's samples plus white Gaussian noise of its own unknown level. The likelihood is
maximised over the cost, the initial states, ``A`` and ``B`` (when no system is given, or with
``estimate_system=True``) and the noise levels; the levels are profiled out, leaving

    -2 log L = Σ_c N_c log(RSS_c / N_c)     (+ const)

over the channels ``c`` with ``N_c`` samples and residual sum of squares ``RSS_c``. Where the noise estimate
reads a channel's noise as AR(1) (coefficient φ, :attr:`ioc.statistics.noise.NoiseModel.phi_x` …), that
channel's residuals and Jacobian rows are whitened along time within each trajectory first
(:func:`ioc.core.linalg.ar1_whiten`), and ``-2 log L`` gains the transform's ``Σ log(1 - φ²)``: the same
fit, by generalised least squares (docs/design.md §3.8). The Riccati
(CARE / DARE) condition is eliminated: ``K`` is the LQR gain of the current ``(S, R)``.

The iteration is Gauss–Newton on that profiled likelihood (each step a weighted least squares
with the current levels, a backtracking line search on ``-2 log L``), started from the best convex
answer (``sdp``, ``oneshot``, ``utility-ls``: whichever applies and fits the data best). It stops by
the likelihood's own test: when the step's predicted gain in ``log L`` falls below ``tol`` (1e-6
by default: far below one unit, the likelihood's statistical resolution). Its Jacobian is
:func:`ioc.equations.likelihood.jacobian`'s, exact: the Riccati condition differentiated by the
implicit function theorem, the step's exponential by Van Loan's block exponential.

Without utility only the gain is determined: ``tr(R)`` is held at the start's (the scale), and a
family of costs beyond the scale is refused (:class:`~ioc.errors.NotIdentifiableError`).

``cross=True``: the cost ``x'Sx + 2x'Nu + u'Ru`` (docs/design.md §3.7), ``vec N`` among the cost's
parameters, ``K`` python-control's gain with ``N``, the utility's model ``+ 2x'Nu``; the start is the
convex methods' fits with the same option. With ``N`` free any stabilising gain is optimal for some cost,
so without utility the fit is refused by name; ``cross="minimal"`` (a member of a family the data leave
open) is refused too, since the likelihood has no member rule. The block ``[[S, N], [N', R]]`` is kept
in the cone through its Schur complement ``S - NR⁻¹N'``.

``offset=True`` (:func:`ioc.fit`'s): the data come in deviations from the operating point that
:func:`ioc.statistics.offset.operating_point` estimates, and what is left of the point (and the
utility's constant) is fitted with the cost, as the likelihood's nuisance: the point's estimate is
then the likelihood's, far more precise than the windows' regression (docs/design.md §3.7), and
``ioc.fit`` adds the correction to ``x_ref``, ``u_ref``.

``uncertainty="fisher"`` is the inverse of the observed Fisher information at the optimum, the
nuisance profiled out (a Schur complement): the Cramér–Rao covariance at the estimate, which trusts the
noise model. ``"auto"`` takes that information as the bread of a cluster sandwich over runs of
consecutive samples (:data:`CLUSTER_SPAN`, :func:`ioc.equations.likelihood.information_influences`),
whose meat is the whitened residuals' own: it holds where the model's noise is not the data's (an AR(1)
coefficient read off, a level that follows the signal). Where they differ: docs/design.md §3.8.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..core.linalg import ar1_whiten, eig_floor, sym, unvech
from ..core.riccati import lqr
from ..equations import likelihood as lk
from ..equations.identifiability import undetermined_with_cross
from ..errors import ConvergenceWarning, InputError, IOCError, NotIdentifiableError, SolverError, warning_text
from ..result import IOCResult
from ..statistics.noise import LOCAL_ORDER_BIAS, robust_rms
from . import options as opt
from .problem import Method

__all__ = ["METHOD", "profiled", "residual_levels"]

#: Backtracking halvings of one Gauss–Newton step before the iteration gives up.
HALVINGS = 30
_EPS = np.finfo(float).eps


def _step_done(history: list, f: float, gain: float, delta, theta, p: int, tol: float) -> bool:
    """Record a Gauss–Newton step; the likelihood's own stopping test: its predicted gain in ``log L``
    (``gain / 2``) at most ``tol``, or a step at rounding. ``p``: the cost's parameters, whose relative
    step is the answer's own accuracy."""
    history.append({"objective": f, "predicted_gain": 0.5 * gain,
                    "cost_step": float(np.linalg.norm(delta[:p]) / max(np.linalg.norm(theta[:p]), 1e-300))})
    return 0.5 * gain <= tol or np.linalg.norm(delta) <= 1e-13 * np.linalg.norm(theta)


def _backtrack(lay, theta, delta, f: float, evaluate, rounding: bool = False):
    """``(trial, evaluate(trial))`` of the longest halving of ``delta`` that lowers ``f``, or None.

    ``evaluate(trial)`` returns a tuple whose first entry is the objective. ``S`` stays in the cone
    (:func:`_psd`): a singular ``S`` is the optimum on its face. ``rounding``: give up once the halved
    step is below the rounding of ``theta`` (the certificate's restart, which reads the answer alone: a
    decrease found further down is the objective's own rounding, and moves the answer by none).
    """
    t = 1.0
    smallest = _EPS * np.linalg.norm(theta) if rounding else 0.0
    size = np.linalg.norm(delta)
    for _ in range(HALVINGS):
        if t * size < smallest:
            return None
        trial = _psd(lay, theta + t * delta)
        out = evaluate(trial)
        if out[0] < f:
            return trial, out
        t *= 0.5
    return None


def profiled(r: np.ndarray, index: np.ndarray, sizes: np.ndarray, floor: np.ndarray) -> tuple:
    """``(-2 log L, σ per channel)`` of residuals ``r`` with each channel's level profiled out.

    ``floor``: each channel's least level (the model's own accuracy, :data:`~ioc.equations.likelihood.NOISE_FLOOR`
    of its RMS), so that noise-free data leave the likelihood bounded.
    """
    rss = np.bincount(index, weights=r * r, minlength=sizes.size)
    var = np.maximum(rss / sizes, floor ** 2)
    return float(np.sum(sizes * np.log(var))), np.sqrt(var)


def residual_levels(des, r: np.ndarray) -> tuple:
    """``(level, noise)`` of each channel's residuals ``r`` (in the order of :meth:`Design.channel_sizes`).

    ``level``: their robust RMS (the mean of local median squares, :func:`ioc.statistics.noise.robust_rms`).
    ``noise``: the same of their unit-norm first differences, the white noise in them. A misfit of the
    model is smooth on the sampling scale: it is in ``level`` and not in ``noise``. Both read the same
    local scales, so that heavy tails and a noise level that follows the signal move them alike.
    Noise correlated between samples is smooth too, and reads as a misfit (docs/design.md §3.8).
    """
    level, noise = [], []
    for e in np.split(r, np.cumsum(des.channel_sizes())[:-1]):
        level.append(float(robust_rms(e)))
        noise.append(float(robust_rms(np.diff(e) / np.sqrt(2.0)) / np.sqrt(LOCAL_ORDER_BIAS[1])) if e.size > 2
                     else level[-1])
    return np.array(level), np.array(noise)


def _colour(problem, des):
    """Each track's AR(1) noise coefficients (set on ``des``'s tracks): the noise estimate's, per channel.

    They are read from the data's divided differences (:func:`ioc.statistics.noise.coloured_noise`), not from
    the likelihood's residuals: a misfit smooth on the sampling scale would read as noise correlated over
    long and be whitened away, and the residuals' test (:func:`residual_levels`) then miss it. Returns the
    coefficients per trajectory (``{"x", "u", "xi"}``) for the diagnostics, or None where all are 0.
    """
    noise = problem.noise()
    if noise.phi_x is None or not (noise.phi_x.any() or noise.phi_u.any() or noise.phi_xi.any()):
        return None
    for i, tr in enumerate(des.tracks):
        tr.phi = np.r_[noise.phi_x[i], noise.phi_u[i], noise.phi_xi[i]]
    return {"x": noise.phi_x.tolist(), "u": noise.phi_u.tolist(), "xi": noise.phi_xi.tolist()}


def _candidates(problem, system, cross: bool = False):
    """``[(name, S, R, N)]``: the convex answers that apply to these data (their failures skipped).

    ``system``: the given one, or (model-free) the one the data's window rows identify, for ``sdp``;
    ``cross``: their fits with a cross term (``N`` None without).
    """
    from .oneshot import METHOD as ONESHOT
    from .sdp import METHOD as SDP
    from .utility_ls import METHOD as UTILITY_LS

    identified = system is not problem.system
    out, notes = [], []
    for spec in (SDP, ONESHOT, UTILITY_LS):
        name = spec.name + (" (at the identified A, B)" if spec is SDP and identified else "")
        try:
            opts = spec.validate(({} if problem.dataset.has_utility or spec is UTILITY_LS
                                  else {"normalize": "trace"}) | ({"cross": True} if cross else {}))
            sub = dataclasses.replace(problem, method=spec.name, options=opts, callback=None,
                                      system=system if spec is SDP else problem.system)
            res = spec.solve(sub)
            S, R = sym(np.asarray(res.S, float)), sym(np.asarray(res.R, float))
            if not (np.isfinite(S).all() and np.isfinite(R).all()) or np.linalg.eigvalsh(R).min() <= 0:
                raise SolverError("non-finite S or R not positive definite")
            N = np.asarray(res.N, float).reshape(S.shape[0], R.shape[0]) if cross and res.N is not None else None
            if cross and (N is None or not np.isfinite(N).all()):
                raise SolverError("no finite cross weight N")
            out.append((name, eig_floor(S)[0] if N is None else S, R, N))
        except (IOCError, ValueError, np.linalg.LinAlgError, ZeroDivisionError, FloatingPointError) as exc:
            notes.append(f"{name}: {' '.join(str(exc).split())[:120]}")
    return out, notes


class _Model:
    """The likelihood of one problem, or of one block of its trajectories: its design, layout and fixed system.

    ``utility``: whether the whole data measure the utility (else ``tr(R)`` is held in every block).
    """

    def __init__(self, problem, model_free, des, utility, cross=False, offset=False):
        self.des = des
        self.lay = lk.Layout(problem.n, problem.m, len(self.des.tracks), model_free, cross=cross, offset=offset)
        self.system = problem.system
        self.y = lk.observations(self.des)
        self.index = lk.channel_index(self.des)
        self.sizes = np.array(self.des.channel_sizes(), float)
        rms = np.sqrt(np.bincount(self.index, weights=self.y ** 2, minlength=self.sizes.size) / self.sizes)
        self.rms = rms
        self.floor = lk.NOISE_FLOOR * np.maximum(rms, np.finfo(float).tiny)
        # AR(1) noise along time (the noise estimate's φ per channel): residuals and Jacobian whitened, GLS
        self.colour = self.des.colour()
        # -2 log of the whitening's Jacobian determinant: the likelihood of the raw samples, not of the whitened
        self.logdet = 0.0 if self.colour is None else float(np.sum(np.log1p(-np.where(
            self.colour[1], 0.0, self.colour[0]) ** 2)))
        self.constraint = None if utility else np.concatenate(
            [lk.scale_constraint(self.lay), np.zeros(self.lay.size - self.lay.cost.stop)])

    def white(self, A):
        """Rows of ``A`` (residuals, Jacobian columns) whitened along time under the channels' AR(1) noise."""
        return A if self.colour is None else ar1_whiten(A, *self.colour)

    def objective(self, theta):
        """``(-2 log L, residuals, σ)`` or ``(inf, None, None)`` where the cost has no stabilising LQR gain.

        The residuals are whitened along time (:meth:`white`; as measured where the noise is white), ``σ``
        each channel's level."""
        S, R, _, A, B = self.lay.unpack(theta)
        if np.linalg.eigvalsh(R).min() <= 0:
            return np.inf, None, None
        S = _schur(self.lay, theta, S, R)  # with a cross term the block's cone: its Schur complement ⪰ 0
        if np.linalg.eigvalsh(S).min() < -1e-12 * max(np.abs(S).max(), 1.0):
            return np.inf, None, None
        try:
            with np.errstate(all="ignore"):
                r = self.y - lk.means(self.des, self.lay, theta, self.system)[0]
        except (IOCError, np.linalg.LinAlgError, ValueError):
            return np.inf, None, None
        if not np.isfinite(r).all():
            return np.inf, None, None
        r = self.white(r)
        f, sigma = profiled(r, self.index, self.sizes, self.floor)
        return f + self.logdet, r, sigma


def _gauss_newton(model, theta, tol, max_iter, progress, rounding=False):
    """Maximise the profiled likelihood from ``theta``.

    Returns ``(theta, f, residuals, σ, iterations, converged, stalled, history, step)``; ``stalled``: the line
    search found no decrease before the stopping test; ``step``: the Gauss–Newton step left at the returned
    ``theta`` when converged (else None). ``rounding``: :func:`_backtrack`'s.
    """
    f, r, sigma = model.objective(theta)
    if not np.isfinite(f):
        raise SolverError("mle: the starting cost has no stabilising LQR gain", status="bad-start")
    lay = model.lay
    history = []
    converged = stalled = False
    it, left = 0, None
    for it in range(1, max_iter + 1):
        progress(it, max_iter, f"-2 log L = {f:.6g}")
        w = 1.0 / sigma[model.index]
        J = model.white(lk.jacobian(model.des, lay, theta, model.system)) * w[:, None]
        rw = r * w
        # the scale (without utility) and, where S is singular, its face of the PSD cone are held
        rows = [] if model.constraint is None else [model.constraint[None, :]]
        rows.append(_face_rows(lay, theta))
        U = _null_space(np.vstack(rows))
        Jr = J if U is None else J @ U
        norms = np.linalg.norm(Jr, axis=0)
        norms = np.where(norms > 0, norms, 1.0)
        step, *_ = np.linalg.lstsq(Jr / norms, rw, rcond=1e-12)
        step = step / norms
        gain = float(rw @ (Jr @ step))  # predicted decrease of the weighted squares: twice the gain in log L
        delta = step if U is None else U @ step
        if _step_done(history, f, gain, delta, theta, lay.cost.stop, tol):
            converged, left = True, delta
            break
        found = _backtrack(lay, theta, delta, f, model.objective, rounding)
        if found is None:
            # no decrease along the Gauss–Newton direction: at the optimum to the arithmetic (the
            # differences' and the model's own accuracy) when the step left is that small
            converged = np.linalg.norm(delta) <= 1e-6 * np.linalg.norm(theta)
            stalled = not converged
            left = delta if converged else None
            break
        theta, (f, r, sigma) = found
    return theta, f, r, sigma, it, converged, stalled, history, left


def _schur(lay, theta, S, R):
    """``S``, or with a cross term the Schur complement ``S - NR⁻¹N'`` (the block ``⪰ 0`` exactly when it is)."""
    N = lay.cross_weight(theta)
    return S if N is None else sym(S - N @ np.linalg.solve(R, N.T))


def _psd(lay, theta):
    """``theta`` with its ``S`` (with a cross term: its Schur complement) projected onto the PSD cone."""
    S, R = lay.unpack(theta)[:2]
    Sc = _schur(lay, theta, S, R)
    lam, V = np.linalg.eigh(Sc)
    if lam[0] >= 0:
        return theta
    out = np.array(theta, float)
    out[:lay.ns] = (S - Sc + (V * np.maximum(lam, 0.0)) @ V.T)[np.triu_indices(lay.n)]
    return out


#: An eigenvalue of S below this fraction of the largest puts S on a face of the PSD cone.
FACE = 1e-10


def _face_rows(lay, theta) -> np.ndarray:
    """Rows over ``θ`` that keep ``v'Sv = 0`` for each null direction ``v`` of ``S`` (its face of the cone).

    With a cross term, ``v'(S - NR⁻¹N')v = 0`` on the Schur complement's, linearised in ``S``, ``N`` and ``R``.
    """
    S, R = lay.unpack(theta)[:2]
    N = lay.cross_weight(theta)
    S = _schur(lay, theta, S, R)
    lam, V = np.linalg.eigh(S)
    iu, ju = np.triu_indices(lay.n)
    rows = []
    for k in np.flatnonzero(lam <= FACE * max(lam[-1], np.finfo(float).tiny)):
        v = V[:, k]
        row = np.zeros(lay.size)
        row[:lay.ns] = v[iu] * v[ju] * np.where(iu == ju, 1.0, 2.0)
        if N is not None:  # d(v'NR⁻¹N'v) = 2 a'dN'v - a'dR a with a = R⁻¹N'v
            a = np.linalg.solve(R, N.T @ v)
            ir, jr = np.triu_indices(lay.m)
            row[lay.ns:lay.ns + lay.nr] = a[ir] * a[jr] * np.where(ir == jr, 1.0, 2.0)
            row[lay.N] = -2 * np.outer(v, a).ravel()
        rows.append(row)
    return np.array(rows).reshape(-1, lay.size)


def _null_space(rows):
    """An orthonormal basis of ``{d : rows @ d = 0}`` (None when there are no rows)."""
    if rows is None or not len(rows):
        return None
    _, sv, vt = np.linalg.svd(rows)
    rank = int(np.sum(sv > 1e-12 * sv[0]))
    return vt[rank:].T


def _fisher(model, theta, sigma):
    """Observed Fisher covariance of the cost parameters (nuisance profiled out) and the Jacobian behind it
    (whitened along time, unweighted)."""
    w = 1.0 / sigma[model.index]
    J = model.white(lk.jacobian(model.des, model.lay, theta, model.system))
    constraint = None if model.constraint is None else model.constraint[:model.lay.cost.stop]
    C = lk.information_covariance(J, w, model.lay, theta, constraint=constraint, who="mle")
    return C, J


def _point_std(model, J, sigma):
    """Fisher standard errors of ``(x*, u*, ξ₀)`` from the Jacobian ``J`` at the answer, every other parameter
    profiled out (None where singular)."""
    lay = model.lay
    J = J / sigma[model.index][:, None]
    norms = np.linalg.norm(J, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    sv = np.linalg.svd(J / norms, compute_uv=False)
    if sv[-1] <= lk.IDENTIFIABLE * sv[0]:
        return None
    F = (J / norms).T @ (J / norms)
    C = np.linalg.inv(F) / np.outer(norms, norms)
    return np.sqrt(np.clip(np.diag(C)[lay.point], 0.0, None))


def _gain_jacobians(lay, theta, system):
    """``(dK, dP)``: the exact derivatives of ``K`` (row-major) and ``vech``-free ``P`` (flattened) in the cost
    parameters at the system, rows by entry (None, None without a system)."""
    S, R, _, A, B = lay.unpack(theta)
    sysm = system if A is None else type(system)(A, B, system.dt) if system is not None else None
    if sysm is None:
        return None, None
    K, P = lqr(sysm, sym(S), sym(R), N=lay.cross_weight(theta))
    idx = np.arange(lay.cost.stop)
    dS, dR, dA, dB = lk.directions(lay, idx)
    dK, dP = lk.gain_sensitivities(sysm.A, sysm.B, sym(R), K, P, dS, dR, dA, dB, sysm.dt is not None,
                                   dN=lk.cross_directions(lay, idx) if lay.cross else None)
    return dK.reshape(len(dK), -1).T, dP.reshape(len(dP), -1).T


def _gain_std(dK, dP, C, n: int):
    """Delta-method standard errors of ``K`` and ``P`` (``n × n``) from their exact derivatives in the cost
    (:func:`_gain_jacobians`)."""
    if dK is None:
        return None, None
    K_std = np.sqrt(np.clip(np.einsum("ij,jk,ik->i", dK, C, dK), 0, None)).reshape(-1, n)
    P_std = np.sqrt(np.clip(np.einsum("ij,jk,ik->i", dP, C, dP), 0, None)).reshape(n, n)
    return K_std, P_std


#: ``uncertainty="auto"``: the likelihood's Fisher information as the bread of a cluster sandwich over runs of
#: ``CLUSTER_SPAN`` times the noise's correlation time ``(1 + φ)/(1 - φ)`` consecutive samples, at the largest φ read
#: (4 samples on white noise). The whitening uses the estimated φ (read at 0.82-0.91 for 0.9), and what a misread
#: φ leaves correlated in the whitened residuals stays within a run; a level that follows the signal enters the
#: meat as it is. Measured on the sweep's AR(1) designs at 1 %: 2 covered 0.913, 4 0.932, 8 0.936 with a noisier
#: sandwich (the normal quantile's coverage 0.890, 0.913, 0.898; docs/design.md §3.8).
CLUSTER_SPAN = 4.0


def time_clusters(des, span: int) -> np.ndarray:
    """Each row's cluster (of :func:`ioc.equations.likelihood.means`'s rows): runs of ``span`` consecutive
    samples of one trajectory, every channel of a sample in its cluster."""
    out, offset = [], 0
    for tr in des.tracks:
        k = tr.X.shape[0]
        cluster = np.arange(k) // span
        out += [np.tile(cluster, des.n + des.m) + offset, tr.rows // span + offset]
        offset += int(cluster[-1]) + 1
    return np.concatenate(out).astype(int)


def _sandwich(model, theta, sigma, r, J):
    """The cluster sandwich's per-cluster influences on the cost (``extras["sandwich"]``, ``K`` and ``P`` added by the
    solve), where a
    channel's noise is read as AR(1) (None on white data, where the Fisher information is the model's own)."""
    colour = model.colour
    phi = 0.0 if colour is None else float(np.max(colour[0]))
    span = max(1, int(np.ceil(CLUSTER_SPAN * (1.0 + phi) / (1.0 - phi))))
    groups = time_clusters(model.des, span)
    constraint = None if model.constraint is None else model.constraint[:model.lay.cost.stop]
    rows = lk.information_influences(J, 1.0 / sigma[model.index], model.lay, theta, r, groups,
                                     constraint=constraint, who="mle")
    return {"cost": rows, "span": span, "clusters": int(rows.shape[0])}


#: Most Jacobian entries (rows × parameters) held at once: 5·10⁷ (400 MB; the Gauss–Newton step holds a
#: few copies). Larger data are fitted per block (:func:`_partition`).
JACOBIAN_BUDGET = 50_000_000


def _shared(lay, theta) -> np.ndarray:
    """The parameters every block shares: the cost, then ``A``, ``B`` (model-free), then the operating point."""
    return np.concatenate([theta[lay.cost], theta[lay.system], theta[lay.point]])


def _segment(tr, a: int, b: int):
    """Samples ``a .. b-1`` of a track: a trajectory of its own, from its own initial state."""
    keep = (tr.rows >= a) & (tr.rows < b)
    return lk.Track(tr.X[a:b], tr.U[a:b], tr.V[a:b], tr.xi[keep], tr.rows[keep] - a, tr.q[a:b - 1], tr.h, tr.phi)


def _partition(des, shared_layout, budget: int) -> list:
    """The design itself when its Jacobian fits in ``budget`` entries, else contiguous blocks of it that do.

    ``shared_layout``: the parameters every block shares (a :class:`~ioc.equations.likelihood.Layout` without
    trajectories: the cost, the system if free, the operating point). A trajectory too long for the budget
    alone is cut into segments (each fitted from its own initial state: the link across the cut is the only
    information lost); the pieces are then grouped in order.
    """
    n, m = des.n, des.m
    shared = shared_layout.size

    def rows(tracks):
        return sum(tr.X.shape[0] * (n + m) + tr.rows.size for tr in tracks)

    if rows(des.tracks) * (shared + n * len(des.tracks)) <= budget:
        return [des]
    pieces = []
    for tr in des.tracks:
        k = tr.X.shape[0]
        longest = max(int(budget / ((shared + n) * rows([tr]) / k)), 20 * n)
        cuts = np.linspace(0, k, -(-k // longest) + 1).round().astype(int)
        pieces += [tr] if cuts.size == 2 else [_segment(tr, a, b) for a, b in zip(cuts[:-1], cuts[1:])]
    blocks, current = [], []
    for piece in pieces:
        if current and rows(current + [piece]) * (shared + n * (len(current) + 1)) > budget:
            blocks.append(current)
            current = []
        current.append(piece)
    blocks.append(current)
    return [lk.Design(b, n, m, des.dt, des.hold) for b in blocks]


def _with_states(model, z, x0s=None):
    """The block's ``θ`` at the shared parameters ``z``, its initial states fitted from ``x0s`` (default: each
    trajectory's first sample); ``(θ, (-2 log L, residuals, σ))``."""
    lay = model.lay
    p = lay.cost.stop
    x0s = np.ravel([tr.X[0] for tr in model.des.tracks]) if x0s is None else np.ravel(x0s)
    theta = np.concatenate([z[:p], x0s, z[p:]])
    f, _, sigma = model.objective(theta)
    if np.isfinite(f):  # the point is shared by the blocks: the Gauss–Newton steps move it
        theta = lk.initial_states(model.des, lay, theta, model.system, sigma, iterations=3, point=False,
                                  whiten=model.white)
    return theta, model.objective(theta)


def _normal_equations(models, thetas, states) -> tuple:
    """The whole data's Gauss–Newton normal equations ``(F, g)`` in the shared parameters, block by block.

    Each block's initial states are its own: they are projected out of its weighted rows (a Schur
    complement), so that the blocks' sums are the whole data's information and gradient with the
    initial states profiled out, while only one block's Jacobian is held at a time.
    """
    F = g = 0.0
    for model, theta, (_, r, sigma) in zip(models, thetas, states):
        lay = model.lay
        w = 1.0 / sigma[model.index]
        J = model.white(lk.jacobian(model.des, lay, theta, model.system)) * w[:, None]
        rw = r * w
        Jz, Jx = np.hstack([J[:, lay.cost], J[:, lay.system], J[:, lay.point]]), J[:, lay.x0]
        del J
        norms = np.linalg.norm(Jx, axis=0)
        keep = norms > 0
        if keep.any():
            Q, sv, _ = np.linalg.svd(Jx[:, keep] / norms[keep], full_matrices=False)
            Q = Q[:, sv > lk.IDENTIFIABLE * sv[0]]
            Jz = Jz - Q @ (Q.T @ Jz)
            rw = rw - Q @ (Q.T @ rw)
        F = F + Jz.T @ Jz
        g = g + Jz.T @ rw
    return F, g


def _blocked_gauss_newton(models, lay_z, z, thetas, scale, tol, max_iter, progress, rounding=False):
    """:func:`_gauss_newton` on the whole data's likelihood, its steps from :func:`_normal_equations`.

    The profiled likelihood is a sum over the blocks (each channel is one trajectory's); each trial
    refits every block's initial states at the trial ``z`` (the model is linear in them). Returns
    ``(z, thetas, states, iterations, converged, stalled, history, F)``, ``F`` the information at ``z``.
    """
    states = [model.objective(theta) for model, theta in zip(models, thetas)]
    f = sum(st[0] for st in states)
    history = []
    converged = stalled = False
    it = 0
    F = None
    for it in range(1, max_iter + 1):
        progress(it, max_iter, f"-2 log L = {f:.6g} ({len(models)} blocks)")
        F, g = _normal_equations(models, thetas, states)
        rows = [] if scale is None else [scale[None, :]]
        rows.append(_face_rows(lay_z, z))
        U = _null_space(np.vstack(rows))
        Fr, gr = (F, g) if U is None else (U.T @ F @ U, U.T @ g)
        d = np.sqrt(np.clip(np.diag(Fr), 0.0, None))
        d = np.where(d > 0, d, 1.0)
        # rcond 1e-14 on the information: 1e-7 on the Jacobian's singular values, the identifiability threshold
        step = np.linalg.lstsq(Fr / np.outer(d, d), gr / d, rcond=1e-14)[0] / d
        gain = float(gr @ step)
        delta = step if U is None else U @ step
        if _step_done(history, f, gain, delta, z, lay_z.cost.stop, tol):
            converged = True
            break
        def blocks_at(trial, thetas=thetas):  # bound now: called within this step
            fitted = [_with_states(model, trial, theta[model.lay.x0]) for model, theta in zip(models, thetas)]
            return sum(fit[1][0] for fit in fitted), fitted

        found = _backtrack(lay_z, z, delta, f, blocks_at, rounding)
        if found is None:
            converged = np.linalg.norm(delta) <= 1e-6 * np.linalg.norm(z)
            stalled = not converged
            break
        z, (f, fitted) = found
        thetas, states = [fit[0] for fit in fitted], [fit[1] for fit in fitted]
        F = None  # the information is now that of the previous point
    if F is None:
        F = _normal_equations(models, thetas, states)[0]
    return z, thetas, states, it, converged, stalled, history, F


def _solve(problem) -> IOCResult:
    o = problem.options
    dataset = problem.dataset
    if dataset is None:
        raise InputError("mle needs data")
    model_free = problem.system is None or bool(o.get("estimate_system"))
    n, m = problem.n, problem.m
    system = problem.system
    cross = o.get("cross") or False
    if cross == "minimal":
        raise InputError("mle: cross='minimal' picks a member of a family the data leave open, and the likelihood has "
                         "no member rule; pass cross=True with measured utility, or use oneshot or sdp with "
                         "cross='minimal'")
    cross, offset = bool(cross), bool(o.get("offset"))
    if cross and not any(tr.is_exploratory and tr.xi is not None and np.any(tr.utility_mask) for tr in dataset):
        # on a pure expert's samples x'Nu = -x'NKx folds into S: only utility on probed samples fixes N
        family = undetermined_with_cross(n, m)
        raise NotIdentifiableError(
            f"mle: the cost is not identifiable: with the cross weight N free, any stabilising gain is optimal for "
            f"some cost (a {family}-dimensional family and its scale), and no utility ξ is measured on an "
            "exploratory (probed) trajectory, the only samples that tell N from S; measure the stage cost ξ (an "
            "xi column) on probed samples, or use oneshot or sdp with cross='minimal'", dimension=family)
    if model_free:
        ident = lk.identified_system(problem.statistics())
        start_system = ident if system is None else system
        if start_system is None:
            raise NotIdentifiableError("mle: no system was given and the data do not identify A and B (no "
                                       "exploratory trajectory excites the inputs); pass the system")
    problem.progress(0, 1, "warm start")
    whole = lk.design(dataset, problem.hold, who="mle")
    budget = JACOBIAN_BUDGET if o.get("jacobian_budget") is None else int(o["jacobian_budget"])
    lay_z = lk.Layout(n, m, 0, model_free, cross=cross, offset=offset)  # shared: the cost[, A, B][, x*, u*, ξ₀]
    starts, notes = [], []
    if o.get("S0") is not None or o.get("R0") is not None or o.get("warm_start") in (None, "none"):
        from ..data.model import matrix_option

        starts = [("S0/R0", sym(matrix_option(1.0 if o.get("S0") is None else o["S0"], "S0", n)),
                   sym(matrix_option(1.0 if o.get("R0") is None else o["R0"], "R0", m)), None)]
    else:
        starts, notes = _candidates(problem, start_system if model_free else system, cross)
        if not starts:
            raise SolverError(f"mle: no convex method gives a start on these data ({'; '.join(notes)}); pass S0= "
                              "and R0=", status="no-start")
    colour = _colour(problem, whole)  # after the convex starts: their statistics hold the noise estimate
    models = [_Model(problem, model_free, des, whole.has_utility, cross, offset)
              for des in _partition(whole, lay_z, budget)]
    best = None
    for name, S, R, N in starts:
        if cross and N is None:
            N = np.zeros((n, m))
        try:
            lqr(start_system if model_free else system, S, R, N=N)
        except IOCError:  # a singular S without a stabilising solution: nudged into the interior
            S = S + 1e-6 * max(np.trace(S) / n, 1.0) * np.eye(n)
        z = lay_z.pack(S, R, np.zeros((0, n)), start_system.A, start_system.B, N=N) if model_free else \
            lay_z.pack(S, R, np.zeros((0, n)), N=N)
        thetas, f = [], 0.0
        for model in models:
            theta, state = _with_states(model, z)
            thetas.append(theta)
            f += state[0]
        if best is None or f < best[0]:
            best = (f, name, thetas)
    if best is None or not np.isfinite(best[0]):
        raise SolverError("mle: no start has a stabilising LQR gain", status="bad-start")
    _, start_name, thetas = best
    tol = 1e-6 if o.get("tol") is None else float(o["tol"])
    max_iter = 50 if o.get("max_iter") is None else int(o["max_iter"])
    # the certificate's restart at the answer reads S and R alone: no information, levels or residual tests, and a
    # line search that stops at the answer's rounding (at the optimum on noise-free data it halved 30 times)
    restart = problem.answer_only
    if len(models) == 1:
        model = models[0]
        theta, f, r, sigma, iters, converged, stalled, history, left = _gauss_newton(
            model, thetas[0], tol, max_iter, problem.progress, restart)
        z = _shared(model.lay, theta)
        if restart:
            return _answer(lay_z, z, converged)
        # the answer moved on by the step left at it: the certificate's restart (:func:`_restarted`)
        moved = None if left is None else lay_z.unpack(_shared(model.lay, _psd(model.lay, theta + left)))[:2]
        # the observed Fisher information at the optimum: the uncertainty, and the identifiability verdict
        C, J = _fisher(model, theta, sigma)
        # the sandwich is read by uncertainty="auto" alone: built where that is asked for (1.1-1.4 times the CPU
        # of the certified fit), else left for estimate_uncertainty to ask for (``sandwich_deferred``)
        deferred = not cross and problem.uncertainty != "auto"
        sandwich = None if cross or deferred else _sandwich(model, theta, sigma, r, J)
        point_std = _point_std(model, J, sigma) if offset and whole.has_utility else None
        des = model.des
    else:
        scale = None if whole.has_utility else np.concatenate([lk.scale_constraint(lay_z),
                                                               np.zeros(lay_z.size - lay_z.cost.stop)])
        z = _shared(models[0].lay, thetas[0])
        z, thetas, states, iters, converged, stalled, history, F = _blocked_gauss_newton(
            models, lay_z, z, thetas, scale, tol, max_iter, problem.progress, restart)
        if restart:
            return _answer(lay_z, z, converged)
        # the information as a Jacobian (root'root = F) for the covariance and the identifiability verdict
        lam, V = np.linalg.eigh(F)
        root = (V * np.sqrt(np.clip(lam, 0.0, None))).T
        C = lk.information_covariance(root, np.ones(root.shape[0]), lay_z, z,
                                      constraint=None if scale is None else scale[:lay_z.cost.stop], who="mle")
        f = float(sum(st[0] for st in states))
        r = np.concatenate([st[1] for st in states])
        sigma = np.concatenate([st[2] for st in states])
        des = lk.Design([tr for model in models for tr in model.des.tracks], n, m, whole.dt, whole.hold)
        point_std = sandwich = None
        deferred = False
        moved = None  # the certificate re-solves from the answer
    warnings = []
    if stalled:
        warnings.append(warning_text("mle: the line search found no decrease of the likelihood along the Gauss–Newton "
                                     "step before the stopping test; returned the last iterate, not converged",
                                     ConvergenceWarning))
    elif not converged:
        warnings.append(warning_text(f"mle: the Gauss–Newton iteration spent its budget of {max_iter} iterations "
                                     "before the likelihood's stopping test; returned the last iterate, not "
                                     "converged; pass a larger max_iter=", ConvergenceWarning))
    S, R, _, A, B = lay_z.unpack(z)
    S, R, N = sym(S), sym(R), lay_z.cross_weight(z)
    sysm = system if not model_free else type(start_system)(A, B, start_system.dt)
    K, P = lqr(sysm, S, R, N=N)
    sd = np.sqrt(np.clip(np.diag(C), 0, None))
    dK, dP = _gain_jacobians(lay_z, z, sysm)
    K_std, P_std = _gain_std(dK, dP, C, n)
    fisher = {"S": unvech(sd[:lay_z.ns], n), "R": unvech(sd[lay_z.ns:lay_z.ns + lay_z.nr], m), "K": K_std, "P": P_std}
    if cross:
        fisher["N"] = sd[lay_z.N].reshape(n, m)
    resid_rms = {"x": [], "u": [], "xi": []}
    c = 0
    for tr in des.tracks:
        resid_rms["x"].append(sigma[c:c + n].tolist())
        resid_rms["u"].append(sigma[c + n:c + n + m].tolist())
        c += n + m
        if tr.rows.size:
            resid_rms["xi"].append(float(sigma[c]))
            c += 1
        else:
            resid_rms["xi"].append(None)
    diagnostics = {"start": start_name, "starts_failed": notes, "neg2_log_likelihood": f, "iterations": iters,
                   "hold": whole.hold, "model": "model-free (A, B estimated)" if model_free else "model-based",
                   "scale": "utility" if whole.has_utility else f"tr(R) = {np.trace(R):g} (the start's)",
                   "noise_levels": resid_rms, "history": history[-5:]}
    if colour is not None:
        diagnostics["noise_colour"] = colour
    if len(models) > 1:
        rows = lk.observations(whole).size
        diagnostics["blocks"] = {
            "count": len(models), "trajectories": [len(model.des.tracks) for model in models],
            "budget": budget,
            "note": f"the whole data's Jacobian ({rows} rows × {lk.Layout(n, m, len(whole.tracks), model_free).size} "
                    f"parameters) exceeds jacobian_budget={budget:g} entries: fitted per block of trajectories (a "
                    "trajectory too long alone cut into segments, each from its own initial state), each "
                    "Gauss–Newton step combining the blocks by their Fisher information (docs/design.md §3.8); "
                    "noise_levels are per block trajectory"}
    robust, white = residual_levels(des, r)
    # the certificate's floor reads the accuracy in the cost's relative units (``tol`` is in log-likelihood units)
    accuracy = history[-1]["cost_step"] if converged and history else 0.0
    sizes = np.concatenate([model.sizes for model in models])
    rms = np.concatenate([model.rms for model in models])
    extras = {"accuracy": accuracy, "fisher": fisher,
              "likelihood": {"robust": robust, "white": white, "sizes": sizes, "rms": rms}}
    if sandwich is not None:
        rows = sandwich["cost"]
        extras["sandwich"] = {**sandwich, "K": None if dK is None else rows @ dK.T,
                              "P": None if dP is None else rows @ dP.T}
    elif deferred:
        extras["sandwich_deferred"] = True
    if moved is not None:
        extras["restarted"] = tuple(sym(X) for X in moved)
    if model_free:
        diagnostics["A"], diagnostics["B"] = A.tolist(), B.tolist()
    if offset:  # what the likelihood moved the estimated operating point by (ioc.fit adds it to x_ref, u_ref)
        dx, du, xi0 = lay_z.point_of(z)
        extras["point"] = {"x": dx.copy(), "u": du.copy(), "xi": xi0}
        if point_std is not None:
            extras["point"].update(x_std=point_std[:n], u_std=point_std[n:n + m])
    return IOCResult("mle", S=S, R=R, P=P, K=K, converged=converged, iterations=iters, warnings=warnings,
                     diagnostics=diagnostics, extras=extras, N=N)


def _restarted(problem, result) -> tuple:
    """``(S, R)``: the certificate's restart, the answer moved on by the Gauss–Newton step left at it.

    The step is where the likelihood's own Gauss–Newton model puts its optimum from the answer, the
    first move a re-solve from the answer makes (which then stops: the step passed the stopping test);
    it stands in for that second solve, which cost as much as the rest of the certificate. Raises
    :class:`~ioc.errors.IOCError` where the fit has none (a blocked fit, or one that did not converge):
    the certificate then re-solves from the answer.
    """
    moved = result.extras.get("restarted")
    if moved is None:
        raise IOCError("mle: no Gauss–Newton step at the answer to restart by")
    return moved


def _answer(lay_z, z, converged) -> IOCResult:
    """The answer alone (``Problem.answer_only``: the certificate's restart reads ``S`` and ``R``)."""
    S, R = lay_z.unpack(z)[:2]
    return IOCResult("mle", S=sym(S), R=sym(R), P=None, K=None, converged=converged, N=lay_z.cross_weight(z))


OPTIONS = (
    opt.Option("warm_start", "convex", "start from the best convex answer (sdp, oneshot, utility-ls), or from S0/R0",
               opt.choice("convex", None, "none"), choices=("convex", "none")),
    opt.S0, opt.R0,
    opt.Option("estimate_system", False, "estimate A and B with the cost even when a system is given "
               "(the model-free likelihood)", opt.boolean),
    opt.Option("jacobian_budget", None, "most Jacobian entries (rows × parameters) held at once (default 5e7, "
               "400 MB); larger data are fitted per block of trajectories and the blocks combined by their "
               "information", opt.number(1000.0), metavar="ENTRIES"),
    opt.MAX_ITER,
    opt.TOL,  # mle: the step's predicted gain in log-likelihood (default 1e-6)
    opt.CROSS,
    opt.Option("offset", False, "internal (ioc.fit's offset=True): the data are deviations from an estimated "
               "operating point, whose remainder is fitted with the cost", opt.boolean, cli=False),
)

METHOD = Method("mle", "errors-in-variables maximum likelihood over the exact closed loop", model_based=False,
                needs_probe=False, options=OPTIONS, solve=_solve, discrete=True, restart=_restarted)
