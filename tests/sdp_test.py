"""SDP-constrained inverse LQR (docs/design.md §3.3, §4 'Interior-point accuracy')."""

import json

import numpy as np
import pytest
from conftest import assert_one_error_line, run_cli

import ioc
from ioc.core.linalg import relative_error
from ioc.data.simulate import TrajectorySpec, simulate_dataset
from ioc.errors import category_of
from ioc.io import write_csv, write_system

F16_ALL = ("f16-diagonal", "f16-nondiagonal", "f16-diagonal-expert-utility", "f16-nondiagonal-expert-utility")

#: A stiff 6-state model: entries of A from 1e-4 to 4e2 (docs/design.md §4); a plain CVXPY + Clarabel
#: model of (1)–(4) fails on it (see comparisons/bench_convex.py).
STIFF_A = np.array([[-4e2, 1e2, 0, 0, 0, 0],
                    [0, -5e1, 2e1, 0, 0, 0],
                    [0, 0, -1, 1, 0, 0],
                    [0, 0, -2, -0.5, 1, 0],
                    [0, 0, 0, 0, -1e-2, 1e-3],
                    [1e-4, 0, 0, 0, 0, -1e-4]])
STIFF_B = np.array([[1e2, 0], [0, 0], [0, 1], [1, 0], [0, 0], [0, 1e-2]])
STIFF_COST = ioc.QuadraticCost(np.diag([1e-2, 1, 1, 10, 1e2, 1e3]), np.diag([1.0, 1e-2]))


def _strip_utility(ds):
    return ioc.Dataset([ioc.Trajectory(t.t, t.X, t.U, t.V, None, t.name) for t in ds], ds.system)


def _assert_recovers(result, system, cost, tol=1e-6):
    assert relative_error(result.S, cost.S) <= tol
    assert relative_error(result.R, cost.R) <= tol
    K_true, _ = ioc.lqr(system, cost.S, cost.R)
    assert ioc.gain_error(result.K, K_true) <= tol


@pytest.mark.parametrize("name", F16_ALL)
def test_recovers_f16_cost(name):
    sc = ioc.get_scenario(name)
    r = ioc.fit(sc.dataset(), "sdp", sc.system)
    _assert_recovers(r, sc.system, sc.cost)
    assert r.diagnostics["mode"] == "exact" and r.diagnostics["undetermined"] == 0
    assert r.diagnostics["undetermined_from_gain"] == 3
    assert r.warnings == []
    # the re-solve with lqr gives back the expert's gain and P is the Riccati solution
    np.testing.assert_allclose(r.K, sc.truth()["K"], rtol=0, atol=1e-8)
    assert relative_error(r.P, sc.truth()["P"]) <= 1e-8


@pytest.mark.parametrize("name", ("two-mass-mimo", "cartpole-unstable"))
def test_recovers_other_scenarios(name):
    sc = ioc.get_scenario(name)
    _assert_recovers(ioc.fit(sc.dataset(), "sdp"), sc.system, sc.cost)


def test_stiff_model_reaches_noise_free_accuracy():
    system = ioc.LinearSystem(STIFF_A, STIFF_B)
    ds = simulate_dataset(system, STIFF_COST, (TrajectorySpec((1, -1, 0.5, 0.3, 1, -1), 5.0, 0.001),))
    r = ioc.fit(ds, "sdp")
    assert r.diagnostics["mode"] == "exact"
    _assert_recovers(r, system, STIFF_COST)


@pytest.mark.parametrize("S", [np.diag([0.0, 0.0, 1.0]), [[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]]])
def test_singular_true_S_reaches_noise_free_accuracy(S):
    """S on the boundary of the PSD cone (a plain interior-point model stops ~1e-4 away)."""
    system = ioc.get_scenario("f16-diagonal").system
    cost = ioc.QuadraticCost(S, [[1.0]])
    ds = simulate_dataset(system, cost, (TrajectorySpec((1.0, -0.5, 0.8), 10.0, 0.01),))
    r = ioc.fit(ds, "sdp")
    _assert_recovers(r, system, cost)
    assert np.linalg.eigvalsh(r.S).min() >= -1e-12


def _kalman_min(system, K):
    """min over ω of |1 + K (jωI - A)⁻¹ B| (m = 1): < 1 means K is optimal for no cost (Kalman 1964)."""
    w = np.logspace(-3, 3, 3000)
    n = system.n
    G = np.linalg.solve(1j * w[:, None, None] * np.eye(n) - system.A, np.broadcast_to(system.B, (w.size, n, 1)))
    return float(np.abs(1 + (K @ G)[:, 0, 0]).min())


