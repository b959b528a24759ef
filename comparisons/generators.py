"""Expert data made in several independent ways, with several kinds of measurement noise.

Shared by ``comparisons/false_alarms.py``. Only public names of :mod:`ioc` are used (``ioc.Trajectory``,
``ioc.Dataset``, ``ioc.LinearSystem``, ``ioc.QuadraticCost``, ``ioc.SinusoidProbe``,
``ioc.simulate_trajectory``, ``ioc.get_scenario``), so the module survives the internal modules
being moved.

Plants (:func:`plant`): the F-16 (``f16-nondiagonal``), the two-mass system (``two-mass-mimo``) and a
random open-loop-stable plant (n = 3..5, m = 1..2, drawn from the case seed).

Designs (:func:`design`), utility measured on every sample:

- ``own``: the scenario's own trajectories (one pure expert, one probed, 10 s at 0.01 s; the random
  plant: one expert and two probed, 10 s);
- ``three-short``: three probed trajectories of 3 s from random initial states;
- ``long``: two probed trajectories of 30 s.

Generators (:func:`clean_data`), each an optimal LQR expert ``u = -K x + v`` with a known probe ``v``:

- ``ioc-sim``: ioc's own simulator (``get_scenario(name).dataset(seed=...)`` for the scenario's own
  design, ``ioc.simulate_trajectory`` otherwise);
- ``pc-foh-fine``: python-control, ``control.lqr`` and ``control.forced_response`` of the closed loop on a
  grid 16x finer than the samples (the probe is held first-order between the fine points), then sampled;
- ``pc-foh-sample``: the same on the sample grid itself (the probe is linear between samples: a
  well-specified continuous-time expert whose probe is piecewise linear);
- ``scipy-ivp``: ``scipy.linalg.solve_continuous_are`` for K and ``solve_ivp`` (DOP853, rtol 1e-12) with the
  smooth sinusoidal probe;
- ``scipy-foh``: the same, sample interval by sample interval, with the probe linear between samples
  and the feedback continuous (first-order-held probe, as ``pc-foh-sample`` from another integrator);
- ``scipy-zoh``: a digital controller on the continuous plant recorded in continuous time: the
  continuous LQR gain applied at each sample, ``u_k = -K x_k + v_k`` held over ``[t_k, t_k+1)``,
  ``solve_ivp`` interval by interval (zero-order-held input);
- ``digital``: a digital expert, ``control.dlqr`` on the zero-order-hold plant (``control.c2d``),
  ``x[k+1] = A_d x[k] + B_d u[k]``, discrete-time data (``ioc.Dataset(..., dt=dt)``);
- ``digital-white``: the same expert probed by white Gaussian noise (each input at the sine probe's RMS),
  the closed loop simulated by python-control's ``forced_response`` of the discrete-time system: the
  design of discrete-time identification, whose states are rough at the sample scale.

Noise (:func:`add_noise`), relative to each channel's RMS on each trajectory, on X, U and the
utility (the probe V is known exactly): ``white`` Gaussian, ``ar1`` (coloured, φ = 0.9, stationary
variance at the level), ``proportional`` (each sample's noise proportional to the sample), ``student-t``
(3 degrees of freedom, scaled to the level's variance) and ``per-channel`` (white, each channel at the
level times a factor from 1/3 to 3, geometric mean 1).

Misspecified experts (:func:`misspecified_data`), the patterns of ``comparisons/silent_wrong.py``: a
non-optimal gain ``K (1 + 0.3 N(0, 1))``, an input saturated at 0.4 max|K x0|, a 0.1 s delay (both
simulated by RK4 with the input held over each sample, as there) and the wrong system (A x 1.5 given
to the methods). They are re-implemented here through the public names (silent_wrong.py imports
internal modules); :func:`rk4_policy` is the integrator silent_wrong.py uses too.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

import ioc

PLANTS = ("f16", "two-mass", "random")
DESIGNS = ("own", "three-short", "long")
GENERATORS = ("ioc-sim", "pc-foh-fine", "pc-foh-sample", "scipy-ivp", "scipy-foh", "scipy-zoh", "digital",
              "digital-white")
#: The input hold of each continuous-time generator's data (``ioc.fit(..., hold=...)``).
HOLD = {"ioc-sim": "smooth", "pc-foh-fine": "smooth", "pc-foh-sample": "foh", "scipy-ivp": "smooth",
        "scipy-foh": "foh", "scipy-zoh": "zoh", "digital": "zoh", "digital-white": "zoh"}
NOISE_KINDS = ("white", "ar1", "proportional", "student-t", "per-channel")
PATTERNS = ("nonoptimal", "saturated", "delay", "wrong-system")
_SCENARIO = {"f16": "f16-nondiagonal", "two-mass": "two-mass-mimo"}
#: Refinement of python-control's simulation grid over the sample grid (``pc-foh-fine``).
FINE = 16
AR_PHI = 0.9
T_DOF = 3


def rng_for(*key) -> np.random.Generator:
    """A generator seeded by the case's parameters (stable across processes and runs)."""
    return np.random.default_rng([zlib.crc32(repr(key).encode())])


