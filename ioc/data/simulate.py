"""Expert-data simulator.

The expert applies ``u = -K_e x + v`` with ``K_e`` from python-control's ``lqr`` (``dlqr`` for a
discrete-time system) and a known probe ``v`` (none, or a sum of sinusoids). A sum of sinusoids
is the output of a linear oscillator, so the closed loop *with* its probe is one autonomous
linear system and every sample is obtained from its matrix exponential (continuous time) or
its matrix powers (discrete time): no ODE-solver tolerance enters the data. A digital
controller of a continuous plant is the discrete-time system :func:`zero_order_hold` gives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.linalg import zero_order_hold_matrices
from ..core.riccati import lqr
from ..errors import InputError
from .dataset import Dataset
from .model import LinearSystem, QuadraticCost, Trajectory, as_matrix, check_dt

__all__ = ["SinusoidProbe", "simulate_trajectory", "simulate_dataset", "add_noise", "TrajectorySpec",
           "zero_order_hold"]


@dataclass(frozen=True)
class SinusoidProbe:
    """Probe ``v_j(t) = Σ_i a_ij sin(ω_i t + φ_ij)``.

    Parameters
    ----------
    frequencies : array_like (f,)
        Angular frequencies ω_i in rad/s (positive).
    amplitudes : float or array_like (f,) or (f, m)
        Amplitudes a_ij; a vector applies to every input.
    seed : int
        Seeds the random phases φ_ij (uniform on [0, 2π)) unless ``phases`` is given.
    phases : array_like (f, m), optional

    Raises
    ------
    InputError
        Non-positive frequencies, or amplitudes or phases of the wrong shape (when evaluated).

    See Also
    --------
    simulate_trajectory : Adds the probe to the expert's input.
    NotPersistentlyExcitingError : What the data-driven methods raise on data without a probe.
    scipy.signal.chirp : Another probing signal (pass its samples as the ``V`` of a :class:`Trajectory`).

    Examples
    --------
    >>> import numpy as np
    >>> import ioc
    >>> probe = ioc.SinusoidProbe([1.0, 2.3, 4.1], 0.5, phases=np.zeros((3, 1)))
    >>> np.round(probe(np.array([0.0, 0.5]), 1), 6)  # the values at two times, for one input
    array([[0.      ],
           [1.139776]])
    """

    frequencies: tuple
    amplitudes: object = 1.0
    seed: int = 0
    phases: object = None

    def matrices(self, m: int):
        """``(Ω, G, z0)``: oscillator ``ż = Ω z``, ``v = G z``, ``z(0) = z0`` (z = [sin ω t, cos ω t])."""
        w = as_matrix(self.frequencies, "probe frequencies", ndim=1)
        if w.size == 0 or (w <= 0).any():
            raise InputError("probe frequencies must be a non-empty list of positive numbers (rad/s)")
        f = w.size
        a = np.asarray(self.amplitudes, dtype=float)
        if a.ndim == 0:
            a = np.full((f, m), float(a))
        elif a.ndim == 1:
            a = np.repeat(a.reshape(f, 1), m, axis=1) if a.size == f else None
        if a is None or a.shape != (f, m) or not np.isfinite(a).all():
            raise InputError(f"probe amplitudes must be a scalar, ({f},) or ({f}, {m}) finite array")
        if self.phases is None:
            phi = np.random.default_rng(self.seed).uniform(0, 2 * np.pi, size=(f, m))
        else:
            phi = as_matrix(self.phases, "probe phases", shape=(f, m))
        Om = np.zeros((2 * f, 2 * f))
        for i, wi in enumerate(w):  # d/dt [sin, cos] = ω [cos, -sin]
            Om[2 * i, 2 * i + 1] = wi
            Om[2 * i + 1, 2 * i] = -wi
        G = np.zeros((m, 2 * f))
        G[:, 0::2] = (a * np.cos(phi)).T
        G[:, 1::2] = (a * np.sin(phi)).T
        z0 = np.zeros(2 * f)
        z0[1::2] = 1.0
        return Om, G, z0

    def __call__(self, t, m: int):
        """Evaluate the probe at times ``t``: array (k, m)."""
        w = np.asarray(self.frequencies, float)
        _, G, _ = self.matrices(m)
        Z = np.empty((np.size(t), 2 * w.size))
        Z[:, 0::2] = np.sin(np.outer(t, w))
        Z[:, 1::2] = np.cos(np.outer(t, w))
        return Z @ G.T


def _probe_state(probe, m: int, t0: float) -> np.ndarray:
    """Oscillator state ``[sin ω t0, cos ω t0]`` of a sum-of-sinusoids probe at time ``t0``."""
    w = np.asarray(probe.frequencies, float)
    z = np.empty(2 * w.size)
    z[0::2] = np.sin(w * t0)
    z[1::2] = np.cos(w * t0)
    return z


def _powers(Phi: np.ndarray, z0: np.ndarray, k: int, power=None) -> np.ndarray:
    """``z_j = Φ^j z0`` for ``j < k``, exact up to rounding. Returns (k, N).

    The powers are blocked in √k-sized blocks so that no Python loop runs over samples and
    rounding does not accumulate along the trajectory; ``power(j)`` (``Φ^j`` computed afresh,
    e.g. ``expm(M j h)``) restarts the recursion every 64 blocks.
    """
    N = Phi.shape[0]
    b = max(1, int(np.ceil(np.sqrt(k))))
    powers = np.empty((b, N, N))
    powers[0] = np.eye(N)
    for j in range(1, b):
        powers[j] = Phi @ powers[j - 1]
    jump = Phi @ powers[b - 1]
    starts = np.empty((int(np.ceil(k / b)), N))
    starts[0] = z0
    for i in range(1, starts.shape[0]):
        starts[i] = power(b * i) @ z0 if (power is not None and i % 64 == 0) else jump @ starts[i - 1]
    Z = np.einsum("jab,ib->ija", powers, starts).reshape(-1, N)
    return Z[:k]


def _propagate(M: np.ndarray, z0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Samples of ``z(t) = expm(M (t - t0)) z0``, exact up to rounding. Returns (k, N)."""
    from scipy.linalg import expm

    k = t.size
    tau = t - t[0]
    h = np.diff(tau)
    if k > 1 and np.ptp(h) <= 1e-9 * h.max():  # as Trajectory.is_uniform; linspace rounding on long t
        h = tau[-1] / (k - 1)
        return _powers(expm(M * h), z0, k, power=lambda j: expm(M * (h * j)))
    return np.einsum("kab,b->ka", expm(M[None] * tau[:, None, None]), z0)


