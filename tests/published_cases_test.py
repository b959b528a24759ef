"""Published LQR cases, with data generated independently of ``ioc.simulate``.

The plants, costs and printed answers come from their sources:

- CAREX #1 and DAREX #5 (Benner, Laub & Mehrmann 1995, as in scipy's
  ``scipy/linalg/tests/test_solvers.py``); their exact Riccati solutions are derived here by hand
  and checked against ``scipy.linalg.solve_continuous_are`` / ``solve_discrete_are``;
- the Altair Compose ``lqr`` example 1 (``A = [0.8 0; 0.8 1]``, ``B = [0.6; 0.6]``, ``Q = C'C`` with
  ``C = [0 1]``, ``R = 1``), which prints ``G = [-1.77636e-15 6.16228]`` and
  ``X = [8.21637 -8.21637; -8.21637 18.48683]`` — a zero gain entry and a singular ``Q``;
- Jiang & Jiang's diesel engine (Automatica 2012; the authors' code: ``Q = diag(1, 1, .1, .1, .1,
  .1)``, ``R = I``);
- python-control's scalar integrator (``lqr(0, 1, 10, 2)``) and deadbeat plant (``dlqr(0, 1, ...)``).

The expert is simulated with python-control (``lqr``/``dlqr`` and ``forced_response`` of the
closed loop, or the discrete recursion by hand). A gain that no cost explains: pole placement at
``-0.1 ± 1j`` on the double integrator, which violates Kalman's return-difference inequality
``|1 + K(jωI - A)⁻¹B| ≥ 1`` — for a single input it holds exactly for the LQR-optimal gains (Kalman
1964); here it reads ``k₂² ≥ 2k₁``, and ``0.2² < 2·1.01``.

Undetermined directions are counted independently by ``scipy.linalg.null_space`` of the gain
condition ``(P, R) ↦ B'P - RK`` (discrete ``B'P(A - BK) - RK``), less one for the scale.
"""

import control
import numpy as np
import pytest
from scipy.linalg import null_space, solve_continuous_are, solve_discrete_are

import ioc

# ---- the cases -------------------------------------------------------------------------------

CAREX1 = dict(A=[[0.0, 1.0], [0.0, 0.0]], B=[[0.0], [1.0]], Q=np.diag([1.0, 2.0]), R=[[1.0]], dt=None)
DAREX5 = dict(A=[[0.0, 1.0], [0.0, 0.0]], B=[[0.0], [1.0]], Q=[[1.0, 2.0], [2.0, 4.0]], R=[[1.0]], dt=1.0)
ALTAIR1 = dict(A=[[0.8, 0.0], [0.8, 1.0]], B=[[0.6], [0.6]], Q=np.diag([0.0, 1.0]), R=[[1.0]], dt=None)
DIESEL = dict(
    A=[[-0.4125, -0.0248, 0.0741, 0.0089, 0, 0], [101.5873, -7.2651, 2.7608, 2.8068, 0, 0],
       [0.0704, 0.0085, -0.0741, -0.0089, 0, 0.0200], [0.0878, 0.2672, 0, -0.3674, 0.0044, 0.3962],
       [-1.8414, 0.0990, 0, 0, -0.0343, -0.0330], [0, 0, 0, -359, 187.5364, -87.0316]],
    B=[[-0.0042, 0.0064], [-1.0360, 1.5849], [0.0042, 0], [0.1261, 0], [0, -0.0168], [0, 0]],
    Q=np.diag([1, 1, 0.1, 0.1, 0.1, 0.1]), R=np.eye(2), dt=None)
INTEGRATOR = dict(A=[[0.0]], B=[[1.0]], Q=[[10.0]], R=[[2.0]], dt=None)
DEADBEAT = dict(A=[[0.0]], B=[[1.0]], Q=[[1.0]], R=[[1.0]], dt=1.0)


def arrays(case):
    return tuple(np.atleast_2d(np.asarray(case[k], float)) for k in ("A", "B", "Q", "R")) + (case["dt"],)


def expert(case):
    """``(K, P)`` from python-control."""
    A, B, Q, R, dt = arrays(case)
    K, P, _ = (control.dlqr if dt else control.lqr)(A, B, Q, R)
    return np.asarray(K), np.asarray(P)