# --------------------------------------------------------------------------------------------
# probes, plants, designs
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Probe:
    """``v_j(t) = Σ_i a_ij sin(ω_i t + φ_ij)`` (the same convention as ``ioc.SinusoidProbe``)."""

    frequencies: tuple
    amplitudes: np.ndarray  # (f, m)
    phases: np.ndarray      # (f, m)

    def __call__(self, t, m=None):
        t = np.atleast_1d(np.asarray(t, float))
        w = np.asarray(self.frequencies, float)
        return (np.sin(t[:, None, None] * w[None, :, None] + self.phases[None]) * self.amplitudes[None]).sum(axis=1)

    def to_ioc(self):
        return ioc.SinusoidProbe(tuple(self.frequencies), np.asarray(self.amplitudes), phases=np.asarray(self.phases))


@dataclass(frozen=True)
class Spec:
    x0: np.ndarray
    duration: float
    dt: float
    probe: Probe | None
    name: str


@dataclass(frozen=True)
class Plant:
    name: str
    A: np.ndarray
    B: np.ndarray
    S: np.ndarray
    R: np.ndarray
    dt: float
    frequencies: tuple
    amplitudes: np.ndarray  # (f, m)
    own: tuple              # (x0, duration, probed) of the own design
    scenario: str | None = None

    @property
    def n(self):
        return self.A.shape[0]

    @property
    def m(self):
        return self.B.shape[1]

    @property
    def system(self):
        return ioc.LinearSystem(self.A, self.B)

    @property
    def cost(self):
        return ioc.QuadraticCost(self.S, self.R)

    def gain(self):
        """The continuous-time LQR gain (scipy's Riccati solver, independent of ioc and python-control)."""
        from scipy.linalg import solve_continuous_are

        P = solve_continuous_are(self.A, self.B, self.S, self.R)
        return np.linalg.solve(self.R, self.B.T @ P)


def _amplitudes(a, f, m):
    a = np.asarray(a, float)
    if a.ndim == 0:
        return np.full((f, m), float(a))
    if a.ndim == 1:
        return np.repeat(a.reshape(f, 1), m, axis=1)
    return a