@pytest.mark.parametrize("normalize", ["trace", "priess"])
def test_noisy_gain_gives_feasible_residual_answer(normalize):
    sc = ioc.get_scenario("f16-nondiagonal")
    K_noisy = np.array([[3.12, 2.73, 1.99]])  # truth + a large perturbation, still stabilising
    assert np.linalg.eigvals(sc.system.A - sc.system.B @ K_noisy).real.max() < 0
    assert _kalman_min(sc.system, K_noisy) < 0.5  # so it is optimal for no cost at all
    r = ioc.fit(None, "sdp", sc.system, gain=K_noisy, normalize=normalize)
    assert r.diagnostics["mode"] == "residual"
    assert np.linalg.eigvalsh(r.S).min() >= -1e-9 * np.abs(r.S).max()
    assert np.linalg.eigvalsh(r.R).min() > 0
    if normalize == "trace":
        assert np.trace(r.R) == pytest.approx(1.0, rel=1e-6)
    else:
        assert np.linalg.eigvalsh(r.R).min() >= 1 - 1e-6
    K_fit, _ = ioc.lqr(sc.system, r.S, r.R)
    K_init, _ = ioc.lqr(sc.system, np.eye(3), [[0.8]])  # the paper's initial guess
    assert ioc.gain_error(K_fit, K_noisy) < ioc.gain_error(K_init, K_noisy)
    assert any("not optimal for any cost" in w for w in r.warnings)


def test_noisy_data_with_utility_are_consistent_within_their_noise():
    # at 1 % noise the equations hold to what the estimated noise explains: the exact path, certified
    sc = ioc.get_scenario("f16-nondiagonal")
    r = ioc.fit(sc.dataset(noise=0.01), "sdp")
    assert r.diagnostics["mode"] == "exact" and r.diagnostics["consistent"]
    assert r.certificate.passed and r.converged
    assert relative_error(r.S, sc.cost.S) < 0.05


@pytest.mark.parametrize("seed", [2, 3])
def test_residual_mode_weighs_each_equation_by_its_noise_and_does_not_collapse(seed):
    """dc-servo-200hz at 1 %: the least squares' S is just outside the cone (the true S is singular).

    With (1) weighted by its terms' size the residual mode returned S 0.92 and 0.46 off (towards a
    zero cost); weighted by the noise the data put into each equation, under 1 %.
    """
    sc = ioc.get_scenario("dc-servo-200hz")
    r = ioc.fit(sc.dataset(seed=seed, noise=0.01), "sdp")
    assert r.diagnostics["mode"] == "residual"
    noise = r.diagnostics["residual_noise"]
    assert noise["E1"] > 100 * noise["E3"]  # B'PA_K = RK̂ is far noisier than its size ‖RK̂‖ says
    assert relative_error(r.S, sc.cost.S) < 0.01 and relative_error(r.R, sc.cost.R) < 0.01


def test_inconsistent_utility_uses_residual_mode_and_exact_mode_refuses():
    # a utility 30 % off a quadratic, smoothly: beyond any noise the data show
    sc = ioc.get_scenario("f16-nondiagonal")
    ds = sc.dataset()
    bent = ioc.Dataset([ioc.Trajectory(t.t, t.X, t.U, t.V, t.xi * (1.0 + 0.3 * np.sin(0.5 * t.t)), t.name)
                        for t in ds], ds.system)
    r = ioc.fit(bent, "sdp")
    assert r.diagnostics["mode"] == "residual" and not r.diagnostics["consistent"]
    # converged is the solve's own (it did converge); the certificate's failure is what flags the result
    assert not r.certificate.passed and not r.success and r.status == "not-certified"
    assert any(issubclass(category_of(w), ioc.CertificateWarning) for w in r.warnings)
    with pytest.raises(ioc.SolverError, match="inconsistent") as exc:
        ioc.fit(bent, "sdp", mode="exact")
    assert exc.value.exit_code == 4


def test_gain_alone_is_not_identifiable_without_normalisation():
    sc = ioc.get_scenario("f16-nondiagonal")
    with pytest.raises(ioc.NotIdentifiableError, match="3-dimensional family") as exc:
        ioc.fit(_strip_utility(sc.dataset()), "sdp")
    assert exc.value.dimension == 3 and exc.value.exit_code == 3


