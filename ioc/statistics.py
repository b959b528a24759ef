"""Block statistics: everything the stats-based methods and the certificate read off the data.

The data are cut into blocks — contiguous runs of whole windows within a trajectory, with the
samples they cover — and each kind of row is reduced per block to a small triangular factor
(``R_b'R_b = F_b'F_b``):

- ``windows`` — the window feature rows ``[svec δxx, svec Ixx, vec Ixu (, svec Iuu)]``;
- ``utility`` — the utility rows ``[Fx, Fu, -ξ]`` of the measured samples;
- ``gain`` — the gain regressor ``[X, U - V]`` of every sample.

The total factor of a kind is the QR reduction of its block factors: a fit costs the same
whatever the length of the data, the blocks give the uncertainty (the cluster sandwich over
blocks, the block bootstrap) without touching the samples again, and two sets of statistics
merge by one more QR (a tree of reductions: chunks of a long log, Dask partitions).

Beside the data's own factors, the certificate needs what noise and quadrature alone would do
to the same rows (docs/design.md §4.5): the statistics also hold the factors of

- the difference the data's estimated noise makes (``*_noise``): the rows recomputed from the
  data with fresh noise of the estimated level added, minus the rows of the data;
- the estimated quadrature error (``windows_quad``, ``linear_quad``): a second rule of the
  same order, the difference scaled to estimate the first rule's error
  (:func:`ioc.moments.alternative_rule`), and ``windows_corrected`` (the rows plus that error);
- the system-check rows ``[Ix, Iu, dx]`` (continuous) or ``[x_k, u_k, x_{k+1}]`` (discrete).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .linalg import canonical_factor, qr_reduce, vech_size
from .model import MIN_WINDOW, Dataset
from .moments import _CHUNK, alternative_rule, check_utility, choose_rule, sample_rows, segment_features

__all__ = ["Statistics", "BlockFactors", "compute_statistics", "TARGET_BLOCKS"]

#: Blocks per dataset aimed at: enough for a sandwich or a bootstrap over blocks, few enough that
#: every block holds many windows.
TARGET_BLOCKS = 48


def _qr(M: np.ndarray, cols: int) -> np.ndarray:
    """Upper-triangular factor of the rows ``M`` (``min(rows, cols) × cols``)."""
    if M.shape[0] == 0:
        return np.zeros((0, cols))
    return canonical_factor(np.linalg.qr(M, mode="r"))


@dataclass
class BlockFactors:
    """Per-block triangular factors of one kind of rows and their total.

    Attributes
    ----------
    blocks : list of ndarray
        ``R_b`` (at most ``d`` rows each, ``d`` columns).
    total : ndarray
        Factor of all the rows.
    rows : ndarray of int
        Rows per block.
    """

    blocks: list
    total: np.ndarray
    rows: np.ndarray

    @property
    def count(self) -> int:
        return int(self.rows.sum())

    @property
    def d(self) -> int:
        return self.total.shape[1]

    def combined(self, index) -> np.ndarray:
        """Factor of the rows of the blocks ``index`` (with repetition: a bootstrap resample)."""
        return qr_reduce((self.blocks[i] for i in index), out_cols=self.d)

    def leave_one_out(self) -> list:
        """Factors with each block removed in turn (prefix and suffix reductions: O(B d³))."""
        B = len(self.blocks)
        prefix, suffix = [np.zeros((0, self.d))], [np.zeros((0, self.d))] * (B + 1)
        for b in range(B):
            prefix.append(_qr(np.vstack([prefix[-1], self.blocks[b]]), self.d))
        for b in range(B - 1, -1, -1):
            suffix[b] = _qr(np.vstack([suffix[b + 1], self.blocks[b]]), self.d)
        return [_qr(np.vstack([prefix[b], suffix[b + 1]]), self.d) for b in range(B)]


@dataclass
class Statistics:
    """The reduced statistics of a dataset (see the module notes). All arrays in the data's units.

    Attributes
    ----------
    n, m : int
    dt : float or None
        Sampling period of discrete-time data.
    window : int
    rule : str
        Quadrature rule (``"mixed"`` when trajectories differ); ``"sum"`` in discrete time.
    windows, utility, gain : BlockFactors
    windows_noise, windows_quad, windows_corrected : ndarray
        Total factors (see the module notes).
    windows_renoised, utility_renoised, linear_renoised : ndarray
        Total factors of the rows recomputed with fresh noise (the certificate's perturbed fit).
    linear_corrected : ndarray
        The system-check rows with their estimated quadrature error removed.
    utility_noise, gain_noise : ndarray
        Factors of the rows' noise differences (utility) and of the re-noised gain rows.
    linear, linear_noise, linear_quad : ndarray
        System-check rows: the data's, the noise difference, the quadrature error.
    block_trajectory : ndarray of int
        Trajectory of every block.
    noise : NoiseModel
    exploratory_utility : int
        Utility samples on trajectories with a probe.
    """

    n: int
    m: int
    dt: float | None
    window: int
    rule: str
    windows: BlockFactors
    utility: BlockFactors
    gain: BlockFactors
    windows_noise: np.ndarray
    windows_quad: np.ndarray
    windows_corrected: np.ndarray
    windows_renoised: np.ndarray
    utility_renoised: np.ndarray
    linear_renoised: np.ndarray
    linear_corrected: np.ndarray
    utility_noise: np.ndarray
    gain_noise: np.ndarray
    linear: np.ndarray
    linear_noise: np.ndarray
    linear_quad: np.ndarray
    block_trajectory: np.ndarray
    block_exploratory: np.ndarray
    noise: object
    samples: int
    exploratory_utility: int
    has_probe: bool
    trajectory_names: list = field(default_factory=list)

    @property
    def discrete(self) -> bool:
        return self.dt is not None

    @property
    def blocks(self) -> int:
        return len(self.windows.blocks)

    @property
    def utility_count(self) -> int:
        return self.utility.count

    def reduced_utility(self):
        return self.utility.total if self.utility.count else None

    def perturbed(self, kind: str) -> Statistics:
        """The statistics as a fit sees them with the data perturbed (the certificate's second fit).

        ``"noise"``: every total factor recomputed from the data with fresh noise of the estimated
        level; ``"quadrature"``: the window rows with their estimated quadrature error removed.
        The block factors are kept (they serve the uncertainty, not a fit).
        """
        from dataclasses import replace

        def swap(f: BlockFactors, total):
            return BlockFactors(f.blocks, total, f.rows)

        if kind == "noise":
            return replace(self, windows=swap(self.windows, self.windows_renoised),
                           utility=swap(self.utility, self.utility_renoised), gain=swap(self.gain, self.gain_noise),
                           linear=self.linear_renoised)
        if kind == "quadrature":
            return replace(self, windows=swap(self.windows, self.windows_corrected), linear=self.linear_corrected)
        raise ValueError(f"unknown perturbation {kind!r}")


def _block_bounds(windows: np.ndarray, target: int) -> list:
    """Per trajectory, window boundaries of its blocks (about ``target`` blocks in all, ≥1 window each)."""
    total = max(int(windows.sum()), 1)
    out = []
    for w in windows:
        nb = int(np.clip(round(target * w / total), 1, w))
        edges = np.unique(np.linspace(0, w, nb + 1).round().astype(int))
        out.append(edges)
    return out


class _Accumulator:
    """Row blocks reduced as they come: per-block factors and a running total."""

    def __init__(self, cols: int, per_block: bool = True):
        self.cols = cols
        self.per_block = per_block
        self.blocks, self.rows = [], []
        self.total = np.zeros((0, cols))

    def add(self, M: np.ndarray):
        M = np.asarray(M, float).reshape(-1, self.cols)
        R = _qr(M, self.cols)
        if self.per_block:
            self.blocks.append(R)
            self.rows.append(M.shape[0])
        self.total = _qr(np.vstack([self.total, R]), self.cols)

    def factors(self) -> BlockFactors:
        return BlockFactors(self.blocks, self.total, np.array(self.rows, int))


def compute_statistics(dataset: Dataset, window: int | None = None, *, target_blocks: int = TARGET_BLOCKS,
                       rule: str = "auto", seed: int = 0) -> Statistics:
    """Block statistics of an in-memory dataset (see the module notes).

    Parameters
    ----------
    dataset : Dataset
    window : int, optional
        Sample intervals per window (default 10 in continuous time, 1 in discrete time).
    target_blocks : int
        Blocks aimed at over the whole dataset.
    rule : {"auto", "simpson", "cubic", "trapezoid"}
        Quadrature rule in continuous time.
    seed : int
        Seeds the noise re-injection (one independent stream per trajectory and channel).
    """
    from .noise import estimate_noise

    discrete = dataset.is_discrete
    L = int(window or (1 if discrete else 10))
    if L < (1 if discrete else MIN_WINDOW):
        raise InputError(f"window must be at least {1 if discrete else MIN_WINDOW} sample intervals, got {L}")
    n, m = dataset.n, dataset.m
    d = 2 * vech_size(n) + n * m + (vech_size(m) if discrete else 0)
    du = vech_size(n) + vech_size(m) + 1
    counts = np.array([(tr.k - 1) // L for tr in dataset])
    for idx, (tr, w) in enumerate(zip(dataset, counts)):
        if w == 0:
            raise InputError(f"trajectory {tr.name or idx} has {tr.k} samples, fewer than one window of {L} intervals")
    noise = estimate_noise(dataset)
    acc = {"windows": _Accumulator(d), "utility": _Accumulator(du), "gain": _Accumulator(n + m)}
    tot = {k: _Accumulator(c, per_block=False) for k, c in
           (("windows_noise", d), ("windows_quad", d), ("windows_corrected", d), ("windows_renoised", d),
            ("utility_noise", du), ("utility_renoised", du),
            ("gain_noise", n + m), ("linear", 2 * n + m), ("linear_noise", 2 * n + m), ("linear_quad", 2 * n + m),
            ("linear_renoised", 2 * n + m), ("linear_corrected", 2 * n + m))}
    rules, block_traj, block_expl = set(), [], []
    util_expl, util_count, util_zero, util_inputs = 0, 0, True, False
    for idx, (tr, edges) in enumerate(zip(dataset, _block_bounds(counts, target_blocks))):
        r = choose_rule(tr, L, rule, discrete)
        alt, factor, exact = alternative_rule(r, L)
        rules.add(r)
        # the same trajectory with fresh noise of the estimated level (independent stream per channel)
        rngs = [np.random.default_rng([seed, idx, c]) for c in range(3)]
        noisy = _reinject(tr, noise, idx, rngs)
        names = (r,) if alt is None else (r, alt)
        w = int(edges[-1])
        F, lin, Fa, lina, Fn, linn = [], [], [], [], [], []
        for start in range(0, w, _CHUNK):  # whole trajectory at once, in chunks that bound memory
            count = min(w, start + _CHUNK) - start
            feats = segment_features(tr.t, tr.X, tr.U, L, names, start, count)
            F.append(feats[r][0])
            lin.append(feats[r][1])
            if alt is not None:
                Fa.append(feats[alt][0])
                lina.append(feats[alt][1])
            fn = segment_features(noisy.t, noisy.X, noisy.U, L, (r,), start, count)[r]
            Fn.append(fn[0])
            linn.append(fn[1])
        F, lin, Fn, linn = (np.vstack(a) for a in (F, lin, Fn, linn))
        tot["windows_noise"].add(Fn - F)
        tot["windows_renoised"].add(Fn)
        tot["linear"].add(lin)
        tot["linear_noise"].add(linn - lin)
        tot["linear_renoised"].add(linn)
        if alt is not None:
            Eq = factor * (np.vstack(Fa) - F)  # the estimated (signed) quadrature error of the rows
            tot["windows_quad"].add(Eq)
            tot["windows_corrected"].add(F - Eq if exact else F)
            Eql = factor * (np.vstack(lina) - lin)
            tot["linear_quad"].add(Eql)
            tot["linear_corrected"].add(lin - Eql if exact else lin)
        else:
            tot["windows_corrected"].add(F)
            tot["linear_corrected"].add(lin)
        V = tr.V
        for b0, b1 in zip(edges[:-1], edges[1:]):
            acc["windows"].add(F[b0:b1])
            # samples of this block: from its first window's start to the next block's first sample;
            # their rows are built block by block, so no (samples × features) array is ever whole
            s0, s1 = int(b0) * L, (int(b1) * L if b1 < edges[-1] else tr.k)
            cut = slice(s0, s1)
            Z, U_rows, _ = sample_rows(tr.X[cut], tr.U[cut], None if V is None else V[cut],
                                       None if tr.xi is None else tr.xi[cut])
            Zn, Un, _ = sample_rows(noisy.X[cut], noisy.U[cut], None if V is None else V[cut],
                                    None if noisy.xi is None else noisy.xi[cut])
            acc["gain"].add(Z)
            tot["gain_noise"].add(Zn)
            if U_rows is None:
                acc["utility"].add(np.zeros((0, du)))
            else:
                acc["utility"].add(U_rows)
                tot["utility_noise"].add(Un - U_rows)
                tot["utility_renoised"].add(Un)
                util_zero &= not np.any(U_rows[:, -1])
                util_inputs |= bool(np.any(U_rows[:, vech_size(n):-1]))
                util_count += U_rows.shape[0]
                util_expl += U_rows.shape[0] if tr.is_exploratory else 0
            block_traj.append(idx)
            block_expl.append(tr.is_exploratory)
    check_utility(util_count, util_zero, util_inputs)
    return Statistics(
        n=n, m=m, dt=dataset.dt, window=L, rule=rules.pop() if len(rules) == 1 else "mixed",
        windows=acc["windows"].factors(), utility=acc["utility"].factors(), gain=acc["gain"].factors(),
        windows_noise=tot["windows_noise"].total, windows_quad=tot["windows_quad"].total,
        windows_corrected=tot["windows_corrected"].total, windows_renoised=tot["windows_renoised"].total,
        utility_renoised=tot["utility_renoised"].total, utility_noise=tot["utility_noise"].total,
        linear_renoised=tot["linear_renoised"].total, linear_corrected=tot["linear_corrected"].total,
        gain_noise=tot["gain_noise"].total, linear=tot["linear"].total, linear_noise=tot["linear_noise"].total,
        linear_quad=tot["linear_quad"].total, block_trajectory=np.array(block_traj, int),
        block_exploratory=np.array(block_expl, bool), noise=noise, samples=dataset.n_samples,
        exploratory_utility=util_expl, has_probe=dataset.has_probe, trajectory_names=[tr.name for tr in dataset])


def _reinject(tr, noise, idx, rngs):
    """``tr`` with fresh noise of the estimated level on X, U and ξ (one generator per channel)."""
    from .model import Trajectory

    X = tr.X + noise.x[idx] * rngs[0].standard_normal(tr.X.shape)
    U = tr.U + noise.u[idx] * rngs[1].standard_normal(tr.U.shape)
    xi = None if tr.xi is None else tr.xi + noise.xi[idx] * rngs[2].standard_normal(tr.xi.shape)
    return Trajectory(tr.t, X, U, tr.V, xi, name=tr.name)