def probe(t, m, phase):
    f = np.array([0.7, 1.9, 3.1, 5.3])
    return np.stack([np.sin(np.outer(t, f * (1 + 0.3 * j)) + phase + np.arange(4)).sum(axis=1) for j in range(m)],
                    axis=1)


def data(case, utility="all", K=None, duration=8.0, step=0.01, amplitude=1.0, steps=60):
    """Noise-free expert data: one pure expert trajectory and two probed ones.

    ``utility``: ``"all"`` (every sample), ``"expert"`` (the pure expert trajectory only) or ``"none"``.
    """
    A, B, Q, R, dt = arrays(case)
    n, m = B.shape
    K = expert(case)[0] if K is None else np.atleast_2d(K)
    x0s = [np.linspace(1.0, -1.0, n), np.linspace(0.5, 1.0, n), np.linspace(-1.0, 0.3, n)]
    trajs = []
    for i, x0 in enumerate(x0s):
        probed = i > 0
        if dt is None:
            t = np.arange(int(round(duration / step)) + 1) * step
            fine = np.linspace(0.0, t[-1], 16 * (t.size - 1) + 1)
            v = amplitude * probe(fine, m, i) if probed else np.zeros((fine.size, m))
            loop = control.ss(A - B @ K, B, np.vstack([np.eye(n), -K]), np.vstack([np.zeros((n, m)), np.eye(m)]))
            Y = np.asarray(control.forced_response(loop, fine, v.T, x0).outputs).reshape(n + m, -1).T[::16]
            X, U, V = Y[:, :n], Y[:, n:], v[::16]
        else:
            t = np.arange(steps) * dt
            V = amplitude * probe(0.37 * t, m, i) if probed else np.zeros((steps, m))
            X, U = np.zeros((steps, n)), np.zeros((steps, m))
            X[0] = x0
            for k in range(steps):
                U[k] = -K @ X[k] + V[k]
                if k + 1 < steps:
                    X[k + 1] = A @ X[k] + B @ U[k]
        xi = np.einsum("ki,ij,kj->k", X, Q, X) + np.einsum("ki,ij,kj->k", U, R, U)
        if utility == "none" or (utility == "expert" and probed):
            xi = None
        trajs.append(ioc.Trajectory(t, X, U, V if probed else None, xi, name=f"t{i}"))
    return ioc.Dataset(tuple(trajs), ioc.LinearSystem(A, B, dt), dt=dt)


def independent_count(case, K=None):
    """Dimension of the costs with the gain ``K``, up to scale: the null space of the gain condition."""
    A, B, _, _, dt = arrays(case)
    n, m = B.shape
    K = expert(case)[0] if K is None else K
    iu = np.triu_indices(n)
    cols = []
    for k in range(iu[0].size + 1):  # vech P, then r (m = 1 here) or the entries of R
        P = np.zeros((n, n))
        Rm = np.zeros((m, m))
        if k < iu[0].size:
            P[iu[0][k], iu[1][k]] = P[iu[1][k], iu[0][k]] = 1.0
        else:
            Rm[0, 0] = 1.0
        E1 = B.T @ P - Rm @ K if dt is None else B.T @ P @ (A - B @ K) - Rm @ K
        cols.append(E1.ravel())
    assert m == 1
    return null_space(np.array(cols).T).shape[1] - 1


# ---- the benchmark solutions themselves -------------------------------------------------------

def test_benchmark_solutions_are_the_published_ones():
    # CAREX #1: P = [[2, 1], [1, 2]], K = [1, 2] (A'P + PA - PBB'P + Q = 0 solved by hand)
    A, B, Q, R, _ = arrays(CAREX1)
    np.testing.assert_allclose(solve_continuous_are(A, B, Q, R), [[2, 1], [1, 2]], rtol=1e-13)
    # DAREX #5: P = [[1, 2], [2, c]] with c = 5 - 4/(1 + c), i.e. c = 2 + √5, and K = [0, 2/(3 + √5)]
    # (its DARE by hand)
    A, B, Q, R, _ = arrays(DAREX5)
    np.testing.assert_allclose(solve_discrete_are(A, B, Q, R), [[1, 2], [2, 2 + np.sqrt(5)]], rtol=1e-13)
    np.testing.assert_allclose(expert(DAREX5)[0], [[0, (3 - np.sqrt(5)) / 2]], atol=1e-14)
    # Altair example 1 prints these digits
    K, P = expert(ALTAIR1)
    np.testing.assert_allclose(np.round(K, 5), [[0.0, 6.16228]], atol=1e-12)
    np.testing.assert_allclose(np.round(P, 5), [[8.21637, -8.21637], [-8.21637, 18.48683]], atol=1e-12)


