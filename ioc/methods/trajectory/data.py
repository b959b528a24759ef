"""Data preparation of the trajectory fit (numpy only).

Everything the objective needs from the data is computed here once, in balanced units:
the balancing itself, the triangular factor of the input residuals, the triangular factor of
the utility rows, and the multiple-shooting layout of the state term (with the probe's jets,
the derivatives of its local cubic interpolant, in continuous time; the held probe samples
themselves in discrete time).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...core.linalg import qr_reduce
from ...data.dataset import Dataset
from ...data.scaling import Scaling
from ...equations.likelihood import input_jets
from ...errors import InputError
from ...statistics.moments import utility_rows

__all__ = ["ShootingGroup", "TrajectoryData", "input_jets", "shooting_groups", "prepare"]


@dataclass(frozen=True)
class ShootingGroup:
    """The multiple-shooting layout of the state term for the trajectories sampled with one step.

    Every trajectory is cut into segments of ``L`` steps (the last one zero-padded and masked);
    segment ``j`` starts at node ``j`` and its last simulated state must equal node ``j + 1``.
    Columns of ``Q``, ``X`` and ``mask`` are the steps of all segments, segment after segment.

    Attributes
    ----------
    h : float
        Sampling step.
    L : int
        Steps per segment.
    nseg : int
        Number of segments (over every trajectory of the group).
    Q : ndarray, shape (q, nseg·L)
        The probe on every step: its jets ``[v, v', v'', v''']`` at the start of the interval
        (``q = 4m``, continuous time) or the sample ``v[k]`` held over it (``q = m``, discrete time).
    X : ndarray, shape (n, nseg·L)
        Measured state at the end of every step (the target).
    mask : ndarray, shape (n, nseg·L)
        1 on real steps, 0 on padding.
    nodes : ndarray, shape (n, nseg)
        Measured state at the start of every segment (the nodes' starting values).
    first : ndarray of int
        Index of each trajectory's first segment (its node is the trajectory's first sample).
    cont_node, cont_seg : ndarray of int
        Continuity pairs: node ``cont_node[i]`` equals the end of segment ``cont_seg[i]``.
    """

    h: float
    L: int
    nseg: int
    Q: np.ndarray
    X: np.ndarray
    mask: np.ndarray
    nodes: np.ndarray
    first: np.ndarray
    cont_node: np.ndarray
    cont_seg: np.ndarray


@dataclass
class TrajectoryData:
    """The data in balanced units and what the objective's terms need.

    Attributes
    ----------
    scaling : Scaling
        The balancing ``x = Dx x̃``, ``u = Du ũ``, ``ξ = c ξ̃`` (so ``S̃ = Dx S Dx / c``,
        ``R̃ = Du R Du / c``, ``P̃ = Dx P Dx / c``): ``Dx``, ``Du`` the RMS of every state and
        input channel, ``c`` the RMS of the measured utility (or, without utility, the unit that
        gives the starting ``R̃`` a trace of ``m``).
    A, B : ndarray
        The balanced model ``Ã = Dx⁻¹ A Dx``, ``B̃ = Dx⁻¹ B Du``.
    dt : float or None
        Sampling period of a discrete-time model (``None``: continuous time).
    trajectories : list of Trajectory
        The balanced trajectories.
    input_factor : ndarray or None
        Triangular factor of ``[X̃, W̃]``, ``W = U - V`` (the input term).
    input_norm : float
        ``Σ‖W̃‖²``, the input term's normalisation.
    utility_factor : ndarray or None
        Triangular factor of the utility rows ``[Fx, Fu, -ξ̃]`` (the utility term); with a cross term
        ``[Fx, Fu, 2 X⊗U, -ξ̃]`` (``X⊗U`` the products ``x_i u_j``, row-major as ``vec N``).
    utility_norm : float
        ``Σξ̃²``.
    groups : list of ShootingGroup
        The state term's shooting layout, one group per sampling step.
    state_norm : float
        Sum of squares of the measured states the state term fits.
    """

    scaling: Scaling
    A: np.ndarray
    B: np.ndarray
    dt: float | None
    trajectories: list
    input_factor: np.ndarray | None = None
    input_norm: float = 1.0
    utility_factor: np.ndarray | None = None
    utility_norm: float = 1.0
    groups: list = field(default_factory=list)
    state_norm: float = 1.0

    @property
    def segments(self) -> int:
        return int(sum(g.nseg for g in self.groups))


def _segments(tr, n: int, m: int, L: int, h: float, discrete: bool):
    """One trajectory cut into segments of ``L`` steps: ``(Q, X, mask, nodes, nseg)`` (see :class:`ShootingGroup`)."""
    N = tr.k - 1
    nseg = -(-N // L)
    pad = nseg * L - N
    V = tr.V if tr.V is not None else np.zeros((tr.k, m))
    q = V[:-1] if discrete else input_jets(V, h)
    return (np.vstack([q, np.zeros((pad, q.shape[1]))]).T, np.vstack([tr.X[1:], np.zeros((pad, n))]).T,
            np.concatenate([np.ones(N), np.zeros(pad)]), tr.X[np.arange(nseg) * L].T, nseg)


def shooting_groups(trajs, n: int, m: int, L: int, dt: float | None = None) -> list[ShootingGroup]:
    """Multiple-shooting layout of the state term, one :class:`ShootingGroup` per sampling step ``h``.

    ``dt``: the sampling period of discrete-time data (one group; the probe enters sample by sample).
    """
    by_step = {}
    for tr in trajs:
        if not tr.is_uniform:
            raise InputError(f"the state objective needs uniformly sampled trajectories; trajectory "
                             f"{tr.name!r} is not (use objective='input')")
        h = float((tr.t[-1] - tr.t[0]) / (tr.k - 1))
        if dt is not None:
            h = float(dt)
        by_step.setdefault(f"{h:.12g}", (h, []))[1].append(_segments(tr, n, m, L, h, dt is not None))
    out = []
    for h, pieces in by_step.values():
        Q, X, mask, nodes, counts = zip(*pieces)
        counts = np.array(counts, int)
        base = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
        out.append(ShootingGroup(
            h=h, L=L, nseg=int(counts.sum()), Q=np.hstack(Q), X=np.hstack(X),
            mask=np.tile(np.concatenate(mask), (n, 1)), nodes=np.hstack(nodes), first=base,
            cont_node=np.concatenate([b + np.arange(1, c) for b, c in zip(base, counts)]).astype(int),
            cont_seg=np.concatenate([b + np.arange(c - 1) for b, c in zip(base, counts)]).astype(int)))
    return out


def prepare(dataset, system, R_init, *, use_input: bool, use_state: bool, use_utility: bool,
            L: int, cross: bool = False) -> TrajectoryData:
    """Balance the data and precompute every data-dependent quantity of the objective.

    ``cross``: the utility rows of a cost with a cross term ``x'Sx + 2x'Nu + u'Ru``.
    """
    n, m = dataset.n, dataset.m
    X, U = dataset.stacked("X", "U")
    channels = Scaling.rms(X, U)
    if use_utility:
        xi = np.concatenate([tr.xi[tr.utility_mask] for tr in dataset if tr.xi is not None])
        c = float(np.sqrt(np.mean(xi ** 2)))
        c = c if c > 0 else 1.0
    else:  # the scale is fixed by tr(R) or R itself: make the warm-start R̃ of order one
        c = float(np.trace(channels.input_weight(R_init))) / m
    scaling = Scaling(channels.dx, channels.du, c)
    trajs = list(scaling.dataset(dataset))
    A, B = scaling.matrices(system.A, system.B)
    data = TrajectoryData(scaling=scaling, A=A, B=B, dt=system.dt, trajectories=trajs)
    if use_input:
        data.input_factor = qr_reduce(np.hstack([tr.X, tr.expert_input]) for tr in trajs)
        data.input_norm = max(float(sum(np.sum(tr.expert_input ** 2) for tr in trajs)), np.finfo(float).tiny)
    if use_utility:
        rows = utility_rows(Dataset(tuple(trajs)))
        if cross:  # the measured samples in utility_rows' order (trajectory by trajectory, ξ finite)
            XU = [(tr.X[mk], tr.U[mk]) for tr in trajs if tr.xi is not None for mk in [np.isfinite(tr.xi)]]
            Xu, Uu = np.vstack([x for x, _ in XU]), np.vstack([u for _, u in XU])
            cross_cols = 2.0 * (Xu[:, :, None] * Uu[:, None, :]).reshape(Xu.shape[0], n * m)
            data.utility_factor = qr_reduce([np.hstack([rows.Fx, rows.Fu, cross_cols, -rows.xi[:, None]])])
        else:
            data.utility_factor = rows.reduced()
        data.utility_norm = float(np.sum(rows.xi ** 2))
    if use_state:
        data.groups = shooting_groups(trajs, n, m, L, system.dt)

        data.state_norm = max(float(sum(np.sum(g.X ** 2) for g in data.groups)), np.finfo(float).tiny)
    return data
