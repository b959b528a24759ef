"""The errors-in-variables likelihood of the data (docs/design.md §3.8): the exact closed loop, sample by sample.

The data model behind :func:`ioc.crlb` and the ``mle`` method: every trajectory is the exact LQR
closed loop ``u = -K x + v`` of the system from its own initial state ``x0``, with the probe ``v``
known and modelled between samples by its hold; the recorded states, inputs and utility are that
loop's samples plus white Gaussian noise, of one standard deviation per channel and trajectory.

One sampling step ``x⁺ = Φ x + G q``:

- continuous time, smooth probe: ``q`` the local cubic's jets ``[v, v', v'', v''']`` (those of the
  trajectory fit, :func:`ioc.methods.trajectory.data.input_jets`) and ``[Φ G]`` the exponential of
  the closed loop augmented with a chain of integrators (exact for the cubic);
- ``foh``: the same with the linear interpolant's jets ``[v_k, (v_k+1 - v_k)/h, 0, 0]``;
- ``zoh``: the whole input held, ``u(t) = -K x_k + v_k``: ``Φ = E_xx - E_xu K``, ``G = E_xu`` of
  ``expm([[A, B], [0, 0]] h)``;
- discrete time: the difference equation, ``Φ = A - BK``, ``G = B``, ``q = v_k``.

The mean of a sample is then a smooth function of the parameters ``θ = (vech S, vech R, x0 of each
trajectory[, vec A, vec B])``. Its Jacobian is exact (:func:`jacobian`): the Riccati condition
eliminated and differentiated by the implicit function theorem (a Lyapunov equation of the closed
loop, :func:`gain_sensitivities`), the step's exponential by Van Loan's block-triangular exponential
(:func:`step_sensitivities`), and the samples by the loop's own recursion, all directions batched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.linalg import sym, zero_order_hold_matrices
from ..core.riccati import lqr
from ..data.model import LinearSystem
from ..errors import InputError, NotIdentifiableError, SolverError

__all__ = ["Design", "design", "Layout", "means", "observations", "channel_index", "jacobian", "residuals",
           "information_covariance", "initial_states", "scale_constraint", "steps_of", "noise_weights",
           "identified_system", "system_bias", "system_least_squares", "input_jets", "closed_loop_states", "directions",
           "cross_directions",
           "gain_sensitivities", "step_sensitivities", "FD_STEP", "IDENTIFIABLE", "NOISE_FLOOR"]

#: Relative step of the central differences, where asked for (their error is O(step²), far below any noise).
FD_STEP = 1e-5
#: Singular values of the whitened, column-normalised Jacobian below this fraction of the largest
#: are directions the data do not determine (far above the exact Jacobian's rounding, and above the
#: central differences' error of about 1e-10).
IDENTIFIABLE = 1e-7
#: A channel's noise level is floored at this fraction of its RMS: the model is exact only to the
#: probe interpolation's O(h⁴) (about 1e-8), so a noise-free channel is no exact constraint.
NOISE_FLOOR = 1e-9
#: Parameter directions simulated together (memory: batch × samples × channels floats).
BATCH = 48


@dataclass
class Track:
    """One trajectory as the likelihood sees it."""

    X: np.ndarray        # (k, n) measured states
    U: np.ndarray        # (k, m) measured inputs
    V: np.ndarray        # (k, m) probe (zeros for a pure expert)
    xi: np.ndarray       # (c,) measured utility at ``rows``
    rows: np.ndarray     # indices of the utility samples
    q: np.ndarray        # (k-1, w) the step's input sequence (jets, or v_k)
    h: float             # sampling step
    phi: np.ndarray | None = None  # (n + m + 1,) each channel's AR(1) noise coefficient (None: white)


@dataclass
class Design:
    """The data's layout for the likelihood: trajectories, the hold, and the time domain."""

    tracks: list
    n: int
    m: int
    dt: float | None
    hold: str

    @property
    def has_utility(self) -> bool:
        return any(tr.rows.size for tr in self.tracks)

    def channel_sizes(self) -> list:
        """Samples of each channel, in the order of :func:`residuals`: per trajectory x (n), u (m), ξ."""
        out = []
        for tr in self.tracks:
            k = tr.X.shape[0]
            out += [k] * (self.n + self.m) + ([tr.rows.size] if tr.rows.size else [])
        return out

    def colour(self):
        """``(phi, first)`` per row of :func:`means`: its channel's AR(1) noise coefficient and whether it is the
        channel's first sample (:func:`ioc.core.linalg.ar1_whiten`'s); None where every channel's noise is white."""
        phi = np.concatenate([np.zeros(self.n + self.m + (1 if tr.rows.size else 0)) if tr.phi is None else
                              np.asarray(tr.phi, float)[:self.n + self.m + (1 if tr.rows.size else 0)]
                              for tr in self.tracks])
        if not phi.any():
            return None
        sizes = self.channel_sizes()
        first = np.zeros(sum(sizes), bool)
        first[np.cumsum([0] + sizes[:-1])] = True
        return np.repeat(phi, sizes), first


