"""Built-in scenarios (names are stable: other tools use them).

Sampling is chosen so that noise-free recovery is limited by the quadrature of the window
moments at about 1e-7 relative error (docs/design.md §4): dt = 0.01 s for the F-16 and the
two-mass system, 0.005 s for the faster cart-pole.

- ``f16-diagonal`` / ``f16-nondiagonal``: the paper's F-16 model with its two costs, one pure
  expert trajectory and one exploratory trajectory with a sum-of-sinusoids probe, utility
  measured on every sample.
- ``…-expert-utility``: the same data with utility measured only on the pure expert trajectory.
- ``cartpole-unstable``: a linearised cart-pole (open-loop unstable), n = 4, m = 1.
- ``cartpole-textbook``: the cart-pole with Q = diag(1, 0, 1, 0), R = 1, utility only on the expert.
- ``aircraft-pitch``: an aircraft pitch model (n = 3, m = 1) with Q = 2C'C (pitch angle), R = 1,
  utility only on the expert.
- ``two-mass-mimo``: two coupled masses with one actuator each, n = 4, m = 2, non-diagonal R.

Digital controllers (discrete time, the plant seen through a zero-order hold, ``dlqr`` experts):

- ``dc-servo-200hz``: a DC-motor position servo (angle, speed, current) at 200 Hz, with a
  singular state weight on angle and speed; ``…-expert-utility``: utility only on the expert.
- ``two-mass-100hz``: the two-mass system at 100 Hz, n = 4, m = 2, non-diagonal R.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .dataset import Dataset
from .model import LinearSystem, QuadraticCost
from .simulate import SinusoidProbe, TrajectorySpec, simulate_dataset, zero_order_hold

__all__ = ["Scenario", "SCENARIOS", "get_scenario", "scenario_names", "random_scenario", "F16_A", "F16_B",
           "PAPER_F16_DIAGONAL", "PAPER_F16_NONDIAGONAL"]

F16_A = np.array([[-1.01887, 0.90506, -0.00215],
                  [0.82225, -1.07741, -0.17555],
                  [0.0, 0.0, -1.0]])
F16_B = np.array([[0.0], [0.0], [1.0]])

#: The paper's printed P_e and K_e (4 decimals). The diagonal case's printed K_e has a typo in
#: its first entry (-0.5919); the value consistent with P_e (K_e = B'P_e/R) is -0.5819.
PAPER_F16_DIAGONAL = {
    "P": np.array([[13.7583, 11.1733, -0.5819], [11.1733, 13.8172, -0.6719], [-0.5819, -0.6719, 2.3524]]),
    "K": np.array([[-0.5819, -0.6719, 2.3524]]),
    "K_printed": np.array([[-0.5919, -0.6719, 2.3524]]),
}
PAPER_F16_NONDIAGONAL = {
    "P": np.array([[8.8656, 7.9481, -0.1], [7.9481, 8.0622, 0.1703], [-0.1, 0.1703, 1.4469]]),
    "K": np.array([[-0.05, 0.0852, 0.7235]]),
}


@dataclass(frozen=True)
class Scenario:
    """A system, a hidden cost and the recipe of the recorded trajectories."""

    name: str
    description: str
    system: LinearSystem
    cost: QuadraticCost
    specs: tuple
    utility: str = "all"

    def dataset(self, seed: int = 0, noise: float = 0.0) -> Dataset:
        """Simulate the scenario's data (``seed`` moves the probe phases and the noise)."""
        ds = simulate_dataset(self.system, self.cost, self.specs, self.utility, noise=noise, seed=seed)
        ds.meta["scenario"] = self.name
        return ds

    def truth(self) -> dict:
        """``S``, ``R`` and the forward-oracle ``K``, ``P``."""
        K, P = self.cost.lqr(self.system)
        return {"S": self.cost.S, "R": self.cost.R, "K": K, "P": P}