def zero_order_hold(system: LinearSystem, dt: float) -> LinearSystem:
    """The exact discrete-time model of a continuous plant driven through a zero-order hold.

    ``x[k+1] = Ad x[k] + Bd u[k]`` with ``Ad = e^{A dt}``, ``Bd = ∫₀^dt e^{Aτ} dτ B``: a digital
    controller that holds ``u`` over each sampling period sees exactly this system.
    """
    system = LinearSystem.coerce(system)
    if system.is_discrete:
        raise InputError("zero_order_hold needs a continuous-time system")
    dt = check_dt(dt)
    if dt is None:
        raise InputError("zero_order_hold needs a positive sampling period dt")
    return LinearSystem(*zero_order_hold_matrices(system.A, system.B, dt), dt)


def simulate_trajectory(system: LinearSystem, cost: QuadraticCost, x0, t, probe: SinusoidProbe | None = None,
                        utility: bool = True, name: str = "", gain=None) -> Trajectory:
    """Simulate the expert ``u = -K_e x + v`` from ``x0`` at the sample times ``t``.

    Parameters
    ----------
    system : LinearSystem
    cost : QuadraticCost
    x0 : array_like (n,)
    t : array_like (k,)
        Sample times, strictly increasing.
    probe : SinusoidProbe, optional
        Known probing signal ``v``; ``None`` gives a pure expert trajectory.
    utility : bool
        Record ``ξ = x'Sx + u'Ru`` on every sample (else ``xi`` is None).
    name : str, optional
        The trajectory's id.
    gain : array_like (m, n), optional
        Use this gain instead of ``lqr``'s (for testing off-optimal experts).

    Returns
    -------
    Trajectory
        ``U`` is the applied input ``-K_e x + v``, ``V`` the probe (None without one), ``xi``
        the stage cost.

    See Also
    --------
    simulate_dataset : Several trajectories into one dataset.
    lqr : The expert's gain.
    control.forced_response : python-control's simulator, for closed loops of another kind.

    Examples
    --------
    The double integrator's expert from ``x0 = (1, 0)``, sampled every 0.01 s for 5 s:

    >>> import numpy as np
    >>> import ioc
    >>> plant = ioc.LinearSystem([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0])
    >>> cost = ioc.QuadraticCost(np.eye(2), 1.0)
    >>> tr = ioc.simulate_trajectory(plant, cost, [1.0, 0.0], np.linspace(0.0, 5.0, 501))
    >>> tr.k, np.round(tr.X[-1], 6), np.round(tr.xi[:2], 6)
    (501, array([ 0.0031  , -0.015759]), array([2.      , 1.965854]))
    >>> probed = ioc.simulate_trajectory(plant, cost, [0.0, 1.0], np.linspace(0.0, 5.0, 501),
    ...                                  probe=ioc.SinusoidProbe([1.0, 2.3, 4.1], 0.5))
    >>> probed.is_exploratory
    True
    """
    system = LinearSystem.coerce(system)
    n, m = system.n, system.m
    x0 = as_matrix(x0, "x0", shape=(n,), ndim=1)
    t = as_matrix(t, "t", ndim=1)
    K = cost.lqr(system)[0] if gain is None else as_matrix(gain, "gain", shape=(m, n))
    Acl = system.A - system.B @ K
    if system.is_discrete:
        steps = np.diff(t)
        if steps.size and np.abs(steps - system.dt).max() > 1e-6 * system.dt:
            raise InputError(f"a discrete-time system is sampled every dt={system.dt:g} s; t must be uniform with "
                             "that step")
    if probe is None:
        X = _propagate(Acl, x0, t) if not system.is_discrete else _powers(Acl, x0, t.size)
        V = None
        U = -X @ K.T
    else:
        Om, G, z0 = probe.matrices(m)
        f2 = Om.shape[0]
        if system.is_discrete:
            # x[k+1] = (A - BK) x[k] + B G z[k], z[k+1] = e^{Ω dt} z[k]: the probe v[k] = G z[k] is the
            # sum of sinusoids sampled at t_k, and the whole closed loop is one linear recursion.
            from scipy.linalg import expm

            Phi = np.block([[Acl, system.B @ G], [np.zeros((f2, n)), expm(Om * system.dt)]])
            Z = _powers(Phi, np.concatenate([x0, _probe_state(probe, m, t[0])]), t.size)
        else:
            M = np.block([[Acl, system.B @ G], [np.zeros((f2, n)), Om]])
            Z = _propagate(M, np.concatenate([x0, z0]), t)
        X = Z[:, :n]
        V = Z[:, n:] @ G.T
        U = -X @ K.T + V
    xi = cost.stage_cost(X, U) if utility else None
    return Trajectory(t, X, U, V, xi, name=name)