# ---- what the data determine: counts against an independent one --------------------------------

@pytest.mark.parametrize("case, count, formula", [(CAREX1, 1, 1), (DAREX5, 2, 1), (ALTAIR1, 1, 1),
                                                  (DEADBEAT, 1, 0), (INTEGRATOR, 0, 0)])
def test_undetermined_count_matches_an_independent_count(case, count, formula):
    A, B, _, _, dt = arrays(case)
    K = expert(case)[0]
    assert independent_count(case, K) == count
    report = ioc.identifiability_report(system=ioc.LinearSystem(A, B, dt), K=K)
    assert report.undetermined_from_gain == count
    assert report.formula == formula <= count  # the formula is a lower bound


def test_darex5_count_from_data_whose_gain_estimate_has_rounding_in_a_zero_entry():
    ds = data(DAREX5, "none")
    r = ioc.fit(ds, "sdp", normalize="priess")
    assert r.diagnostics["undetermined"] == independent_count(DAREX5)
    K = expert(DAREX5)[0]
    assert ioc.gain_error(r.K, K) < 1e-9 and r.success


def test_darex5_sdp_with_utility_everywhere_is_exact():
    ds = data(DAREX5, "all")
    r = ioc.fit(ds, "sdp")
    A, B, Q, R, _ = arrays(DAREX5)
    np.testing.assert_allclose(r.S, Q, atol=1e-9)
    np.testing.assert_allclose(r.R, R, atol=1e-9)
    assert r.diagnostics["mode"] == "exact" and r.success
    ioc.fit(ds, "sdp", mode="exact")  # consistent equations: no refusal


# ---- every method with utility: the published digits ------------------------------------------

@pytest.mark.parametrize("method", ["sdp", "oneshot", "utility-ls"])
def test_altair_with_utility_reproduces_the_printed_gain_and_riccati_solution(method):
    r = ioc.fit(data(ALTAIR1, "all", duration=4.0), method)
    assert r.success
    np.testing.assert_allclose(np.round(r.K, 5), [[0.0, 6.16228]], atol=1e-12)
    np.testing.assert_allclose(np.round(r.P, 5), [[8.21637, -8.21637], [-8.21637, 18.48683]], atol=1e-12)


# ---- normalisation rules hold in the user's units -------------------------------------------------

@pytest.fixture(scope="module")
def carex1_milli():
    """CAREX #1 with the input in units 1000 times larger (B × 1e3, R × 1e6): the fit rescales it."""
    case = dict(CAREX1, B=[[0.0], [1e3]], R=[[1e6]])
    return case, data(case, "none", amplitude=1e-3)


@pytest.mark.parametrize("method", ["sdp", "oneshot"])
def test_trace_normalisation_in_the_users_units(carex1_milli, method):
    case, ds = carex1_milli
    r = ioc.fit(ds, method, normalize="trace", certify=False)
    assert np.trace(r.R) == pytest.approx(1.0, rel=1e-9)
    assert ioc.gain_error(r.K, expert(case)[0]) < 1e-5
    assert any("trace(R) = 1" in w for w in r.warnings)


@pytest.mark.parametrize("method", ["sdp", "oneshot"])
def test_priess_normalisation_in_the_users_units(carex1_milli, method):
    case, ds = carex1_milli
    r = ioc.fit(ds, method, normalize="priess-relaxed", certify=False)
    assert np.linalg.eigvalsh(r.R).min() == pytest.approx(1.0, rel=1e-9)  # R ⪰ I, tight
    assert ioc.gain_error(r.K, expert(case)[0]) < 1e-5
    r = ioc.fit(ds, method, normalize="priess", certify=False)  # Priess et al.'s LMI: S ⪰ I and R ⪰ I, one tight
    low = min(np.linalg.eigvalsh(r.S).min(), np.linalg.eigvalsh(r.R).min())
    assert low == pytest.approx(1.0, rel=1e-6)
    assert ioc.gain_error(r.K, expert(case)[0]) < 1e-5


