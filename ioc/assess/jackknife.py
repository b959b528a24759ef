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

from ..core.linalg import orthonormalizer
from ..core.qr import qr_factor
from ..statistics.blocks import BlockFactors

_TINY = np.finfo(float).tiny

__all__ = ["GROUPS", "STEP", "DELETED_KINDS", "group_blocks", "grouped_statistics", "Deletions", "influence_covariance",
           "metric_size", "quadratic_test", "regression_influences", "sandwich_working_model"]

#: Groups aimed at over a dataset: enough degrees of freedom for the test (``ν ≥ 15 h``), few refits.
GROUPS = 16
#: How much of a group's weight the influence step removes: small enough that a group of high
#: leverage (a probe's transient) is not extrapolated from its deletion, large against rounding.
STEP = 0.1
#: Kinds of block factors a deleted-group replicate recomputes (those a refit reads; a cross-term fit's refits
#: read "specification" too; where no refit reads the runs, the certificate leaves out "windows", which only a
#: refit and the model-free fixed-point figure read).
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


def grouped_statistics(stats, groups: int = GROUPS):
    """The statistics with the blocks of each :func:`group_blocks` group merged into one block.

    The totals are unchanged (so is any fit); only the clusters a sandwich over blocks sums over
    change: contiguous runs of about ``B / groups`` blocks, long enough that noise correlated over
    neighbouring blocks (AR(1) at φ = 0.9 on short trajectories) stays within one (docs/design.md §8).
    """
    index, stratum = group_blocks(stats, groups)

    def merged(f):
        if f is None:
            return None
        rows = np.asarray(f.rows)
        return BlockFactors([qr_factor(np.vstack([f.blocks[i] for i in idx]), f.d) for idx in index], f.total,
                            np.array([int(rows[idx].sum()) for idx in index]))

    first = None if stats.block_first_sample is None else np.asarray(stats.block_first_sample)[
        [int(idx[0]) for idx in index]]
    exploratory = np.asarray(stats.block_exploratory)
    return replace(stats, block_trajectory=np.asarray(stratum), block_first_sample=first,
                   block_exploratory=np.array([bool(np.any(exploratory[idx])) for idx in index]),
                   **{kind: merged(getattr(stats, kind)) for kind in DELETED_KINDS + ("policy", "specification")})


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

    def every(self, groups, weight: float = 0.0, leverage=None, designs=None) -> list:
        """:meth:`statistics` of each run in ``groups``, the factors of a kind for all of them in one batched QR.

        The certificate asks for about 16 runs of each of four or five kinds: one LAPACK call per kind
        instead of one per run and kind (each factor is :func:`ioc.core.qr.qr_factor`'s of the same rows,
        to rounding).

        ``leverage`` (``{kind: p}``, optional): kinds that are read as the least squares of their last
        columns on their first ``p``. A run's rows of those kinds are down-weighted and their targets moved
        by its leverage excess (:func:`leverage_weighted_rows`), so that the regression's coefficients move
        by exactly ``1 - weight`` times the run's CR2 influence, unbiased for white noise, instead of about
        its plain influence, whose variance is short by ``1 - h`` for a run of leverage ``h``
        (docs/design.md §4.5). ``designs`` (``{kind: (T, b)}``, optional): for those kinds, the
        leverage and residuals in the fit's own least squares instead of the regression alone
        (:func:`leverage_weighted_rows`).
        """
        designs = designs or {}
        # a design's replicates differ from the regression's own: kept apart (one design per kind and Deletions)
        lev = tuple(sorted((k, (p, k in designs)) for k, p in (leverage or {}).items())) or None
        runs = [(int(np.min(g)), int(np.max(g)) + 1) for g in groups]
        todo = sorted({r for r in runs if (r[0], r[1], float(weight), lev) not in self._kept})
        factors = {r: {} for r in todo}
        for kind, (f, _, _) in self.parts.items() if todo else ():
            if lev is not None and kind in dict(lev):
                moved = leverage_weighted_rows(f, [range(a, b) for a, b in todo], leverage[kind], 1.0 - weight,
                                               designs.get(kind))
                rows = [self._rows(kind, a, b, weight, z) for (a, b), z in zip(todo, moved)]
            else:
                rows = [self._rows(kind, a, b, weight) for a, b in todo]
            for r, R in zip(todo, _batched_factors(rows, [f.d] * len(rows))):
                factors[r][kind] = R
        for (a, b), fs in factors.items():
            self._made((a, b, float(weight), lev), fs)
        return [self._kept[(a, b, float(weight), lev)] for a, b in runs]