def plant(name: str, seed: int = 0) -> Plant:
    """The named plant; ``random`` is drawn from ``seed`` (n = 3 + seed % 3, m = 1 + seed % 2)."""
    if name in _SCENARIO:
        sc = ioc.get_scenario(_SCENARIO[name])
        probed = next(s for s in sc.specs if s.probe is not None)
        f = len(probed.probe.frequencies)
        return Plant(name, sc.system.A, sc.system.B, sc.cost.S, sc.cost.R, probed.dt,
                     tuple(probed.probe.frequencies), _amplitudes(probed.probe.amplitudes, f, sc.system.m),
                     tuple((np.asarray(s.x0, float), s.duration, s.probe is not None) for s in sc.specs),
                     scenario=sc.name)
    if name != "random":
        raise ValueError(f"unknown plant {name!r}")
    n, m = 3 + seed % 3, 1 + seed % 2
    rng = rng_for("random-plant", seed)
    while True:
        A = rng.standard_normal((n, n)) / np.sqrt(n)
        A -= (np.linalg.eigvals(A).real.max() + rng.uniform(0.2, 1.0)) * np.eye(n)
        B = rng.standard_normal((n, m))
        ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n)])
        if np.linalg.cond(ctrb) < 1e6:
            break
    L = rng.standard_normal((n, n))
    S = L @ L.T / n + 0.1 * np.eye(n)
    G = rng.standard_normal((m, m))
    R = G @ G.T / m + 0.5 * np.eye(m)
    freqs = tuple(np.round(np.geomspace(0.5, 8.0, n + 2) * rng.uniform(0.9, 1.1, n + 2), 3))
    amps = _amplitudes(1.0 / np.sqrt(np.arange(1, n + 3)), n + 2, m)
    own = tuple((rng.standard_normal(n), 10.0, i > 0) for i in range(3))
    return Plant(f"random-n{n}-m{m}-s{seed}", A, B, S, R, 0.01, freqs, amps, own)


def design(p: Plant, name: str, seed: int) -> list:
    """The trajectories of a design, with probe phases (and random initial states) drawn from ``seed``."""
    rng = rng_for("design", p.name, name, seed)
    f = len(p.frequencies)

    def probe():
        return Probe(p.frequencies, p.amplitudes, rng.uniform(0, 2 * np.pi, (f, p.m)))

    if name == "own":
        return [Spec(np.asarray(x0, float), dur, p.dt, probe() if probed else None, f"t{i}")
                for i, (x0, dur, probed) in enumerate(p.own)]
    scale = float(np.mean([np.abs(x0).max() for x0, _, _ in p.own]))
    count, duration = {"three-short": (3, 3.0), "long": (2, 30.0)}[name]
    return [Spec(scale * rng.standard_normal(p.n), duration, p.dt, probe(), f"t{i}") for i in range(count)]


def _grid(spec: Spec):
    k = int(round(spec.duration / spec.dt)) + 1
    return np.arange(k) * spec.dt


# --------------------------------------------------------------------------------------------
# generators of well-specified data (noise-free)
# --------------------------------------------------------------------------------------------

def _ioc_sim(p, specs, seed, design_name):
    if design_name == "own" and p.scenario is not None:
        ds = ioc.get_scenario(p.scenario).dataset(seed=seed)
        return [(tr.t, tr.X, tr.U, tr.V, tr.xi) for tr in ds], None
    out = []
    for s in specs:
        tr = ioc.simulate_trajectory(p.system, p.cost, s.x0, _grid(s), None if s.probe is None else s.probe.to_ioc(),
                                     name=s.name)
        out.append((tr.t, tr.X, tr.U, tr.V, tr.xi))
    return out, None


def _pc_foh(p, specs, refine):
    import control

    K, _, _ = control.lqr(p.A, p.B, p.S, p.R)
    n, m = p.n, p.m
    loop = control.ss(p.A - p.B @ K, p.B, np.vstack([np.eye(n), -K]), np.vstack([np.zeros((n, m)), np.eye(m)]))
    out = []
    for s in specs:
        t = _grid(s)
        tf = np.linspace(0.0, t[-1], (t.size - 1) * refine + 1)
        vf = np.zeros((tf.size, m)) if s.probe is None else s.probe(tf)
        resp = control.forced_response(loop, tf, vf.T, s.x0)
        Y = np.asarray(resp.outputs).reshape(n + m, -1).T[::refine]
        X, U = Y[:, :n], Y[:, n:]
        V = None if s.probe is None else vf[::refine]
        out.append((t, X, U, V, _xi(p, X, U)))
    return out, None