_F16_PROBE = SinusoidProbe(frequencies=(0.7, 1.9, 4.3, 8.9), amplitudes=(1.0, 0.8, 0.5, 0.3), seed=1)
_F16_SPECS = (
    TrajectorySpec(x0=(1.0, -0.5, 0.8), duration=10.0, dt=0.01, name="expert"),
    TrajectorySpec(x0=(-0.4, 0.6, -0.3), duration=10.0, dt=0.01, probe=_F16_PROBE, name="exploratory"),
)
_F16_SYSTEM = LinearSystem(F16_A, F16_B)
_F16_COSTS = {
    "diagonal": QuadraticCost(10.0 * np.eye(3), [[1.0]]),
    "nondiagonal": QuadraticCost([[5.0, 2.0, 1.0], [2.0, 3.0, 2.0], [1.0, 2.0, 4.0]], [[2.0]]),
}

_g, _M, _mp, _l = 9.81, 1.0, 0.1, 0.5
_CARTPOLE = LinearSystem(
    [[0, 1, 0, 0], [0, 0, -_mp * _g / _M, 0], [0, 0, 0, 1], [0, 0, (_M + _mp) * _g / (_M * _l), 0]],
    [[0], [1 / _M], [0], [-1 / (_M * _l)]])
#: Aircraft pitch (the classic Boeing-type longitudinal model): states angle of attack, pitch rate, pitch angle.
_PITCH = LinearSystem([[-0.313, 56.7, 0.0], [-0.0139, -0.426, 0.0], [0.0, 56.7, 0.0]], [[0.232], [0.0203], [0.0]])
_PITCH_C = np.array([0.0, 0.0, 1.0])
#: DC motor (angle, speed, current): J = 0.01, b = 0.1, Kt = Ke = 0.01, Ra = 1, La = 0.5.
_DC_SERVO = LinearSystem([[0.0, 1.0, 0.0], [0.0, -10.0, 1.0], [0.0, -0.02, -2.0]], [[0.0], [0.0], [2.0]])
_TWO_MASS = LinearSystem(
    [[0, 0, 1, 0], [0, 0, 0, 1], [-2.0, 1.0, -0.1, 0], [1.0, -1.0, 0, -0.1]],
    [[0, 0], [0, 0], [1, 0], [0, 1]])