def input_jets(V: np.ndarray, h: float) -> np.ndarray:
    """Derivatives ``[v, v', v'', v''']`` at the start of every sample interval (k-1, 4m).

    On interval ``[t_j, t_{j+1}]`` the probe is the cubic through the samples ``j-1 .. j+2``
    (shifted inwards at the ends; quadratic/linear for 3/2 samples).
    """
    k, m = V.shape
    p = min(3, k - 1)
    steps = np.arange(k - 1)
    j0 = np.clip(steps - 1, 0, k - 1 - p)
    off = j0 - steps  # the points sit at τ = off, off+1, ..., off+p (in units of h)
    jets = np.zeros((k - 1, 4 * m))
    for o in np.unique(off):
        tau = o + np.arange(p + 1)
        coef = np.linalg.inv(np.vander(tau, p + 1, increasing=True))  # values -> monomial coefficients
        fact = np.array([np.prod(np.arange(1, q + 1)) / h ** q for q in range(p + 1)])
        deriv = fact[:, None] * coef  # (p+1, p+1): values -> derivatives at τ = 0
        sel = np.flatnonzero(off == o)
        idx = j0[sel][:, None] + np.arange(p + 1)  # (s, p+1)
        vals = V[idx]  # (s, p+1, m)
        der = np.einsum("qp,spm->sqm", deriv, vals)  # (s, p+1, m)
        jets[sel, :(p + 1) * m] = der.reshape(sel.size, -1)
    return jets


def _jets(V: np.ndarray, h: float, hold: str) -> np.ndarray:
    if hold == "foh":
        k, m = V.shape
        q = np.zeros((k - 1, 4 * m))
        q[:, :m] = V[:-1]
        q[:, m:2 * m] = np.diff(V, axis=0) / h
        return q
    return input_jets(V, h)


def design(dataset, hold: str = "auto", who: str = "likelihood") -> Design:
    """The :class:`Design` of a dataset; continuous-time trajectories must be uniformly sampled.

    ``hold``: the probe's hold (``"auto"``: decided from the data, :func:`ioc.statistics.hold.dataset_hold`).
    """
    n, m = dataset.n, dataset.m
    dt = dataset.dt
    if dt is not None:
        hold = "zoh"
    elif any(tr.is_exploratory for tr in dataset):
        from ..statistics.hold import dataset_hold

        hold = dataset_hold(dataset, hold)[1]["hold"]
        hold = hold if hold in ("foh", "zoh") else "smooth"
    else:
        hold = "smooth" if hold == "auto" else hold  # a pure expert: no probe, any hold of v = 0 is the same
    tracks = []
    for i, tr in enumerate(dataset):
        steps = np.diff(tr.t)
        h = float(dt) if dt is not None else float((tr.t[-1] - tr.t[0]) / (tr.k - 1))
        if np.abs(steps - h).max() > 1e-6 * h:
            raise InputError(f"{who}: trajectory {tr.name or i} is not uniformly sampled; the exact closed loop is "
                             "stepped sample by sample at one step per trajectory (resample it, or split it where "
                             "the step changes)")
        V = np.zeros((tr.k, m)) if tr.V is None else np.asarray(tr.V, float)
        if dt is not None or hold == "zoh":
            q = V[:-1]
        else:
            q = _jets(V, h, hold)
        rows = np.flatnonzero(tr.utility_mask) if tr.xi is not None else np.zeros(0, int)
        xi = np.asarray(tr.xi, float)[rows] if rows.size else np.zeros(0)
        tracks.append(Track(np.asarray(tr.X, float), np.asarray(tr.U, float), V, xi, rows, q, h))
    return Design(tracks, n, m, dt, hold)


@dataclass(frozen=True)
class Layout:
    """Where each parameter sits in ``θ``: ``vech S``, ``vech R`` (``vec N``), each ``x0``, ``vec A``, ``vec B``
    if free, then ``(x*, u*, ξ₀)`` with an operating point.

    ``cross``: the cost ``x'Sx + 2x'Nu + u'Ru`` (``vec N`` row-major, part of the cost's block).
    ``offset``: the expert ``u = u* - K(x - x*)`` around an operating point, the cost (and ``x0``) in the
    deviations, and the utility recorded with its own constant ``ξ₀`` (as :func:`ioc.fit` with
    ``offset=True`` estimates it); these ``n + m + 1`` are nuisance.
    """

    n: int
    m: int
    trajectories: int
    model_free: bool
    cross: bool = False
    offset: bool = False

    @property
    def ns(self) -> int:
        return self.n * (self.n + 1) // 2

    @property
    def nr(self) -> int:
        return self.m * (self.m + 1) // 2

    @property
    def nn(self) -> int:
        """Entries of ``N`` (0 without a cross term)."""
        return self.n * self.m if self.cross else 0

    @property
    def cost(self) -> slice:
        return slice(0, self.ns + self.nr + self.nn)

    @property
    def N(self) -> slice:
        return slice(self.ns + self.nr, self.cost.stop)

    @property
    def x0(self) -> slice:
        a = self.cost.stop
        return slice(a, a + self.trajectories * self.n)

    @property
    def system(self) -> slice:
        a = self.x0.stop
        return slice(a, a + (self.n * self.n + self.n * self.m if self.model_free else 0))

    @property
    def point(self) -> slice:
        a = self.system.stop
        return slice(a, a + (self.n + self.m + 1 if self.offset else 0))

    @property
    def size(self) -> int:
        return self.point.stop

    def pack(self, S, R, x0s, A=None, B=None, *, N=None, x_ref=None, u_ref=None, xi_ref=0.0) -> np.ndarray:
        iu, ju = np.triu_indices(self.n)
        ir, jr = np.triu_indices(self.m)
        parts = [np.asarray(S, float)[iu, ju], np.asarray(R, float)[ir, jr]]
        if self.cross:
            parts.append(np.zeros(self.nn) if N is None else np.ravel(np.asarray(N, float).reshape(self.n, self.m)))
        parts.append(np.ravel(x0s))
        if self.model_free:
            parts += [np.ravel(A), np.ravel(B)]
        if self.offset:
            parts += [np.zeros(self.n) if x_ref is None else np.ravel(x_ref),
                      np.zeros(self.m) if u_ref is None else np.ravel(u_ref), [float(xi_ref)]]
        return np.concatenate(parts)

    def unpack(self, theta):
        """``(S, R, x0s (T, n), A or None, B or None)``; ``N`` and the point: :meth:`cross_weight`, :meth:`point_of`."""
        n, m = self.n, self.m
        S = np.zeros((n, n))
        S[np.triu_indices(n)] = theta[:self.ns]
        S = S + np.triu(S, 1).T
        R = np.zeros((m, m))
        R[np.triu_indices(m)] = theta[self.ns:self.ns + self.nr]
        R = R + np.triu(R, 1).T
        x0s = theta[self.x0].reshape(self.trajectories, n)
        A = B = None
        if self.model_free:
            s = theta[self.system]
            A, B = s[:n * n].reshape(n, n), s[n * n:].reshape(n, m)
        return S, R, x0s, A, B

    def cross_weight(self, theta):
        """``N`` (n, m) of ``theta``, or None without a cross term."""
        return np.asarray(theta[self.N], float).reshape(self.n, self.m) if self.cross else None

    def point_of(self, theta) -> tuple:
        """``(x*, u*, ξ₀)`` of ``theta`` (zeros without an operating point)."""
        if not self.offset:
            return np.zeros(self.n), np.zeros(self.m), 0.0
        p = np.asarray(theta[self.point], float)
        return p[:self.n], p[self.n:self.n + self.m], float(p[-1])