#: Padding a row set to a wider batch's width is worth one LAPACK call less while it adds at most this many
#: flops of Householder work (about a call's overhead): the certificate's factors of four kinds at n = 12
#: (85, 30, 27 and 15 columns) were three times their own work padded to the widest.
PADDING_FLOPS = 2e5


def _batched_factors(stacks: list, widths: list) -> list:
    """:func:`ioc.core.qr.qr_factor` of each row set in ``stacks`` (of ``widths`` columns), by stacked QRs.

    The row sets are padded with rows and trailing columns of zeros. Those change no Householder
    step on the columns before them (zero rows stay zero; a zero column's reflector is the
    identity), so each factor is the leading ``min(rows, width)`` rows and ``width`` columns of its
    padded one's; the signs are made non-negative on the diagonal. Sets of much narrower width than
    the widest go in a batch of their own (:data:`PADDING_FLOPS`).
    """
    if not stacks:
        return []
    out = [None] * len(stacks)
    order = sorted(range(len(stacks)), key=lambda i: -widths[i])
    while order:
        # the widest left, and every set whose padding to its width (and rows) costs little
        d, rows = widths[order[0]], stacks[order[0]].shape[0]
        batch = [i for i in order if 2.0 * max(rows, stacks[i].shape[0]) * d * d
                 - 2.0 * stacks[i].shape[0] * widths[i] ** 2 <= PADDING_FLOPS or i == order[0]]
        order = [i for i in order if i not in batch]
        for i, R in zip(batch, _padded_factors([stacks[i] for i in batch], [widths[i] for i in batch])):
            out[i] = R
    return out


def _padded_factors(stacks: list, widths: list) -> list:
    """:func:`_batched_factors` of row sets in one stacked QR (padded to the widest and the longest)."""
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


def _group_leverage(factor, groups, p: int, design=None):
    """``(T, [(Z_g, e_g, W_g)])`` of a least squares of ``Y`` on ``X`` over groups, or None.

    ``factor`` holds the block factors of the rows ``[X (p columns), Y]``. Per group: its stacked
    block rows ``Z_g`` (an orthogonal transform of its rows, which leaves every formula here
    unchanged), its residuals ``e_g = Y_g - X_g b`` at the least squares ``b`` on all rows, and
    ``W_g = X_g T`` (``T T' = (X'X)⁺``), whose ``W_g W_g'`` is the group's leverage ``H_g``: its
    eigenvalues (clipped at :data:`MAX_LEVERAGE`) are those of ``W_g'W_g`` too, and the rows × rows
    ``H_g`` need not be formed.
    ``design`` (``(T, b)``, optional): these rows as part of a larger weighted least squares, ``T T'``
    its inverse normal matrix on their coefficients (times their weight) and ``b`` its answer, in
    place of the regression's own.
    """
    Rt = factor.total
    if Rt.shape[0] == 0:
        return None
    if design is not None:
        T, b = (np.asarray(a, float) for a in design)
        b = b.reshape(p, -1)
    else:
        # (X'X)⁺ from the SVD of the factor itself (never its square: cubes of the state span decades)
        T, U = orthonormalizer(Rt[:, :p])
        if not T.shape[1]:
            return None
        b = T @ (U.T @ Rt[:, p:])
    out = []
    for idx in groups:
        Z = np.vstack([factor.blocks[i] for i in idx] or [np.zeros((0, Rt.shape[1]))])
        out.append((Z, Z[:, p:] - Z[:, :p] @ b, Z[:, :p] @ T))
    return T, out