def _scipy_ivp(p, specs):
    from scipy.integrate import solve_ivp

    K = p.gain()
    Acl = p.A - p.B @ K
    out = []
    for s in specs:
        t = _grid(s)
        probe = s.probe

        def f(tau, x, probe=probe):
            dx = Acl @ x
            return dx if probe is None else dx + p.B @ probe(tau)[0]
        sol = solve_ivp(f, (0.0, t[-1]), s.x0, method="DOP853", t_eval=t, rtol=1e-12, atol=1e-14)
        X = sol.y.T
        V = None if probe is None else probe(t)
        U = -X @ K.T + (0 if V is None else V)
        out.append((t, X, U, V, _xi(p, X, U)))
    return out, None


def held_ivp(A, B, K, x0, t, V, hold):
    """``(X, U)`` of the expert ``u = -K x + v`` by ``solve_ivp`` (DOP853), one sample interval at a time.

    ``hold="zoh"``: the input ``u_k = -K x_k + v_k`` held over ``[t_k, t_k+1)`` (a digital controller);
    ``"foh"``: the probe linear between samples, the feedback continuous.
    """
    from scipy.integrate import solve_ivp

    Acl = A - B @ K
    X = np.zeros((t.size, A.shape[0]))
    X[0] = x0
    for k in range(t.size - 1):
        if hold == "zoh":
            uk = -K @ X[k] + V[k]

            def f(tau, x, uk=uk):
                return A @ x + B @ uk
        else:
            t0, h, v0, dv = t[k], t[k + 1] - t[k], V[k], V[k + 1] - V[k]

            def f(tau, x, t0=t0, h=h, v0=v0, dv=dv):
                return Acl @ x + B @ (v0 + (tau - t0) / h * dv)
        sol = solve_ivp(f, (t[k], t[k + 1]), X[k], method="DOP853", rtol=1e-12, atol=1e-14)
        X[k + 1] = sol.y[:, -1]
    return X, -X @ K.T + V


def _scipy_held(p, specs, hold):
    K = p.gain()
    out = []
    for s in specs:
        t = _grid(s)
        V = np.zeros((t.size, p.m)) if s.probe is None else s.probe(t)
        X, U = held_ivp(p.A, p.B, K, s.x0, t, V, hold)
        out.append((t, X, U, None if s.probe is None else V, _xi(p, X, U)))
    return out, None


def discrete_plant(p: Plant):
    """``(A_d, B_d, K_d)``: the zero-order-hold plant (python-control's ``c2d``) and its ``dlqr`` gain."""
    import control

    d = control.c2d(control.ss(p.A, p.B, np.eye(p.n), np.zeros((p.n, p.m))), p.dt, "zoh")
    Ad, Bd = np.asarray(d.A), np.asarray(d.B)
    K, _, _ = control.dlqr(Ad, Bd, p.S, p.R)
    return Ad, Bd, np.asarray(K)


def _digital(p, specs):
    Ad, Bd, K = discrete_plant(p)
    out = []
    for s in specs:
        t = _grid(s)
        V = np.zeros((t.size, p.m)) if s.probe is None else s.probe(t)
        X = np.zeros((t.size, p.n))
        U = np.zeros((t.size, p.m))
        X[0] = s.x0
        for k in range(t.size):
            U[k] = -K @ X[k] + V[k]
            if k + 1 < t.size:
                X[k + 1] = Ad @ X[k] + Bd @ U[k]
        out.append((t, X, U, None if s.probe is None else V, _xi(p, X, U)))
    return out, p.dt


def _digital_white(p, specs, seed):
    import control

    Ad, Bd, K = discrete_plant(p)
    n, m = p.n, p.m
    loop = control.ss(Ad - Bd @ K, Bd, np.vstack([np.eye(n), -K]), np.vstack([np.zeros((n, m)), np.eye(m)]), p.dt)
    out = []
    for s in specs:
        t = _grid(s)
        V = None
        if s.probe is not None:
            rms = np.sqrt(0.5 * np.sum(np.asarray(s.probe.amplitudes) ** 2, axis=0))
            V = rng_for("white-probe", p.name, s.name, seed).standard_normal((t.size, m)) * rms
        resp = control.forced_response(loop, t, np.zeros((m, t.size)) if V is None else V.T, s.x0)
        Y = np.asarray(resp.outputs).reshape(n + m, -1).T
        X, U = Y[:, :n], Y[:, n:]
        out.append((t, X, U, V, _xi(p, X, U)))
    return out, p.dt