def step(A, B, K, h: float, hold: str, dt):
    """``(Φ, G)`` of one sampling step of the closed loop (see the module notes)."""
    from scipy.linalg import expm

    n, m = B.shape
    if dt is not None:
        return A - B @ K, B
    if hold == "zoh":
        Ad, Bd = zero_order_hold_matrices(A, B, h)
        return Ad - Bd @ K, Bd
    q = 4 * m
    M = np.zeros((n + q, n + q))
    M[:n, :n] = A - B @ K
    M[:n, n:n + m] = B
    M[n:n + q - m, n + m:] = np.eye(q - m)
    E = expm(M * h)
    return E[:n, :n], E[:n, n:]


def closed_loop_states(Phi: np.ndarray, x0: np.ndarray, Gq: np.ndarray) -> np.ndarray:
    """``X`` (k, P, n) of ``x_{i+1} = Φ x_i + g_i`` from ``x_0``, for ``P`` loops at once.

    ``Phi`` (P, n, n), ``x0`` (P, n), ``Gq`` (k-1, P, n). By recursive doubling (a Hillis–Steele scan):
    ``x_i = Σ_j Φ^(i-j) e_j`` with ``e_0 = x_0``, ``e_j = g_(j-1)``, summed over windows of 1, 2, 4, …
    samples with ``Φ^(2^l)``, so that the record costs log₂ k batched products instead of k small
    ones (each sample's sum is the sequential one's, in another order).
    """
    k = Gq.shape[0] + 1
    X = np.empty((k,) + x0.shape)
    X[0] = x0
    X[1:] = Gq
    power = Phi
    d = 1
    while d < k:
        # (P, n, n) @ (P, n, k - d): one batched product; the right side is formed before the update
        X[d:] += np.matmul(power, X[:-d].transpose(1, 2, 0)).transpose(2, 0, 1)
        power = power @ power
        d *= 2
    return X


def _gains(des: Design, lay: Layout, thetas, system):
    """Per perturbation: ``(S, R, K, x0s, A, B, N)``; a non-stabilisable or indefinite cost is a SolverError."""
    out = []
    for th in thetas:
        S, R, x0s, A, B = lay.unpack(th)
        N = lay.cross_weight(th)
        if A is None:
            A, B = system.A, system.B
        K, _ = lqr((A, B) if des.dt is None else (A, B, des.dt), sym(S), sym(R), N=N)
        out.append((S, R, K, x0s, A, B, N))
    return out


def means(des: Design, lay: Layout, thetas, system) -> np.ndarray:
    """The noise-free samples ``(P, rows)`` at each parameter vector of ``thetas`` (P, p).

    Rows, trajectory by trajectory: the states (sample-major), the inputs, then the utility at its
    samples — the order of :func:`residuals`. With an operating point the loop runs in the deviations
    ``z = x - x*``, ``w = u - u* = v - Kz`` and the samples are ``x* + z``, ``u* + w``, ``ξ₀ + cost(z, w)``.
    """
    thetas = np.atleast_2d(thetas)
    sets = _gains(des, lay, thetas, system)
    P = len(sets)
    blocks = []
    for j, tr in enumerate(des.tracks):
        steps = [step(A, B, K, tr.h, des.hold, des.dt) for (_, _, K, _, A, B, _) in sets]
        Phi = np.stack([s[0] for s in steps])          # (P, n, n)
        G = np.stack([s[1] for s in steps])            # (P, n, w)
        Gq = np.matmul(tr.q, G.transpose(0, 2, 1)).transpose(1, 0, 2)  # (k-1, P, n)
        X = closed_loop_states(Phi, np.stack([s[3][j] for s in sets]), Gq).transpose(1, 0, 2)  # (P, k, n)
        Ks = np.stack([s[2] for s in sets])            # (P, m, n)
        U = tr.V[None] - np.matmul(X, Ks.transpose(0, 2, 1))  # (P, k, m)
        points = [lay.point_of(th) for th in thetas]
        xs, us = np.stack([p[0] for p in points]), np.stack([p[1] for p in points])
        part = [(X + xs[:, None]).transpose(0, 2, 1).reshape(P, -1),
                (U + us[:, None]).transpose(0, 2, 1).reshape(P, -1)]
        if tr.rows.size:
            Ss = np.stack([s[0] for s in sets])
            Rs = np.stack([s[1] for s in sets])
            Xr, Ur = X[:, tr.rows], U[:, tr.rows]
            xi = np.sum(np.matmul(Xr, Ss) * Xr, axis=2) + np.sum(np.matmul(Ur, Rs) * Ur, axis=2)
            if lay.cross:
                xi = xi + 2 * np.sum(np.matmul(Xr, np.stack([s[6] for s in sets])) * Ur, axis=2)
            part.append(xi + np.array([p[2] for p in points])[:, None])
        blocks.append(np.hstack(part))
    return np.hstack(blocks)