def leverage_weighted_rows(factor, groups, p: int, step: float, design=None) -> list:
    """Per group, its rows down-weighted by ``step`` with their targets moved by the group's leverage excess.

    ``factor`` holds the block factors of ``[X (p columns), Y]``, a least squares of ``Y`` on ``X``.
    A group's rows ``Z`` are weighted ``1 - step`` and their targets moved by
    ``s = step/(1 - step)·((I - step H_g)(I - H_g)^-½ - I) e_g`` (``H_g`` its leverage, ``e_g`` its
    residuals): refitting the least squares then moves its coefficients by exactly
    ``-step·(X'X)⁻¹X_g'(I - H_g)^-½ e_g``, ``step`` times the group's CR2 influence, where the weight
    alone moves them by ``-step·(X'X)⁻¹X_g'(I - step H_g)⁻¹e_g``, whose spread is short by about
    ``1 - h`` for a group of leverage ``h``. A fit that reads these rows beside other equations (sdp)
    still sees the group down-weighted, so its replicates keep its own residual (misfit included);
    the move adds the leverage's excess of this regression alone. ``design`` (``(T, b)``, see
    :func:`_group_leverage`): the leverage and residuals in the fit's own weighted least squares,
    of which these rows are part (sdp's, beside its optimality conditions, which determine part of
    the cost too, so the rows' leverage there is lower); the fit then moves by ``step`` times the
    group's CR2 influence in that least squares. Where the regression is not determined the plain
    weight stands.
    """
    made = _group_leverage(factor, groups, p, design)
    plain = np.sqrt(1.0 - step)
    if made is None:
        return [plain * np.vstack([factor.blocks[i] for i in idx] or [np.zeros((0, factor.d))]) for idx in groups]
    out = []
    for Z, e, W in made[1]:
        Q, sw, _ = np.linalg.svd(W, full_matrices=False) if Z.shape[0] else (np.zeros((0, 0)), np.zeros(0), None)
        h = np.clip(sw ** 2, 0.0, MAX_LEVERAGE)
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
    for Z, e, W in rows:
        if Z.shape[0] == 0:
            out.append(np.zeros(extra * targets))
            continue
        # W'(I - H_g)^-½ e_g from an eigendecomposition of the smaller of W W' = H_g and W'W (H_g's nonzero
        # eigenvalues, W'H_g = (W'W) W'): a Gram of W, whose norm is at most 1, instead of its SVD (most of
        # the utility-fit test's CPU)
        if W.shape[0] <= W.shape[1]:
            lam, V = np.linalg.eigh(W @ W.T)
            g = W.T @ (e + V @ (_hc2_excess(lam)[:, None] * (V.T @ e)))
        else:
            lam, V = np.linalg.eigh(W.T @ W)
            g = W.T @ e
            g = g + V @ (_hc2_excess(lam)[:, None] * (V.T @ g))
        out.append((T @ g)[base:].ravel(order="F"))
    return np.array(out)


def _hc2_excess(lam):
    """``(1 - h)^-½ - 1`` of a group's leverage eigenvalues, clipped to ``[0,`` :data:`MAX_LEVERAGE` ``]``."""
    return 1.0 / np.sqrt(1.0 - np.clip(lam, 0.0, MAX_LEVERAGE)) - 1.0


