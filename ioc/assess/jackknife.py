"""The delete-a-group jackknife over blocks: the error model of the certificate and the precision.

The blocks of the statistics (:mod:`ioc.statistics.blocks`, runs of whole windows) are gathered
into about :data:`GROUPS` contiguous groups within each trajectory, and the fit is repeated with
each group left out. The spread of any figure of the fit over those replicates estimates its
covariance under the data's own noise, whatever that noise is — white, coloured within a group,
proportional to the signal, heavy-tailed, at any level per channel — since nothing is assumed of
it beyond independence between distant groups (docs/design.md §4.5). Trajectories are strata:
the variance is summed over them, each from its own groups, so that leaving out part of the
exploratory trajectory is never compared with leaving out part of the expert's.

A figure ``d`` (a vector that is zero for a well-specified expert up to noise and quadrature) is
tested by :func:`quadratic_test`: its size ``d'Wd`` in a metric ``W`` against the ``1 - level``
quantile of its null distribution, ``tr(M)·F(h, ν)`` with ``M = W^½ Σ W^½``, ``h`` its
Satterthwaite degrees of freedom and ``ν = (G - H)·h`` those of the jackknife's own estimate
(``G`` groups in ``H`` strata). The quadrature error is a bias, not noise: it is added to the
tolerance as the move the quadrature-corrected statistics make.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..core.qr import qr_factor
from ..statistics.blocks import BlockFactors

__all__ = ["GROUPS", "STEP", "DELETED_KINDS", "group_blocks", "Deletions", "influence_covariance", "metric_size",
           "quadratic_test", "regression_influences"]

#: Groups aimed at over a dataset: enough degrees of freedom for the test (``ν ≥ 15 h``), few refits.
GROUPS = 16
#: How much of a group's weight the influence step removes: small enough that a group of high
#: leverage (a probe's transient) is not extrapolated from its deletion, large against rounding.
STEP = 0.1
#: Kinds of block factors a deleted-group replicate recomputes (those a refit reads; a cross-term fit's refits
#: read "specification" too).
DELETED_KINDS = ("windows", "utility", "gain", "linear_factors")


def group_blocks(stats, groups: int = GROUPS) -> tuple[list, np.ndarray]:
    """``(index, stratum)``: the block indices of each group and the trajectory each lies in.

    Each trajectory gets groups in proportion to its blocks (at least one; at least two where it
    has two blocks, so that it contributes to the variance), each a contiguous run of its blocks.
    """
    traj = np.asarray(stats.block_trajectory)
    total = max(traj.size, 1)
    index, stratum = [], []
    for j in np.unique(traj):
        mine = np.flatnonzero(traj == j)
        g = int(np.clip(round(groups * mine.size / total), min(2, mine.size), mine.size))
        for part in np.array_split(mine, g):
            index.append(part)
            stratum.append(j)
    return index, np.asarray(stratum)


class Deletions:
    """The statistics with a contiguous run of blocks down-weighted, for many runs at O(1) QRs each.

    The prefix and suffix factors of every kind (the blocks before ``a`` and from ``b`` on) are
    reduced where a run starts or ends: a run ``[a, b)`` then costs the QR of
    ``[prefix_a; suffix_b; √w·(its blocks)]``. With ``groups`` (the runs that will be asked for)
    they are reduced at those runs' ends only, each from the previous one (one QR per run, not per
    block); any other run is reduced from the nearest one already known.
    """

    def __init__(self, stats, kinds=DELETED_KINDS, groups=None):
        self.stats = stats
        self.parts = {}
        self._kept = {}  # (a, b, weight, leverage): the statistics already computed (every()'s, or asked for before)
        for kind in kinds:
            f = getattr(stats, kind)
            if f is None:
                continue
            B, d = len(f.blocks), f.d
            # {index: factor of the blocks before it} and {index: factor of the blocks from it on}
            self.parts[kind] = (f, {0: np.zeros((0, d))}, {B: np.zeros((0, d))})
        if groups is not None:
            # each step's factors of every kind in one batched QR (they differ in width: padded with zero columns)
            kinds = list(self.parts)
            for a in sorted({int(np.min(g)) for g in groups}):
                self._extend(kinds, a, True)
            for b in sorted({int(np.max(g)) + 1 for g in groups}, reverse=True):
                self._extend(kinds, b, False)

    def _extend(self, kinds, i, before):
        """The prefix (``before``) or suffix factors at block ``i`` of every kind, from the nearest known ones."""
        todo = [kind for kind in kinds if i not in self.parts[kind][1 if before else 2]]
        stacks = [self._from_nearest(kind, i, before) for kind in todo]
        for kind, R in zip(todo, _batched_factors(stacks, [self.parts[kind][0].d for kind in todo])):
            self.parts[kind][1 if before else 2][i] = R

    def _from_nearest(self, kind, i, before):
        """The rows whose factor is the prefix (``before``) or suffix at block ``i``: the nearest known one and the
        blocks between."""
        f, prefix, suffix = self.parts[kind]
        if before:
            k = max(j for j in prefix if j < i)
            return np.vstack([prefix[k], *f.blocks[k:i]])
        k = min(j for j in suffix if j > i)
        return np.vstack([suffix[k], *f.blocks[i:k]])

    def _prefix(self, kind, a):
        prefix = self.parts[kind][1]
        if a not in prefix:
            prefix[a] = qr_factor(self._from_nearest(kind, a, True), self.parts[kind][0].d)
        return prefix[a]

    def _suffix(self, kind, b):
        suffix = self.parts[kind][2]
        if b not in suffix:
            suffix[b] = qr_factor(self._from_nearest(kind, b, False), self.parts[kind][0].d)
        return suffix[b]

    def _rows(self, kind, a, b, weight, moved=None):
        """The rows whose factor is the run ``[a, b)`` at ``weight``: ``[prefix_a; suffix_b; √w·(its blocks)]``
        (``moved``, when given: those blocks' rows to put in instead)."""
        f = self.parts[kind][0]
        pieces = [self._prefix(kind, a), self._suffix(kind, b)]
        if moved is not None:
            pieces.append(moved)
        elif weight > 0.0:
            pieces += [np.sqrt(weight) * f.blocks[i] for i in range(a, b)]
        return np.vstack(pieces)

    def _made(self, key, factors):
        """The statistics of the run ``key[:2]`` from its factors of every kind (kept for :meth:`statistics`)."""
        changes = {kind: BlockFactors(self.parts[kind][0].blocks, R, self.parts[kind][0].rows)
                   for kind, R in factors.items()}
        if "linear_factors" in changes:
            changes["linear"] = changes["linear_factors"].total
        st = self._kept[key] = replace(self.stats, **changes)
        return st

    def statistics(self, group, weight: float = 0.0):
        """The statistics with the blocks ``group`` (a contiguous run) given ``weight`` (0: left out)."""
        a, b = int(np.min(group)), int(np.max(group)) + 1
        key = (a, b, float(weight), None)
        if key in self._kept:
            return self._kept[key]
        return self._made(key, {kind: qr_factor(self._rows(kind, a, b, weight), f.d)
                                for kind, (f, _, _) in self.parts.items()})

    def every(self, groups, weight: float = 0.0, leverage=None) -> list:
        """:meth:`statistics` of each run in ``groups``, the factors of a kind for all of them in one batched QR.

        The certificate asks for about 16 runs of each of four or five kinds: one LAPACK call per kind
        instead of one per run and kind (each factor is :func:`ioc.core.qr.qr_factor`'s of the same rows,
        to rounding).

        ``leverage`` (``{kind: p}``, optional): kinds that are read as the least squares of their last
        columns on their first ``p``. A run's rows of those kinds are down-weighted and their targets moved
        by its leverage excess (:func:`leverage_weighted_rows`), so that the regression's coefficients move
        by exactly ``1 - weight`` times the run's CR2 influence, unbiased for white noise, instead of about
        its plain influence, whose variance is short by ``1 - h`` for a run of leverage ``h``
        (docs/design.md §4.5).
        """
        lev = tuple(sorted((leverage or {}).items())) or None
        runs = [(int(np.min(g)), int(np.max(g)) + 1) for g in groups]
        todo = sorted({r for r in runs if (r[0], r[1], float(weight), lev) not in self._kept})
        factors = {r: {} for r in todo}
        for kind, (f, _, _) in self.parts.items() if todo else ():
            if lev is not None and kind in dict(lev):
                moved = leverage_weighted_rows(f, [range(a, b) for a, b in todo], dict(lev)[kind], 1.0 - weight)
                rows = [self._rows(kind, a, b, weight, z) for (a, b), z in zip(todo, moved)]
            else:
                rows = [self._rows(kind, a, b, weight) for a, b in todo]
            for r, R in zip(todo, _batched_factors(rows, [f.d] * len(rows))):
                factors[r][kind] = R
        for (a, b), fs in factors.items():
            self._made((a, b, float(weight), lev), fs)
        return [self._kept[(a, b, float(weight), lev)] for a, b in runs]


def _batched_factors(stacks: list, widths: list) -> list:
    """:func:`ioc.core.qr.qr_factor` of each row set in ``stacks`` (of ``widths`` columns), by one stacked QR.

    The row sets are padded with rows and trailing columns of zeros. Those change no Householder
    step on the columns before them (zero rows stay zero; a zero column's reflector is the
    identity), so each factor is the leading ``min(rows, width)`` rows and ``width`` columns of its
    padded one's; the signs are made non-negative on the diagonal.
    """
    if not stacks:
        return []
    rows, d = max(s.shape[0] for s in stacks), max(widths)
    if rows == 0:
        return [np.zeros((0, w)) for w in widths]
    buf = np.zeros((len(stacks), rows, d))
    for i, s in enumerate(stacks):
        buf[i, :s.shape[0], :s.shape[1]] = s
    R = np.linalg.qr(buf, mode="r")
    k = min(rows, d)
    sign = np.sign(np.diagonal(R, axis1=1, axis2=2)[:, :k])
    sign[sign == 0] = 1.0
    R[:, :k] *= sign[:, :, None]
    return [R[i, :min(s.shape[0], w), :w] for i, (s, w) in enumerate(zip(stacks, widths))]


#: Leverage at which a group's HC2 weight stops growing: a group that alone carries a direction
#: (leverage 1) cannot say how well the rest determine it, and its weight would be unbounded.
MAX_LEVERAGE = 0.99


def _group_leverage(factor, groups, p: int):
    """``(T, [(Z_g, e_g, Q_g, h_g)])`` of a least squares of ``Y`` on ``X`` over groups, or None.

    ``factor`` holds the block factors of the rows ``[X (p columns), Y]``. Per group: its stacked
    block rows ``Z_g`` (an orthogonal transform of its rows, which leaves every formula here
    unchanged), its residuals ``e_g = Y_g - X_g b`` at the least squares ``b`` on all rows, and its
    leverage ``H_g = W W' = Q_g diag(h_g) Q_g'`` (``W = X_g T``, ``T T' = (X'X)⁺``; ``h_g`` clipped
    at :data:`MAX_LEVERAGE`), from the thin SVD of ``W``: ``I - H_g`` is the identity off range ``Q_g``,
    and the rows × rows ``H_g`` is never formed.
    """
    Rt = factor.total
    if Rt.shape[0] == 0:
        return None
    # (X'X)⁺ from the SVD of the factor itself (never its square: cubes of the state span decades)
    U, sv, Vt = np.linalg.svd(Rt[:, :p], full_matrices=False)
    keep = sv > 1e-12 * sv[0] if sv.size and sv[0] > 0 else np.zeros(sv.size, bool)
    if not keep.any():
        return None
    T = Vt[keep].T / sv[keep]  # X⁺ = T U', (X'X)⁺ = T T'
    b = T @ (U[:, keep].T @ Rt[:, p:])
    out = []
    for idx in groups:
        Z = np.vstack([factor.blocks[i] for i in idx] or [np.zeros((0, Rt.shape[1]))])
        e = Z[:, p:] - Z[:, :p] @ b
        if Z.shape[0] == 0:
            out.append((Z, e, np.zeros((0, 0)), np.zeros(0)))
            continue
        Q, sw, _ = np.linalg.svd(Z[:, :p] @ T, full_matrices=False)
        out.append((Z, e, Q, np.clip(sw ** 2, 0.0, MAX_LEVERAGE)))
    return T, out


def leverage_weighted_rows(factor, groups, p: int, step: float) -> list:
    """Per group, its rows down-weighted by ``step`` with their targets moved by the group's leverage excess.

    ``factor`` holds the block factors of ``[X (p columns), Y]``, a least squares of ``Y`` on ``X``.
    A group's rows ``Z`` are weighted ``1 - step`` and their targets moved by
    ``s = step/(1 - step)·((I - step H_g)(I - H_g)^-½ - I) e_g`` (``H_g`` its leverage, ``e_g`` its
    residuals): refitting the least squares then moves its coefficients by exactly
    ``-step·(X'X)⁻¹X_g'(I - H_g)^-½ e_g``, ``step`` times the group's CR2 influence, where the weight
    alone moves them by ``-step·(X'X)⁻¹X_g'(I - step H_g)⁻¹e_g``, whose spread is short by about
    ``1 - h`` for a group of leverage ``h``. A fit that reads these rows beside other equations (sdp)
    still sees the group down-weighted, so its replicates keep its own residual (misfit included);
    the move adds the leverage's excess of this regression alone. Where the regression is not
    determined the plain weight stands.
    """
    made = _group_leverage(factor, groups, p)
    plain = np.sqrt(1.0 - step)
    if made is None:
        return [plain * np.vstack([factor.blocks[i] for i in idx] or [np.zeros((0, factor.d))]) for idx in groups]
    out = []
    for Z, e, Q, h in made[1]:
        excess = step / (1.0 - step) * ((1.0 - step * h) / np.sqrt(1.0 - h) - 1.0)
        out.append(plain * np.hstack([Z[:, :p], Z[:, p:] - Q @ (excess[:, None] * (Q.T @ e))]))
    return out


def regression_influences(factor, groups, base: int, extra: int, targets: int):
    """Per-group HC2 influences on the ``extra`` regressors' coefficients (flattened column-major), or None.

    ``factor`` holds the block factors of the rows ``[base, extra, targets]``. Group ``g``'s
    influence is Bell and McCaffrey's ``(X'X)⁻¹ X_g' (I - H_g)^-½ e_g`` with ``H_g`` its
    leverage, computed on the stacked block factors (an orthogonal transform of its rows, which
    leaves the formula unchanged). The plain sandwich (``H_g`` dropped) is too small where a few
    groups carry the excitation, as the start of a decaying trajectory does: p-values below 0.01
    on 10–12 % of well-specified datasets (docs/design.md §4.5).
    """
    made = _group_leverage(factor, groups, base + extra)
    if made is None:
        return None
    T, rows = made
    out = []
    for Z, e, Q, h in rows:
        if Z.shape[0] == 0:
            out.append(np.zeros(extra * targets))
            continue
        c = e + Q @ ((1.0 / np.sqrt(1.0 - h) - 1.0)[:, None] * (Q.T @ e))  # (I - H_g)^-½ e_g
        delta = T @ ((Z[:, :base + extra] @ T).T @ c)
        out.append(delta[base:].ravel(order="F"))
    return np.array(out)


def metric_size(v, metric=None) -> float:
    """``sqrt(v' W v)`` (``W`` the identity when None), never negative from rounding."""
    v = np.ravel(v)
    return float(np.sqrt(max(v @ (v if metric is None else metric @ v), 0.0)))


def influence_covariance(influences: np.ndarray, stratum: np.ndarray) -> tuple[np.ndarray, int]:
    """``(Σ, df)``: the stratified sandwich of per-group influences (rows of ``influences``).

    ``Σ = Σ_h G_h/(G_h - 1) Σ_{g∈h} (δ_g - δ̄_h)(δ_g - δ̄_h)'`` over strata with at least two
    groups; ``df = Σ_h (G_h - 1)``.
    """
    D = np.asarray(influences, float)
    p = D.shape[1] if D.ndim == 2 else 0
    cov, df = np.zeros((p, p)), 0
    for h in np.unique(stratum):
        Dh = D[stratum == h]
        if Dh.shape[0] < 2:
            continue
        E = Dh - Dh.mean(axis=0)
        cov += Dh.shape[0] / (Dh.shape[0] - 1) * (E.T @ E)
        df += Dh.shape[0] - 1
    return 0.5 * (cov + cov.T), df


@dataclass
class QuadraticTest:
    """The outcome of :func:`quadratic_test` (all sizes are square roots of ``d'Wd``)."""

    value: float
    tolerance: float
    p_value: float
    dof: float
    noise: float
    bias: float

    @property
    def passed(self) -> bool:
        return bool(self.value <= self.tolerance)


def quadratic_test(d, cov, df, level, metric=None, bias=None, floor: float = 0.0) -> QuadraticTest:
    """Is ``sqrt(d'Wd)`` larger than noise of covariance ``cov`` (estimated on ``df`` dof) explains?

    The noise part of the tolerance is the ``1 - level`` quantile of ``sqrt(d'Wd)`` under
    ``d ~ N(0, cov)`` (Satterthwaite's scaled F, see the module notes); the bias part is the
    size of ``bias`` in the same metric; ``floor`` (the arithmetic's) is added last.
    """
    from ..core.distributions import fisher_isf, fisher_sf

    d = np.asarray(d, float).ravel()
    W = np.eye(d.size) if metric is None else 0.5 * (metric + metric.T)
    value = metric_size(d, W)
    # eigenvalues of W^½ Σ W^½ are those of Σ W (both symmetric PSD)
    w, V = np.linalg.eigh(W)
    half = (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T
    lam = np.clip(np.linalg.eigvalsh(half @ cov @ half), 0.0, None)
    trace = float(lam.sum())
    b = 0.0 if bias is None else metric_size(bias, W)
    if trace <= 0.0 or df < 1:
        return QuadraticTest(value, b + floor, float(value <= b + floor), 0.0, 0.0, b)
    h = trace ** 2 / float(np.sum(lam ** 2))
    nu = df * h
    noise = float(np.sqrt(trace * fisher_isf(level, h, nu)))
    p = float(fisher_sf(max(value - b - floor, 0.0) ** 2 / trace, h, nu))
    return QuadraticTest(value, noise + b + floor, p, h, noise, b)