def observations(des: Design) -> np.ndarray:
    """The measured samples in the order of :func:`means` (channel-major within each trajectory)."""
    parts = []
    for tr in des.tracks:
        parts += [tr.X.T.ravel(), tr.U.T.ravel(), tr.xi]
    return np.concatenate(parts)


def channel_index(des: Design) -> np.ndarray:
    """For each row of :func:`means`, the index of its channel (of :meth:`Design.channel_sizes`)."""
    return np.repeat(np.arange(len(des.channel_sizes())), des.channel_sizes())


def residuals(des: Design, lay: Layout, theta, system) -> np.ndarray:
    """Measured minus modelled samples at ``theta`` (unweighted)."""
    return observations(des) - means(des, lay, theta, system)[0]


def scale_constraint(lay: Layout) -> np.ndarray:
    """The row of ``tr(R)`` over the cost parameters: the scale without utility (ioc's ``normalize='trace'``)."""
    row = np.zeros(lay.cost.stop)
    ir, jr = np.triu_indices(lay.m)
    row[lay.ns + np.flatnonzero(ir == jr)] = 1.0
    return row


def initial_states(des: Design, lay: Layout, theta, system, sigma, iterations: int = 1, *,
                   point: bool = True, whiten=None) -> np.ndarray:
    """``theta`` with each trajectory's initial state (and an operating point) fitted by weighted least squares.

    ``sigma``: each channel's noise level (the weights are ``1/σ``). Gauss–Newton steps in the
    initial states (and ``x*``, ``u*``, ``ξ₀``) alone, on their exact columns: one is the optimum for
    the states and inputs (the model is linear in them), the utility (quadratic in the initial
    states) takes ``iterations`` more to converge. ``point=False``: the operating point held. ``whiten``: a
    map of rows (residuals and columns) to white noise, for noise correlated along time (none: white).
    """
    theta = np.array(theta, float)
    sl = np.r_[lay.x0.start:lay.x0.stop, lay.point.start:lay.point.stop if point else lay.point.start]
    w = 1.0 / np.asarray(sigma, float)[channel_index(des)]
    y = observations(des)
    white = (lambda a: a) if whiten is None else whiten
    for _ in range(iterations):
        r = y - means(des, lay, theta, system)[0]
        cols = jacobian(des, lay, theta, system, initial_states_only=True)[:, sl]
        theta[sl] += np.linalg.lstsq(white(cols) * w[:, None], white(r) * w, rcond=None)[0]
    return theta


def steps_of(lay: Layout, theta, rel: float) -> np.ndarray:
    """Central-difference steps: ``rel`` times each parameter's size, or its block's typical size."""
    scale = np.abs(theta).astype(float)
    for sl in (slice(0, lay.ns), slice(lay.ns, lay.ns + lay.nr), lay.N, lay.x0, lay.system, lay.point):
        block = np.abs(theta[sl])
        if block.size:
            scale[sl] = np.maximum(scale[sl], np.max(block) if np.max(block) > 0 else 1.0)
    return rel * scale