def _xi(p, X, U):
    return np.einsum("ki,ij,kj->k", X, p.S, X) + np.einsum("ki,ij,kj->k", U, p.R, U)


def clean_data(generator: str, p: Plant, design_name: str, seed: int):
    """Noise-free trajectories ``[(t, X, U, V, xi)]`` and the sampling period (None: continuous time)."""
    specs = design(p, design_name, seed)
    if generator == "ioc-sim":
        return _ioc_sim(p, specs, seed, design_name)
    if generator == "pc-foh-fine":
        return _pc_foh(p, specs, FINE)
    if generator == "pc-foh-sample":
        return _pc_foh(p, specs, 1)
    if generator == "scipy-ivp":
        return _scipy_ivp(p, specs)
    if generator in ("scipy-foh", "scipy-zoh"):
        return _scipy_held(p, specs, generator[-3:])
    if generator == "digital":
        return _digital(p, specs)
    if generator == "digital-white":
        return _digital_white(p, specs, seed)
    raise ValueError(f"unknown generator {generator!r}")


# --------------------------------------------------------------------------------------------
# noise
# --------------------------------------------------------------------------------------------

def _unit_noise(kind, shape, rng):
    """Zero-mean, unit-variance noise of the kind (per column), before scaling."""
    if kind in ("white", "per-channel", "proportional"):
        return rng.standard_normal(shape)
    if kind == "student-t":
        return rng.standard_t(T_DOF, shape) / np.sqrt(T_DOF / (T_DOF - 2))
    if kind == "ar1":
        return ar1_noise(shape, AR_PHI, rng)
    raise ValueError(f"unknown noise kind {kind!r}")


def ar1_noise(shape, phi: float, rng: np.random.Generator) -> np.ndarray:
    """Stationary unit-variance AR(1) noise along the first axis: ``e₀ = w₀``, ``e_k = φ e_{k-1} + √(1-φ²) w_k``."""
    from scipy.signal import lfilter

    w = rng.standard_normal(shape)
    c = np.sqrt(1 - phi ** 2)
    # the filter's state makes e₀ = c·w₀ + zi equal w₀ (a stationary start)
    zi = ((1 - c) * w[:1]).reshape((1,) + tuple(shape[1:]))
    return lfilter([c], [1.0, -phi], w, axis=0, zi=zi)[0]


def add_noise(trajs, kind: str, level: float, rng: np.random.Generator):
    """Noisy copies of ``[(t, X, U, V, xi)]``: ``level`` times each channel's RMS (V untouched)."""
    if level == 0:
        return list(trajs)
    n, m = trajs[0][1].shape[1], trajs[0][2].shape[1]
    factors = np.ones(n + m + 1)
    if kind == "per-channel":  # each channel at its own level, from level/3 to 3 level (geometric mean: level)
        factors = rng.permutation(np.geomspace(1 / 3, 3, n + m + 1))

    def noisy(Y, fac):
        Y2 = Y.reshape(Y.shape[0], -1)
        e = _unit_noise(kind, Y2.shape, rng)
        if kind == "proportional":
            return (Y2 + level * fac * Y2 * e).reshape(Y.shape)
        rms = np.sqrt(np.mean(Y2 ** 2, axis=0))
        return (Y2 + level * fac * rms * e).reshape(Y.shape)

    out = []
    for t, X, U, V, xi in trajs:
        out.append((t, noisy(X, factors[:n]), noisy(U, factors[n:n + m]), V,
                    None if xi is None else noisy(xi, factors[n + m:])))
    return out


def to_dataset(trajs, dt=None, system=None):
    """An ``ioc.Dataset`` (discrete time when ``dt`` is given)."""
    return ioc.Dataset(tuple(ioc.Trajectory(t, X, U, V, xi, name=f"t{i}") for i, (t, X, U, V, xi) in enumerate(trajs)),
                       system, dt=dt)