def _build() -> dict:
    out = {}
    for kind, cost in _F16_COSTS.items():
        base = f"f16-{kind}"
        out[base] = Scenario(base, f"Paper's F-16, {kind} S; utility on all samples", _F16_SYSTEM, cost, _F16_SPECS)
        out[base + "-expert-utility"] = Scenario(
            base + "-expert-utility", f"Paper's F-16, {kind} S; utility only on the pure expert trajectory",
            _F16_SYSTEM, cost, _F16_SPECS, utility="expert")
    out["cartpole-unstable"] = Scenario(
        "cartpole-unstable", "Linearised cart-pole, open-loop unstable (n=4, m=1)", _CARTPOLE,
        QuadraticCost(np.diag([1.0, 0.5, 10.0, 0.5]), [[0.2]]),
        (TrajectorySpec((0.2, 0.0, 0.1, 0.0), 6.0, 0.005, name="expert"),
         TrajectorySpec((-0.1, 0.2, -0.05, 0.1), 6.0, 0.005,
                        SinusoidProbe((0.9, 2.3, 5.1, 9.7, 13.1), (1.0, 0.8, 0.6, 0.4, 0.3), seed=2),
                        name="exploratory")))
    # the paper's regime on two textbook plants: utility only on the pure expert trajectory
    out["cartpole-textbook"] = Scenario(
        "cartpole-textbook", "Linearised cart-pole with the textbook cost Q = diag(1, 0, 1, 0), R = 1; utility only "
        "on the expert trajectory", _CARTPOLE, QuadraticCost(np.diag([1.0, 0.0, 1.0, 0.0]), [[1.0]]),
        (TrajectorySpec((0.2, 0.0, 0.1, 0.0), 6.0, 0.002, name="expert"),
         TrajectorySpec((-0.1, 0.2, -0.05, 0.1), 6.0, 0.002,
                        SinusoidProbe((0.9, 2.3, 5.1, 9.7, 13.1), (1.0, 0.8, 0.6, 0.4, 0.3), seed=2),
                        name="exploratory")), utility="expert")
    out["aircraft-pitch"] = Scenario(
        "aircraft-pitch", "Aircraft pitch (angle of attack, pitch rate, pitch angle; elevator), Q = 2 C'C with "
        "C = [0 0 1], R = 1; utility only on the expert trajectory", _PITCH,
        QuadraticCost(2.0 * np.outer(_PITCH_C, _PITCH_C), [[1.0]]),
        (TrajectorySpec((0.05, 0.0, 0.2), 8.0, 0.002, name="expert"),
         TrajectorySpec((-0.03, 0.02, -0.1), 8.0, 0.002,
                        SinusoidProbe((0.8, 2.1, 4.7, 9.3, 15.1), (0.3, 0.25, 0.2, 0.15, 0.1), seed=5),
                        name="exploratory")), utility="expert")
    out["two-mass-mimo"] = Scenario(
        "two-mass-mimo", "Two coupled masses, one actuator each (n=4, m=2), non-diagonal R", _TWO_MASS,
        QuadraticCost([[2.0, 0.5, 0.0, 0.0], [0.5, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.2], [0.0, 0.0, 0.2, 0.5]],
                      [[1.0, 0.3], [0.3, 0.5]]),
        (TrajectorySpec((1.0, -0.5, 0.0, 0.3), 10.0, 0.01, name="expert"),
         TrajectorySpec((-0.5, 0.5, 0.2, -0.2), 10.0, 0.01,
                        SinusoidProbe((0.6, 1.7, 3.1, 4.9, 7.3, 9.1),
                                      [[1.0, 0.0], [0.0, 1.0], [0.7, 0.0], [0.0, 0.7], [0.4, 0.3], [0.3, 0.4]],
                                      seed=3),
                        name="exploratory")))
    # digital controllers: the plant through a zero-order hold, the expert from dlqr
    servo = zero_order_hold(_DC_SERVO, 0.005)
    servo_cost = QuadraticCost(np.diag([100.0, 1.0, 0.0]), [[0.1]])
    servo_specs = (TrajectorySpec((1.0, 0.0, 0.0), 5.0, 0.005, name="expert"),
                   TrajectorySpec((-0.5, 2.0, 0.1), 5.0, 0.005,
                                  SinusoidProbe((1.3, 3.7, 8.9, 17.3, 29.1), (2.0, 1.5, 1.0, 0.7, 0.5), seed=4),
                                  name="exploratory"))
    out["dc-servo-200hz"] = Scenario("dc-servo-200hz", "DC-motor position servo, digital controller at 200 Hz "
                                     "(n=3, m=1, singular S)", servo, servo_cost, servo_specs)
    out["dc-servo-200hz-expert-utility"] = Scenario(
        "dc-servo-200hz-expert-utility", "DC-motor servo at 200 Hz; utility only on the pure expert trajectory",
        servo, servo_cost, servo_specs, utility="expert")
    mass = zero_order_hold(_TWO_MASS, 0.01)
    out["two-mass-100hz"] = Scenario(
        "two-mass-100hz", "Two coupled masses, digital controller at 100 Hz (n=4, m=2), non-diagonal R", mass,
        out["two-mass-mimo"].cost, out["two-mass-mimo"].specs)
    return out


SCENARIOS = _build()