def jacobian(des: Design, lay: Layout, theta, system, rel: float | None = None, *,
             initial_states_only: bool = False) -> np.ndarray:
    """``∂ mean / ∂θ`` (rows, p), exactly; or by central differences of relative step ``rel``.

    Exact (``rel=None``): the gain's derivative by the implicit function theorem on the Riccati
    condition (:func:`gain_sensitivities`), the sampling step's by the Fréchet derivative of the
    matrix exponential (:func:`step_sensitivities`), and the states' by the loop's own recursion
    ``dx_(i+1) = Φ dx_i + dΦ x_i + dG q_i`` (:func:`closed_loop_states`, the directions batched);
    ``du = -dK x - K dx`` and ``dξ = 2x'S dx + x'dS x + 2u'R du + u'dR u`` (with a cross term
    ``+ 2dx'Nu + 2x'N du + 2x'dN u``). The initial states' columns are ``Φ^i`` (the model is linear
    in them but for the utility); an operating point's are constant (ones on its own channel).

    With ``rel``: the cost's, the system's and the point's columns by central differences (the
    perturbations simulated in batches), the initial states' exact as above; the reference the exact
    columns are checked against. ``initial_states_only``: the initial states' (and an operating point's)
    columns alone, the others zero.
    """
    theta = np.asarray(theta, float)
    n, m = des.n, des.m
    S, R, x0s, A, B = lay.unpack(theta)
    N = lay.cross_weight(theta)
    if A is None:
        A, B = system.A, system.B
    K, Pr = lqr((A, B) if des.dt is None else (A, B, des.dt), sym(S), sym(R), N=N)
    rest = np.concatenate([np.arange(lay.cost.start, lay.cost.stop), np.arange(lay.system.start, lay.system.stop)])
    if initial_states_only:
        rest, rel = rest[:0], None
    exact = rel is None and rest.size > 0  # the sensitivities of the cost's and the system's directions
    if exact:
        dS, dR, dA, dB = directions(lay, rest)
        dN = cross_directions(lay, rest) if lay.cross else None  # without N its directions are zeros
        dK = gain_sensitivities(A, B, R, K, Pr, dS, dR, dA, dB, des.dt is not None, dN=dN)[0]
    J = np.zeros((observations(des).size, theta.size))
    row = 0
    for j, tr in enumerate(des.tracks):
        k = tr.X.shape[0]
        if exact:
            Phi, G, dPhi, dG = step_sensitivities(A, B, K, dA, dB, dK, tr.h, des.hold, des.dt)
        else:
            Phi, G = step(A, B, K, tr.h, des.hold, des.dt)
        X = closed_loop_states(Phi[None], x0s[j][None], (tr.q @ G.T)[:, None])[:, 0]  # (k, n)
        U = tr.V - X @ K.T
        Xr, Ur = X[tr.rows], U[tr.rows]
        ix, iu, ixi = slice(row, row + n * k), slice(row + n * k, row + (n + m) * k), \
            slice(row + (n + m) * k, row + (n + m) * k + tr.rows.size)
        row = ixi.stop
        if lay.offset and rel is None:  # x* and u* shift their channels, ξ₀ the utility
            p0 = lay.point.start
            J[ix, p0:p0 + n] = np.kron(np.eye(n), np.ones((k, 1)))
            J[iu, p0 + n:p0 + n + m] = np.kron(np.eye(m), np.ones((k, 1)))
            J[ixi, p0 + n + m] = 1.0
        # the initial state: Φ^i from each unit initial state (the columns), unforced
        D = closed_loop_states(np.broadcast_to(Phi, (n, n, n)), np.eye(n), np.zeros((k - 1, n, n))).transpose(0, 2, 1)
        dU0 = -np.einsum("mn,knj->kmj", K, D)
        cols = lay.x0.start + np.arange(j * n, (j + 1) * n)
        J[ix, cols] = D.transpose(1, 0, 2).reshape(n * k, n)
        J[iu, cols] = dU0.transpose(1, 0, 2).reshape(m * k, n)
        if tr.rows.size:
            XS, UR = Xr @ S, Ur @ R
            if N is not None:  # the cross term's share: x'Nu moves with x and with u
                XS, UR = XS + Ur @ N.T, UR + Xr @ N
            J[ixi, cols] = 2 * (np.einsum("ki,kil->kl", XS, D[tr.rows]) + np.einsum("ki,kil->kl", UR, dU0[tr.rows]))
        if not exact:
            continue
        for a in range(0, rest.size, BATCH):
            sl = slice(a, a + BATCH)
            P = rest[sl].size
            # the loop's forcing along each direction: dΦ x_i + dG q_i, (k-1, P, n)
            F = (np.matmul(X[None, :-1], dPhi[sl].transpose(0, 2, 1))
                 + np.matmul(tr.q[None], dG[sl].transpose(0, 2, 1))).transpose(1, 0, 2)
            dX = closed_loop_states(np.broadcast_to(Phi, (P, n, n)), np.zeros((P, n)), F)  # (k, P, n)
            dU = -np.matmul(X[None], dK[sl].transpose(0, 2, 1)).transpose(1, 0, 2) - dX @ K.T  # (k, P, m)
            J[ix, rest[sl]] = dX.transpose(2, 0, 1).reshape(n * k, P)
            J[iu, rest[sl]] = dU.transpose(2, 0, 1).reshape(m * k, P)
            if tr.rows.size:
                dXr, dUr = dX[tr.rows], dU[tr.rows]
                J[ixi, rest[sl]] = (2 * np.einsum("ki,kpi->kp", XS, dXr) + 2 * np.einsum("ki,kpi->kp", UR, dUr)
                                    + np.einsum("ki,pij,kj->kp", Xr, dS[sl], Xr)
                                    + np.einsum("ki,pij,kj->kp", Ur, dR[sl], Ur))
                if N is not None:
                    J[ixi, rest[sl]] += 2 * np.einsum("ki,pij,kj->kp", Xr, dN[sl], Ur)
    if rel is not None:
        rest = np.concatenate([rest, np.arange(lay.point.start, lay.point.stop)])
        h = steps_of(lay, theta, rel)
        for a in range(0, rest.size, BATCH // 2):
            idx = rest[a:a + BATCH // 2]
            E = np.zeros((idx.size, theta.size))
            E[np.arange(idx.size), idx] = h[idx]
            plus = means(des, lay, theta + E, system)
            minus = means(des, lay, theta - E, system)
            J[:, idx] = ((plus - minus) / (2 * h[idx])[:, None]).T
    return J


def directions(lay: Layout, idx) -> tuple:
    """``(dS, dR, dA, dB)`` (P, ·, ·) of the unit perturbation of each parameter ``idx`` (cost or system).

    ``vech`` entries perturb both symmetric places; ``vec A`` and ``vec B`` one entry each.
    """
    n, m = lay.n, lay.m
    idx = np.asarray(idx, int)
    P = idx.size
    dS, dR = np.zeros((P, n, n)), np.zeros((P, m, m))
    dA, dB = np.zeros((P, n, n)), np.zeros((P, n, m))
    rows = np.arange(P)
    iu, ju = np.triu_indices(n)
    ir, jr = np.triu_indices(m)
    s = idx < lay.ns
    dS[rows[s], iu[idx[s]], ju[idx[s]]] = 1.0
    dS[rows[s], ju[idx[s]], iu[idx[s]]] = 1.0
    r = (idx >= lay.ns) & (idx < lay.ns + lay.nr)
    dR[rows[r], ir[idx[r] - lay.ns], jr[idx[r] - lay.ns]] = 1.0
    dR[rows[r], jr[idx[r] - lay.ns], ir[idx[r] - lay.ns]] = 1.0
    a = (idx >= lay.system.start) & (idx < lay.system.start + n * n)
    dA.reshape(P, -1)[rows[a], idx[a] - lay.system.start] = 1.0
    b = (idx >= lay.system.start + n * n) & (idx < lay.system.stop)
    dB.reshape(P, -1)[rows[b], idx[b] - lay.system.start - n * n] = 1.0
    return dS, dR, dA, dB


def cross_directions(lay: Layout, idx) -> np.ndarray:
    """``dN`` (P, n, m) of the unit perturbation of each parameter ``idx`` (zero but for ``vec N``'s own)."""
    idx = np.asarray(idx, int)
    dN = np.zeros((idx.size, lay.n * lay.m))
    c = (idx >= lay.N.start) & (idx < lay.N.stop)
    dN[np.flatnonzero(c), idx[c] - lay.N.start] = 1.0
    return dN.reshape(idx.size, lay.n, lay.m)


def _lyapunov(Acl: np.ndarray, Q: np.ndarray, discrete: bool) -> np.ndarray:
    """``X`` (P, n, n) of ``Acl'X + X Acl = -Q`` (continuous) or ``X - Acl'X Acl = Q`` (discrete), every ``Q`` at once.

    One factorisation of the Kronecker operator (row-major ``vec``) serves all right-hand sides; past
    n = 30 (an n² × n² system) each is solved by Bartels–Stewart instead.
    """
    n = Acl.shape[0]
    if n <= 30:
        I = np.eye(n)
        if discrete:
            L, rhs = np.eye(n * n) - np.kron(Acl.T, Acl.T), Q
        else:
            L, rhs = np.kron(Acl.T, I) + np.kron(I, Acl.T), -Q
        X = np.linalg.solve(L, rhs.reshape(len(Q), n * n).T).T.reshape(Q.shape)
    else:
        from scipy.linalg import solve_continuous_lyapunov, solve_discrete_lyapunov

        X = np.stack([solve_discrete_lyapunov(Acl.T, q) if discrete else solve_continuous_lyapunov(Acl.T, -q)
                      for q in Q])
    return 0.5 * (X + X.transpose(0, 2, 1))


def gain_sensitivities(A, B, R, K, P, dS, dR, dA, dB, discrete: bool, dN=None) -> tuple:
    """``(dK, dP)`` (each (P, ·, ·)): the LQR gain's and the Riccati solution's derivatives along each direction.

    The implicit function theorem on the CARE / DARE at the stabilising solution: with
    ``Acl = A - BK`` and ``D = dA - dB K`` (the loop's change at the fixed gain; the gain's own
    change drops out at the optimum), ``dP`` solves the closed loop's Lyapunov equation

    - continuous: ``Acl'dP + dP Acl + dS + K'dR K + D'P + P D = 0``, ``dK = R⁻¹(dB'P + B'dP - dR K)``;
    - discrete: ``dP - Acl'dP Acl = dS + K'dR K + D'P Acl + Acl'P D``, ``dK = H⁻¹(dB'PA + B'dP A + B'P dA
      - dH K)`` with ``H = R + B'PB``, ``dH = dR + dB'PB + B'dP B + B'P dB``.

    ``dN`` (a cross weight's directions; ``K``, ``P`` then those of the cost with ``N``): the stage
    cost under ``K`` gains ``-dN K - K'dN'`` and the gain condition ``dN'`` (python-control's
    ``K = R⁻¹(B'P + N')``, discrete ``H⁻¹(B'PA + N')``).
    """
    Acl = A - B @ K
    D = dA - dB @ K
    Kt = K.T
    Q0 = dS + Kt @ dR @ K
    if dN is not None:
        NK = dN @ K
        Q0 = Q0 - NK - NK.transpose(0, 2, 1)
    if discrete:
        Q = Q0 + D.transpose(0, 2, 1) @ (P @ Acl) + (Acl.T @ P) @ D
        dP = _lyapunov(Acl, Q, True)
        H = R + B.T @ P @ B
        dH = dR + dB.transpose(0, 2, 1) @ (P @ B) + B.T @ dP @ B + (B.T @ P) @ dB
        rhs = dB.transpose(0, 2, 1) @ (P @ A) + B.T @ dP @ A + (B.T @ P) @ dA - dH @ K
        if dN is not None:
            rhs = rhs + dN.transpose(0, 2, 1)
        dK = np.linalg.solve(H, rhs)
    else:
        Q = Q0 + D.transpose(0, 2, 1) @ P + P @ D
        dP = _lyapunov(Acl, Q, False)
        rhs = dB.transpose(0, 2, 1) @ P + B.T @ dP - dR @ K
        if dN is not None:
            rhs = rhs + dN.transpose(0, 2, 1)
        dK = np.linalg.solve(R, rhs)
    return dK, dP


def _expm_frechet(M: np.ndarray, dM: np.ndarray) -> tuple:
    """``(expm(M), L)`` with ``L`` (P, ·, ·) the Fréchet derivative of the exponential at ``M`` along each ``dM``.

    Van Loan's block-triangular exponential: ``expm([[M, dM], [0, M]]) = [[E, L], [0, E]]``.
    """
    from scipy.linalg import expm

    s = M.shape[0]
    if not len(dM):
        return expm(M), dM
    big = np.zeros((len(dM), 2 * s, 2 * s))
    big[:, :s, :s] = M
    big[:, s:, s:] = M
    big[:, :s, s:] = dM
    E = expm(big)
    return E[0, :s, :s], E[:, :s, s:]


def step_sensitivities(A, B, K, dA, dB, dK, h: float, hold: str, dt) -> tuple:
    """``(Φ, G, dΦ, dG)`` of one sampling step (:func:`step`) and its derivatives along each direction."""
    n, m = B.shape
    if dt is not None:
        return A - B @ K, B, dA - dB @ K - B @ dK, dB
    if hold == "zoh":
        M = np.zeros((n + m, n + m))
        M[:n, :n], M[:n, n:] = A, B
        dM = np.zeros((len(dK), n + m, n + m))
        dM[:, :n, :n], dM[:, :n, n:] = dA, dB
        # only the system's directions move the exponential; the cost's move the gain alone
        moves = np.flatnonzero(np.abs(dM).reshape(len(dM), -1).max(axis=1) > 0)
        E, L = _expm_frechet(M * h, dM[moves] * h)
        dE = np.zeros_like(dM)
        dE[moves] = L
        Exu = E[:n, n:]
        dExu = dE[:, :n, n:]
        return (E[:n, :n] - Exu @ K, Exu, dE[:, :n, :n] - dExu @ K - Exu @ dK, dExu)
    q = 4 * m
    M = np.zeros((n + q, n + q))
    M[:n, :n] = A - B @ K
    M[:n, n:n + m] = B
    M[n:n + q - m, n + m:] = np.eye(q - m)
    dM = np.zeros((len(dK), n + q, n + q))
    dM[:, :n, :n] = dA - dB @ K - B @ dK
    dM[:, :n, n:n + m] = dB
    E, L = _expm_frechet(M * h, dM * h)
    return E[:n, :n], E[:n, n:], L[:, :n, :n], L[:, :n, n:]


def information_covariance(J: np.ndarray, weights: np.ndarray, lay: Layout, theta, *, constraint=None,
                           who: str = "crlb") -> np.ndarray:
    """The Cramér–Rao covariance of the cost parameters, the nuisance profiled out.

    ``J`` the Jacobian of the means, ``weights`` each row's ``1/σ`` (the Fisher information is
    ``J' W² J``). The nuisance columns (initial states, ``A``, ``B``) are projected out of the
    cost's (the Schur complement of the information, robust to nuisance the data leave open);
    ``constraint`` (a row over the cost parameters) fixes the scale when no utility is measured:
    the constrained bound ``U (U' F U)⁻¹ U'`` on the constraint's null space ``U``.

    Raises NotIdentifiableError when the data leave a direction of the cost undetermined.
    """
    Jw = J * weights[:, None]
    c = lay.cost
    Jc, Jn = Jw[:, c], np.delete(Jw, np.arange(c.start, c.stop), axis=1)
    if Jn.shape[1]:
        # the nuisance's column space, its rank decided on column-normalised columns
        norms = np.linalg.norm(Jn, axis=0)
        keep = norms > 0
        Q, s, _ = np.linalg.svd(Jn[:, keep] / norms[keep], full_matrices=False)
        Q = Q[:, s > IDENTIFIABLE * s[0]]
        Jc = Jc - Q @ (Q.T @ Jc)
    # in units of each parameter's size (the rank decision and the conditioning then mean the same at any scale)
    # (one size per matrix, its largest entry: a zero entry's column is no less determined than another's)
    scale = np.empty(c.stop - c.start)
    for sl in (slice(0, lay.ns), slice(lay.ns, lay.ns + lay.nr), lay.N):
        if sl.stop > sl.start:
            top = np.abs(theta[sl]).max()
            scale[sl] = top if top > 0 else 1.0
    U = np.eye(Jc.shape[1])
    if constraint is not None:
        _, _, vt = np.linalg.svd(np.atleast_2d(constraint) * scale)
        U = vt[np.atleast_2d(constraint).shape[0]:].T
    Jr = (Jc * scale) @ U
    sv = np.linalg.svd(Jr, compute_uv=False)
    if sv.size == 0 or not np.isfinite(sv).all():
        raise SolverError(f"{who}: the information matrix is not finite", status="numerical-failure")
    loose = int(np.sum(sv <= IDENTIFIABLE * sv[0])) if sv[0] > 0 else sv.size
    if loose:
        raise NotIdentifiableError(
            f"{who}: the data do not determine the cost: the Fisher information of (S, R) is singular in {loose} "
            f"direction(s) (singular values below {IDENTIFIABLE:g} of the largest), so no unbiased estimator has a "
            "finite variance; record probed (exploratory) trajectories, measure the utility on more samples, or fix "
            "the scale", dimension=loose)
    Fr = Jr.T @ Jr
    Cr = np.linalg.inv(Fr)
    D = np.diag(scale) @ U
    return D @ Cr @ D.T


def _channel_rms(des):
    out = []
    for tr in des.tracks:
        rx = np.sqrt(np.mean(tr.X ** 2, axis=0))
        ru = np.sqrt(np.mean(tr.U ** 2, axis=0))
        rxi = np.sqrt(np.mean(tr.xi ** 2)) if tr.xi.size else None
        out.append((rx, ru, rxi))
    return out


def noise_weights(des, dataset, noise=None, who: str = "crlb") -> np.ndarray:
    """Each channel's noise standard deviation, in the order of :meth:`Design.channel_sizes`.

    ``noise``: None (estimated from the data, :func:`ioc.statistics.noise.estimate_noise`), a number
    (that fraction of each channel's RMS, as :func:`ioc.simulate_dataset` adds it), or a dict
    ``{"x", "u", "xi"}`` of absolute standard deviations (scalars, per channel, or per trajectory
    and channel).
    """
    T, n, m = len(des.tracks), des.n, des.m
    rms = _channel_rms(des)
    if noise is None:
        from ..statistics.noise import estimate_noise

        model = estimate_noise(dataset)
        sx, su, sxi = np.asarray(model.x, float), np.asarray(model.u, float), np.asarray(model.xi, float)
    elif isinstance(noise, dict):
        unknown = set(noise) - {"x", "u", "xi"}
        if unknown:
            raise InputError(f"{who}: noise has unknown keys {sorted(unknown)}; use 'x', 'u' and 'xi'")
        try:
            sx = np.broadcast_to(np.asarray(noise.get("x", 0.0), float), (T, n)).copy()
            su = np.broadcast_to(np.asarray(noise.get("u", 0.0), float), (T, m)).copy()
            sxi = np.broadcast_to(np.asarray(noise.get("xi", 0.0), float), (T,)).copy()
        except ValueError:
            raise InputError(f"{who}: noise's 'x', 'u', 'xi' must be scalars or of shapes ({n},) / ({T}, {n}), "
                             f"({m},) / ({T}, {m}) and ({T},)") from None
    else:
        if isinstance(noise, bool) or not isinstance(noise, (int, float, np.integer, np.floating)):
            raise InputError(f"{who}: noise must be None (estimated), a relative level or a dict of standard "
                             f"deviations, got {type(noise).__name__}")
        sx = np.array([noise * r[0] for r in rms])
        su = np.array([noise * r[1] for r in rms])
        sxi = np.array([noise * (r[2] or 0.0) for r in rms])
    for name, s in (("x", sx), ("u", su), ("xi", sxi)):
        if not np.isfinite(s).all() or (s < 0).any():
            raise InputError(f"{who}: noise {name!r} must be finite and non-negative")
    out = []
    for i, tr in enumerate(des.tracks):
        rx, ru, rxi = rms[i]
        out += list(np.maximum(sx[i], NOISE_FLOOR * np.maximum(rx, 1e-300)))
        out += list(np.maximum(su[i], NOISE_FLOOR * np.maximum(ru, 1e-300)))
        if tr.xi.size:
            out.append(max(float(sxi[i]), NOISE_FLOOR * max(rxi, 1e-300)))
    return np.array(out)


def system_least_squares(Rl, n: int, m: int) -> np.ndarray:
    """``[A' ; B']`` (``A - I`` in discrete time): least squares on the factor ``Rl`` of ``[Ix, Iu, δx]``."""
    return np.linalg.lstsq(Rl[:, :n + m], Rl[:, n + m:], rcond=None)[0]


def system_bias(stats) -> np.ndarray | None:
    """The errors-in-variables bias of :func:`identified_system`'s least squares, as ``[A' ; B']``, or None.

    Noise on both sides of ``δx = A Ix + B Iu`` biases the estimate (in discrete time, one step at
    a time, by about the dynamics' own size at 1 % noise). Fresh noise of the estimated level added
    once more biases it about as much again, so the bias is the mean change of the estimate under
    the statistics' antithetic pair of such draws (the pair cancels the draws' first-order, random
    part). Only for the statistics of the whole data (a resample's fresh-noise rows are the whole
    data's); None without them.
    """
    ren, anti = getattr(stats, "linear_renoised", None), getattr(stats, "linear_antithetic", None)
    if ren is None or anti is None or not np.any(stats.linear) or ren.shape[0] < stats.n + stats.m:
        return None
    n, m = stats.n, stats.m
    return 0.5 * (system_least_squares(ren, n, m) + system_least_squares(anti, n, m)) \
        - system_least_squares(stats.linear, n, m)


def identified_system(stats, bias=None):
    """``(A, B)`` identified from the data's window rows ``[Ix, Iu, δx]`` by least squares, or None.

    ``δx = A Ix + B Iu`` over every window (``δx = (A - I) Σx + B Σu`` in discrete time). None
    when the rows do not determine ``B`` (no exploratory data: ``Iu = -K Ix``). ``bias``: an
    estimate of the least squares' bias as ``[A' ; B']`` (:func:`system_bias`), subtracted.
    """

    n, m = stats.n, stats.m
    Rl = stats.linear
    if Rl.shape[0] < n + m:
        return None
    sv = np.linalg.svd(Rl[:, :n + m], compute_uv=False)
    if sv[-1] <= (n + m) * 1e2 * np.finfo(float).eps * sv[0]:
        return None
    theta = system_least_squares(Rl, n, m)
    if bias is not None:
        theta = theta - bias
    A, B = theta[:n].T, theta[n:].T
    if stats.discrete:
        A = A + np.eye(n)
    return LinearSystem(A, B, stats.dt)