@pytest.mark.parametrize("method", ["sdp", "oneshot"])
def test_fixed_R_for_one_input_only_sets_the_scale(carex1_milli, method):
    case, ds = carex1_milli
    r = ioc.fit(ds, method, R_fixed=1.0, certify=False)
    np.testing.assert_array_equal(r.R, [[1.0]])
    assert ioc.gain_error(r.K, expert(case)[0]) < 1e-5
    assert not any("restriction" in w for w in r.warnings)


# ---- a gain that no cost explains is not "not identifiable" --------------------------------------

POLE_PLACED = np.array([[1.01, 0.2]])  # poles -0.1 ± 1j: k₂² = 0.04 < 2k₁ = 2.02, no cost gives it


def test_pole_placed_gain_is_reported_not_optimal_rather_than_not_identifiable():
    assert POLE_PLACED[0, 1] ** 2 < 2 * POLE_PLACED[0, 0]  # Kalman's inequality fails
    system = ioc.LinearSystem(*arrays(CAREX1)[:2])
    r = ioc.fit(None, "sdp", system, gain=POLE_PLACED)  # no NotIdentifiableError
    assert any("not optimal for any cost" in w for w in r.warnings)
    assert ioc.gain_error(r.K, POLE_PLACED) > 0.1  # the nearest cost, which does not give it
    with pytest.raises(ioc.SolverError, match="not optimal for any cost"):
        ioc.fit(None, "sdp", system, gain=POLE_PLACED, mode="exact")  # exit 4, not 3
    r = ioc.fit(data(CAREX1, "none", K=POLE_PLACED), "sdp")
    assert not r.success and any("not optimal for any cost" in w for w in r.warnings)


def test_optimal_gain_without_utility_is_still_refused_as_undetermined():
    with pytest.raises(ioc.NotIdentifiableError, match="family"):
        ioc.fit(None, "sdp", ioc.LinearSystem(*arrays(CAREX1)[:2]), gain=expert(CAREX1)[0])


# ---- optimal experts on the boundary of the cone are found -----------------------------------------

@pytest.mark.parametrize("options", [{"normalize": "trace"}, {"normalize": "priess-relaxed"}, {"R_fixed": 1.0}])
def test_altair_zero_gain_entry_and_singular_Q(options):
    A, B, _, _, _ = arrays(ALTAIR1)
    K = expert(ALTAIR1)[0]
    r = ioc.fit(None, "sdp", (A, B), gain=K, **options)
    assert r.success and r.diagnostics["mode"] == "exact"
    assert ioc.gain_error(r.K, K) < 1e-9
    assert not any("not optimal" in w for w in r.warnings)


@pytest.mark.parametrize("normalize", ["trace", "priess"])
def test_diesel_engine_member_on_the_boundary(normalize):
    A, B, _, _, _ = arrays(DIESEL)
    K = expert(DIESEL)[0]
    r = ioc.fit(None, "sdp", (A, B), gain=K, normalize=normalize)
    assert r.success and r.diagnostics["mode"] == "exact"
    assert ioc.gain_error(r.K, K) < 1e-9


# ---- the scale is never chosen silently -----------------------------------------------------------

@pytest.mark.parametrize("method", ["sdp", "oneshot"])
def test_scalar_integrator_without_utility_refuses_the_open_scale(method):
    ds = data(INTEGRATOR, "none", duration=4.0)
    with pytest.raises(ioc.NotIdentifiableError, match="scale"):
        ioc.fit(ds, method)
    r = ioc.fit(ds, method, normalize="trace")
    assert r.R[0, 0] == pytest.approx(1.0) and r.S[0, 0] == pytest.approx(5.0, rel=1e-6)  # truth 10, 2 scaled
    assert any("scale" in w for w in r.warnings)