@pytest.mark.parametrize("normalize", ["trace", "priess"])
def test_normalised_family_member_reproduces_the_gain(normalize):
    sc = ioc.get_scenario("f16-nondiagonal")
    K = sc.truth()["K"]
    r = ioc.fit(None, "sdp", sc.system, gain=K, normalize=normalize)
    assert r.diagnostics["mode"] == "exact"
    assert r.diagnostics["undetermined"] == 3 and any("3-dimensional family" in w for w in r.warnings)
    assert ioc.gain_error(r.K, K) <= 1e-8  # every member of the family has the expert's gain
    assert np.linalg.eigvalsh(r.S).min() >= -1e-9 * np.abs(r.S).max()
    if normalize == "trace":
        assert np.trace(r.R) == pytest.approx(1.0, rel=1e-12)
    else:
        assert r.R[0, 0] >= 1 - 1e-9


def test_other_solver_is_selectable_and_polished():
    """SCS is far less accurate than Clarabel, but the member is polished onto the exact equations."""
    sc = ioc.get_scenario("f16-diagonal")
    r = ioc.fit(None, "sdp", sc.system, gain=sc.truth()["K"], normalize="trace", solver="SCS")
    assert r.diagnostics["solver"] == "SCS"
    assert ioc.gain_error(r.K, sc.truth()["K"]) <= 1e-8
    with pytest.raises(ioc.InputError, match="not installed"):
        ioc.fit(None, "sdp", sc.system, gain=sc.truth()["K"], normalize="trace", solver="NO_SUCH_SOLVER")


def test_fixed_R_is_a_restriction_for_m_above_one():
    sc = ioc.get_scenario("two-mass-mimo")
    K = sc.truth()["K"]
    r = ioc.fit(None, "sdp", sc.system, gain=K, R_fixed=np.eye(2))
    assert any("restriction, not a normalisation" in w for w in r.warnings)
    np.testing.assert_allclose(r.R, np.eye(2), atol=1e-6)
    # the true R is not I and K̂B is not symmetric, so no cost with R = I gives K exactly
    assert not np.allclose(K @ sc.system.B, (K @ sc.system.B).T)
    assert r.diagnostics["mode"] == "residual"


def test_fixed_R_for_m_one_matches_truth_scaled():
    sc = ioc.get_scenario("f16-diagonal")
    r = ioc.fit(None, "sdp", sc.system, gain=sc.truth()["K"], normalize="fixed", R_fixed=1.0)
    assert r.R[0, 0] == pytest.approx(1.0)
    assert ioc.gain_error(r.K, sc.truth()["K"]) <= 1e-8


def test_needs_a_system():
    ds = ioc.get_scenario("f16-diagonal").dataset()
    with pytest.raises(ioc.InputError, match="needs the system"):
        ioc.fit(ioc.Dataset(ds.trajectories), "sdp")


def test_cli_sdp(tmp_path, capsys):
    sc = ioc.get_scenario("f16-nondiagonal-expert-utility")
    data, sysf, out = tmp_path / "d.csv", tmp_path / "s.json", tmp_path / "r.json"
    write_csv(sc.dataset(), data)
    write_system(sc.system, sysf)
    code, _, err = run_cli(capsys, "fit", data, "--method", "sdp", "--system", sysf, "--json", out, "--quiet")
    assert code == 0, err
    res = json.loads(out.read_text())
    assert res["method"] == "sdp" and res["diagnostics"]["mode"] == "exact"
    assert relative_error(res["S"], sc.cost.S) <= 1e-6
    code, _, err = run_cli(capsys, "fit", data, "--method", "sdp", "--quiet")
    assert code == 2 and "needs the system" in err
    assert_one_error_line(err)


def test_cli_sdp_without_utility_exits_3_then_normalised(tmp_path, capsys):
    sc = ioc.get_scenario("f16-diagonal")
    data, sysf, out = tmp_path / "d.csv", tmp_path / "s.json", tmp_path / "r.json"
    write_csv(_strip_utility(sc.dataset()), data)
    write_system(sc.system, sysf)
    code, _, err = run_cli(capsys, "fit", data, "--method", "sdp", "--system", sysf, "--quiet")
    assert code == 3 and "3-dimensional family" in err
    assert_one_error_line(err)
    code, _, err = run_cli(capsys, "fit", data, "--method", "sdp", "--system", sysf, "--normalize", "priess",
                           "--json", out, "--quiet")
    assert code == 0, err
    res = json.loads(out.read_text())
    assert any("3-dimensional family" in w for w in res["warnings"])
    assert ioc.gain_error(np.array(res["K"]), sc.truth()["K"]) <= 1e-8
    code, _, err = run_cli(capsys, "fit", data, "--method", "sdp", "--system", sysf, "--normalize", "fixed",
                           "--R-fixed", "2", "--json", out, "--quiet")
    assert code == 0, err
    assert json.loads(out.read_text())["R"] == [[2.0]]