def random_scenario(n: int, m: int, seed: int = 0, *, trajectories: int | None = None, duration: float | None = None,
                    dt: float = 0.005, utility: str = "all", unstable: bool = True, digital: bool = False) -> Scenario:
    """A random stabilisable system with a random cost and probed trajectories.

    ``A`` has Gaussian entries scaled by 1/√n (open-loop unstable modes are kept unless
    ``unstable=False``); ``S = LL'`` has rank ``n - 1`` for odd seeds (a singular S);
    ``R`` is a random non-diagonal SPD matrix. The first trajectory is pure expert, the
    others carry a sum of ``n + 2`` sinusoids on every input, so the model-free regressors
    are persistently exciting. By default the number of trajectories (``max(3, n // 2)``) and
    their duration (``max(10, n / 2)`` s) grow with ``n`` so that they stay so. ``dt = 0.005``
    keeps the quadrature error of the moments near 1e-8 for probes up to 12 rad/s and the
    closed-loop speeds these draws produce (docs/design.md §4.4 says what a coarser step costs).

    ``digital=True`` gives the same plant under a digital controller: the zero-order-hold
    model at the sampling period ``dt`` (default then 0.05 s) with a ``dlqr`` expert.
    """
    trajectories = max(3, n // 2) if trajectories is None else trajectories
    duration = max(10.0, n / 2) if duration is None else duration
    rng = np.random.default_rng(seed)
    while True:
        A = rng.standard_normal((n, n)) / np.sqrt(n)
        if not unstable:
            A -= (np.linalg.eigvals(A).real.max() + 0.2) * np.eye(n)
        B = rng.standard_normal((n, m))
        system = LinearSystem(A, B)
        if digital:
            system = zero_order_hold(system, dt if dt != 0.005 else 0.05)
        if system.is_stabilizable() and np.linalg.matrix_rank(np.hstack(
                [np.linalg.matrix_power(system.A, k) @ system.B for k in range(n)])) == n:
            break
    L = rng.standard_normal((n, n - 1 if seed % 2 and n > 1 else n))
    S = L @ L.T / n + (0 if seed % 2 and n > 1 else 0.1) * np.eye(n)
    G = rng.standard_normal((m, m))
    R = G @ G.T / m + 0.5 * np.eye(m)
    freqs = tuple(np.round(np.geomspace(0.5, 12.0, n + 2) * rng.uniform(0.9, 1.1, n + 2), 3))
    dt = system.dt or dt
    specs = [TrajectorySpec(tuple(rng.standard_normal(n)), duration, dt, name="expert")]
    specs += [TrajectorySpec(tuple(rng.standard_normal(n)), duration, dt,
                             SinusoidProbe(freqs, 1.0 / np.sqrt(np.arange(1, n + 3)), seed=seed * 100 + i),
                             name=f"exploratory{i}") for i in range(1, trajectories)]
    kind = "digital " if digital else ""
    return Scenario(f"random-{'d' if digital else ''}n{n}-m{m}-s{seed}",
                    f"random {kind}system n={n}, m={m}, seed {seed}", system, QuadraticCost(S, R), tuple(specs),
                    utility)


def scenario_names() -> list[str]:
    """The names :func:`get_scenario` takes, in a stable order.

    Returns
    -------
    list of str

    See Also
    --------
    get_scenario : One scenario by name.

    Examples
    --------
    >>> import ioc
    >>> ioc.scenario_names()[:4]
    ['f16-diagonal', 'f16-diagonal-expert-utility', 'f16-nondiagonal', 'f16-nondiagonal-expert-utility']
    >>> "two-mass-100hz" in ioc.scenario_names()
    True
    """
    return list(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """Look a built-in scenario up by name: a system, a hidden cost and the recipe of its data.

    Parameters
    ----------
    name : str
        One of :func:`scenario_names`.

    Returns
    -------
    Scenario
        ``system``, ``cost``, ``dataset(seed=0, noise=0.0)`` (simulated on each call) and
        ``truth()`` (``S``, ``R`` and the forward-oracle ``K``, ``P``).

    Raises
    ------
    InputError
        An unknown name (the message lists the known ones).

    See Also
    --------
    scenario_names : The names.
    simulate_dataset : Data of another system or cost.
    fit : Recovers the cost from ``dataset()``.

    Examples
    --------
    >>> import numpy as np
    >>> import ioc
    >>> scenario = ioc.get_scenario("f16-nondiagonal")
    >>> scenario.system.n, scenario.system.m, scenario.utility
    (3, 1, 'all')
    >>> np.round(scenario.truth()["K"], 4)
    array([[-0.05  ,  0.0852,  0.7235]])
    >>> data = scenario.dataset(noise=0.01, seed=3)  # 1 % measurement noise
    >>> data.n_samples
    2002
    """
    try:
        return SCENARIOS[name]
    except KeyError:
        raise InputError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None