def well_specified(generator, plant_name, design_name, kind, level, seed):
    """``(dataset, true system, plant)`` of one well-specified case (the dataset carries no system)."""
    p = plant(plant_name, seed)
    if generator == "ioc-sim" and design_name == "own" and p.scenario is not None and kind == "white":
        ds = ioc.get_scenario(p.scenario).dataset(seed=seed, noise=level)  # ioc's own noise model
        trajs = [(tr.t, tr.X, tr.U, tr.V, tr.xi) for tr in ds]
        dt = None
    else:
        trajs, dt = clean_data(generator, p, design_name, seed)
        trajs = add_noise(trajs, kind, level, rng_for("noise", generator, plant_name, design_name, kind, level, seed))
    if dt is None:
        system = p.system
    else:
        Ad, Bd, _ = discrete_plant(p)
        system = ioc.LinearSystem(Ad, Bd, dt)
    return to_dataset(trajs, dt), system, p


# --------------------------------------------------------------------------------------------
# misspecified experts (comparisons/silent_wrong.py's patterns)
# --------------------------------------------------------------------------------------------

def rk4_policy(A, B, x0, t, probe, policy, substeps=4):
    """The integrator of the misspecified experts (here and in silent_wrong.py).

    ``dx/dt = Ax + Bu`` by RK4, ``u = policy(k, X) + v`` held over each interval (the probe evaluated
    continuously).
    """
    n, m = B.shape
    X = np.zeros((t.size, n))
    U = np.zeros((t.size, m))
    X[0] = x0
    V = probe(t) if probe is not None else np.zeros((t.size, m))
    for k in range(t.size):
        U[k] = policy(k, X) + V[k]
        if k + 1 == t.size:
            break
        h = (t[k + 1] - t[k]) / substeps
        x = X[k].copy()
        base = U[k] - V[k]
        for s in range(substeps):
            tt = t[k] + s * h

            def f(x, tau, base=base):
                v = probe(np.array([tau]))[0] if probe is not None else 0.0
                return A @ x + B @ (base + v)
            k1 = f(x, tt)
            k2 = f(x + h / 2 * k1, tt + h / 2)
            k3 = f(x + h / 2 * k2, tt + h / 2)
            k4 = f(x + h * k3, tt + h)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        X[k + 1] = x
    return X, U, (V if probe is not None else None)


def misspecified_data(pattern: str, plant_name: str, level: float, seed: int):
    """``(dataset, system given to the methods, plant)`` of a misspecified expert, white noise at ``level``.

    The design is the plant's own (scenario trajectories), continuous time.
    """
    p = plant(plant_name, seed)
    specs = design(p, "own", seed)
    K = p.gain()
    system = p.system
    trajs = []
    if pattern in ("nonoptimal", "wrong-system"):
        gain = K
        if pattern == "nonoptimal":
            gain = K * (1 + 0.3 * rng_for("nonoptimal", p.name, seed).standard_normal(K.shape))
        for s in specs:
            probe = None if s.probe is None else s.probe.to_ioc()
            tr = ioc.simulate_trajectory(p.system, p.cost, s.x0, _grid(s), probe, name=s.name, gain=gain)
            trajs.append((tr.t, tr.X, tr.U, tr.V, tr.xi))
        if pattern == "wrong-system":
            system = ioc.LinearSystem(p.A * 1.5, p.B)
    elif pattern in ("saturated", "delay"):
        for s in specs:
            t = _grid(s)
            if pattern == "saturated":
                umax = 0.4 * np.abs(K @ s.x0).max()

                def policy(k, X, umax=umax):
                    return np.clip(-K @ X[k], -umax, umax)
            else:
                lag = int(round(0.1 / s.dt))

                def policy(k, X, lag=lag):
                    return -K @ X[max(k - lag, 0)]
            X, U, V = rk4_policy(p.A, p.B, s.x0, t, s.probe, policy)
            trajs.append((t, X, U, V, _xi(p, X, U)))
    else:
        raise ValueError(f"unknown pattern {pattern!r}")
    trajs = add_noise(trajs, "white", level, rng_for("mis-noise", pattern, plant_name, level, seed))
    return to_dataset(trajs), system, p