def sandwich_working_model(factor, groups, stratum, base: int, extra: int):
    """``(kappa, nu)`` of the groups' sandwich of a regression's extra coefficients, under rows of white noise.

    ``factor`` holds the block factors of ``[base, extra, targets]``. The plain group influences
    ``δ_g = (X'X)⁻¹X_g'e_g`` (leverage dropped, as the 10 % deletions are to first order), summed as
    :func:`influence_covariance` sums them, give the trace ``T = tr(WΣ̂)`` in the regression's metric
    ``W = Ẽ'Ẽ`` (the extra columns profiled on the base ones). For each target a quadratic form
    ``e'Be`` of the residuals ``e = (I - H)ε``: with ``ε`` white at variance ``σ²`` its mean is
    ``σ² tr(B̃)``, ``B̃ = (I - H)B(I - H)``, where the true ``tr(WΣ)`` is ``σ²·extra``, and its
    Satterthwaite degrees of freedom are ``tr(B̃)²/tr(B̃²)`` (Bell and McCaffrey's; Pustejovsky and
    Tipton's for a Wald test). ``kappa = tr(B̃)/extra`` is the sandwich's shortfall (a group that
    carries much of a direction leaves little of its own noise in its residuals), ``nu`` the dof
    times the targets' effective number (``tr(S)²/‖S‖²`` of their residual Gram ``S``). Both depend on
    the design alone: a few groups carrying the excitation make ``kappa`` small and ``nu`` far below
    the groups' count. None where the extra columns carry nothing.

    Every term is a trace of small matrices of the groups' rows in coordinates where ``X`` is
    orthonormal (``H = Σ_g Q_g Q_g'``); the rows × rows ``B`` and ``H`` are never formed.
    """
    p = base + extra
    full = qr_factor(factor.total, factor.total.shape[1])
    if full.shape[0] < p:
        return None
    Tb = orthonormalizer(full[:base, :base])[0]
    Te = orthonormalizer(full[base:p, base:p])[0]
    if Te.shape[1] == 0:
        return None
    # the extra columns profiled on the base ones, orthonormalized: Ẽ = X [-R_bb⁺ R_be; I]
    profile = np.vstack([-np.linalg.pinv(full[:base, :base], rcond=1e-12) @ full[:base, base:p], np.eye(extra)]) @ Te
    Z = [np.vstack([factor.blocks[i] for i in idx] or [np.zeros((0, factor.d))])[:, :p] for idx in groups]
    Qe = [z @ profile for z in Z]
    F = np.array([q.T @ np.hstack([z[:, :base] @ Tb, q]) for z, q in zip(Z, Qe)])  # Qe_g'Q_g
    A = np.array([q.T @ q for q in Qe])
    stratum = np.asarray(stratum)
    w = np.zeros((len(groups), len(groups)))  # T = Σ_ab w_ab e_a'Qe_a Qe_b'e_b (influence_covariance's sum)
    for h in np.unique(stratum):
        sel = np.flatnonzero(stratum == h)
        if sel.size > 1:
            w[np.ix_(sel, sel)] = sel.size / (sel.size - 1) * (np.eye(sel.size) - 1.0 / sel.size)
    K = np.einsum("bir,cjr->bcij", F, F)  # Qe_b'H_bc Qe_c
    tr_b = np.einsum("gg,gii->", w, A)
    tr_bh = np.einsum("ab,baii->", w, K)
    tr_bb = np.einsum("ab,ab,bij,aji->", w, w, A, A)
    tr_bbh = np.einsum("ab,bc,bij,caji->", w, w, A, K, optimize=True)
    U = np.einsum("ab,bcij->acij", w, K)
    tr_bhbh = np.einsum("acij,caji->", U, U)
    mean, square = tr_b - tr_bh, tr_bb - 2.0 * tr_bbh + tr_bhbh
    if mean <= 0.0 or square <= 0.0:
        return None
    Ryy = full[p:, p:]
    S = Ryy.T @ Ryy
    targets = float(np.trace(S) ** 2 / max(np.sum(S * S), _TINY)) if np.any(S) else 1.0
    return float(mean / Te.shape[1]), float(mean ** 2 / square * targets)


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


def quadratic_test(d, cov, df, level, metric=None, bias=None, floor: float = 0.0,
                   max_dof: float | None = None) -> QuadraticTest:
    """Is ``sqrt(d'Wd)`` larger than noise of covariance ``cov`` (estimated on ``df`` dof) explains?

    The noise part of the tolerance is the ``1 - level`` quantile of ``sqrt(d'Wd)`` under
    ``d ~ N(0, cov)`` (Satterthwaite's scaled F, see the module notes); the bias part is the
    size of ``bias`` in the same metric; ``floor`` (the arithmetic's) is added last. ``max_dof``:
    the covariance estimate's own dof at most this (the design's, :func:`sandwich_working_model`).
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
    nu = df * h if max_dof is None else min(df * h, max_dof)
    noise = float(np.sqrt(trace * fisher_isf(level, h, nu)))
    p = float(fisher_sf(max(value - b - floor, 0.0) ** 2 / trace, h, nu))
    return QuadraticTest(value, noise + b + floor, p, h, noise, b)