def add_noise(traj: Trajectory, sigma: float, rng: np.random.Generator) -> Trajectory:
    """Add white measurement noise to ``X``, ``U`` and ``xi`` (the probe ``V`` is known exactly).

    ``sigma`` is relative: each channel gets standard deviation ``sigma`` times its RMS.
    """
    if sigma < 0 or not np.isfinite(sigma):
        raise InputError(f"noise must be a finite non-negative relative standard deviation, got {sigma!r}")
    if sigma == 0:
        return traj

    def noisy(Y):
        rms = np.sqrt(np.nanmean(Y ** 2, axis=0))
        return Y + sigma * rms * rng.standard_normal(Y.shape)

    xi = None if traj.xi is None else noisy(traj.xi)
    return Trajectory(traj.t, noisy(traj.X), noisy(traj.U), traj.V, xi, name=traj.name)


@dataclass(frozen=True)
class TrajectorySpec:
    """Recipe for one simulated trajectory of a scenario."""

    x0: tuple
    duration: float
    dt: float
    probe: SinusoidProbe | None = None
    name: str = ""


def simulate_dataset(system, cost, specs, utility: str = "all", noise: float = 0.0, seed: int = 0, *, N=None,
                     x_ref=None, u_ref=None) -> Dataset:
    """Simulate several trajectories into one :class:`Dataset`.

    Parameters
    ----------
    system : LinearSystem
    cost : QuadraticCost
    specs : sequence of TrajectorySpec
        One recipe per trajectory (:class:`ioc.data.simulate.TrajectorySpec`): ``x0``,
        ``duration`` and ``dt`` in seconds, an optional ``probe`` and a ``name``.
    utility : {"all", "expert", "none"}
        Where ``ξ`` is measured: on every trajectory, only on the pure expert ones, or nowhere.
    noise : float
        Relative measurement-noise level (see :func:`add_noise`).
    seed : int
        Seeds the probe phases (offset per trajectory) and the noise.
    N : array_like (n, m), optional
        A cross weight: the expert is optimal for ``x'Sx + 2x'Nu + u'Ru`` (``lqr(system, S, R, N=N)``)
        and ``ξ`` records that cost.
    x_ref, u_ref : array_like (n,), (m,), optional
        An operating point: the expert is ``u = u* - K (x - x*) + v``, the system moves as
        ``A (x - x*) + B (u - u*)`` and ``ξ`` records the cost in deviations; each ``x0`` is the
        deviation at the start. A set-point needs ``A x* + B u* = 0`` (``x* = A x* + B u*`` in
        discrete time) for the recorded data to follow ``A x + B u``; a sensor bias is ``x*``
        alone, an input bias ``u*`` alone. The noise is relative to the deviations' RMS (the same
        draws as without the point).

    Returns
    -------
    Dataset
        With ``system`` attached.

    See Also
    --------
    simulate_trajectory : One trajectory.
    get_scenario : Built-in systems, costs and recipes.
    fit : Recovers ``cost`` from the dataset.

    Examples
    --------
    One expert trajectory and one probed trajectory determine the cost:

    >>> import numpy as np
    >>> import ioc
    >>> from ioc.data.simulate import TrajectorySpec
    >>> plant = ioc.LinearSystem([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0])
    >>> cost = ioc.QuadraticCost(np.eye(2), 1.0)
    >>> probe = ioc.SinusoidProbe([1.0, 2.3, 4.1], 0.5)
    >>> specs = [TrajectorySpec((1.0, 0.0), 5.0, 0.01, name="expert"),
    ...          TrajectorySpec((0.0, 1.0), 5.0, 0.01, probe, name="probed")]
    >>> data = ioc.simulate_dataset(plant, cost, specs)
    >>> data
    Dataset(2 trajectories (1 probed), 1002 samples, n=2, m=1, continuous time, 1002 utility samples, with system)
    >>> result = ioc.fit(data, "utility-ls")
    >>> bool(np.allclose(result.S, np.eye(2), atol=1e-6)), bool(np.allclose(result.R, 1.0))
    (True, True)
    """
    if utility not in ("all", "expert", "none"):
        raise InputError(f"utility must be 'all', 'expert' or 'none', got {utility!r}")
    system = LinearSystem.coerce(system)
    rng = np.random.default_rng(seed)
    n, m = system.n, system.m
    if N is None:
        K, _ = cost.lqr(system)
    else:
        N = as_matrix(N, "N", shape=(n, m))
        K, _ = lqr(system, cost.S, cost.R, N=N)
    shift_x = np.zeros(n) if x_ref is None else as_matrix(x_ref, "x_ref", shape=(n,), ndim=1)
    shift_u = np.zeros(m) if u_ref is None else as_matrix(u_ref, "u_ref", shape=(m,), ndim=1)
    trajs = []
    for i, spec in enumerate(specs):
        k = int(round(spec.duration / spec.dt)) + 1
        if system.is_discrete:
            if not np.isclose(spec.dt, system.dt, rtol=1e-9, atol=0):
                raise InputError(f"trajectory {spec.name or i} is sampled every {spec.dt:g} s but the discrete-time "
                                 f"system every {system.dt:g} s")
            t = np.arange(k) * system.dt
        else:
            t = np.linspace(0.0, spec.duration, k)
        probe = spec.probe
        if probe is not None and probe.phases is None:
            probe = SinusoidProbe(probe.frequencies, probe.amplitudes, seed=probe.seed + 1000 * seed + i)
        has_xi = utility == "all" or (utility == "expert" and probe is None)
        tr = simulate_trajectory(system, cost, spec.x0, t, probe, utility=has_xi, name=spec.name or str(i), gain=K)
        if N is not None or x_ref is not None or u_ref is not None:
            xi = None
            if has_xi:  # the stage cost in deviations, with the cross term
                xi = cost.stage_cost(tr.X, tr.U) + (0.0 if N is None else 2.0 * np.einsum("ki,ij,kj->k", tr.X, N,
                                                                                          tr.U))
            tr = Trajectory(tr.t, tr.X, tr.U, tr.V, xi, name=tr.name)
        tr = add_noise(tr, noise, rng)  # relative to the deviations' RMS: an operating point adds no noise
        if x_ref is not None or u_ref is not None:
            tr = Trajectory(tr.t, tr.X + shift_x, tr.U + shift_u, tr.V, tr.xi, name=tr.name)
        trajs.append(tr)
    meta = {"noise": noise, "seed": seed, "utility": utility}
    meta.update({k: np.asarray(v, float) for k, v in (("N", N), ("x_ref", x_ref), ("u_ref", u_ref)) if v is not None})
    return Dataset(tuple(trajs), system, meta, system.dt)

