"""The paper's hippocampal learning algorithm (docs/design.md §3.1, issue 3)."""

import json
import re
import warnings

import control
import numpy as np
import pytest
from conftest import assert_one_error_line, run_cli

import ioc
from ioc.core.linalg import relative_error
from ioc.data.dataset import Dataset
from ioc.data.model import Trajectory
from ioc.errors import DivergenceError, InputError, NotIdentifiableError, NotPersistentlyExcitingError
from ioc.io import write_csv
from ioc.methods.hippocampal import DEFAULTS

RESULT_KEYS = {"method", "S", "R", "P", "K", "converged", "success", "status", "message", "iterations", "seconds",
               "warnings", "diagnostics", "dt",
               "certificate", "uncertainty", "N", "x_ref", "u_ref", "crlb"}  # the last four: DESIGN §8 (issues 33, 29)


@pytest.fixture(scope="module")
def data():
    names = ("f16-diagonal", "f16-nondiagonal", "f16-diagonal-expert-utility", "f16-nondiagonal-expert-utility",
             "cartpole-unstable")
    return {name: ioc.get_scenario(name).dataset() for name in names}


@pytest.fixture(scope="module")
def fits(data):
    """The paper's iteration (α = 0.5, S0 = I, R0 = 0.8)."""
    return {name: ioc.fit(data[name], "hippocampal", alpha=0.5) for name in ("f16-diagonal", "f16-nondiagonal")}


def _no_probe(ds):
    return Dataset(tuple(tr for tr in ds if not tr.is_exploratory))


@pytest.mark.parametrize("name", ["f16-diagonal", "f16-nondiagonal"])
def test_recovers_the_paper_costs(fits, name):
    truth = ioc.get_scenario(name).truth()
    res = fits[name]
    assert res.converged and res.method == "hippocampal"
    assert relative_error(res.S, truth["S"]) <= 1e-6
    assert relative_error(res.R, truth["R"]) <= 1e-6
    assert relative_error(res.P, truth["P"]) <= 1e-6
    assert res.warnings == []


@pytest.mark.parametrize("name", ["f16-diagonal", "f16-nondiagonal"])
def test_lqr_of_the_recovered_cost_gives_back_the_expert_gain(fits, data, name):
    sc = ioc.get_scenario(name)
    res = fits[name]
    K, _ = ioc.lqr(sc.system, res.S, res.R)
    assert ioc.gain_error(K, sc.truth()["K"]) <= 1e-6
    assert ioc.gain_error(K, ioc.estimate_gain(data[name])) <= 1e-6
    # the result's own gain (PI at the recovered cost) is the expert gain too
    assert ioc.gain_error(res.K, sc.truth()["K"]) <= 1e-6


def test_history_has_one_entry_per_episode_and_ends_at_the_result(fits, data):
    res = fits["f16-nondiagonal"]
    system = data["f16-nondiagonal"].system
    n, m = 3, 1
    for key, shape in (("S", (n, n)), ("R", (m, m)), ("P", (n, n)), ("K", (m, n))):
        assert res.history[key].shape == (res.iterations, *shape)
        # the system is known: the result's P, K are the Riccati ones of its cost, the iteration's its diagnostics'
        last = res[key] if key in ("S", "R") else res.diagnostics[f"{key}_iterate"]
        np.testing.assert_array_equal(res.history[key][-1], last)
    K, P, _ = control.lqr(system.A, system.B, res.S, res.R)
    assert relative_error(res.K, K) <= 1e-10 and relative_error(res.P, P) <= 1e-10
    for key in ("gain_error", "step", "alpha"):
        assert res.history[key].shape == (res.iterations,)
    assert res.diagnostics["episodes"] == res.iterations
    assert res.history["step"][-1] < res.diagnostics["tol"]
    assert res.diagnostics["gain_error"] == res.history["gain_error"][-1]
    assert res.diagnostics["persistent_excitation"] == {**res.diagnostics["persistent_excitation"],
                                                        "rank": 9, "needed": 9}


def test_no_probe_raises_the_persistent_excitation_error(data):
    with pytest.raises(NotPersistentlyExcitingError) as info:
        ioc.fit(_no_probe(data["f16-diagonal"]), "hippocampal")
    assert (info.value.rank, info.value.needed) == (6, 9)
    assert "rank 6 of 9" in str(info.value) and "probing signal" in str(info.value)


def test_no_probe_through_the_cli_is_exit_3(capsys, tmp_path, data):
    path = tmp_path / "expert.csv"
    write_csv(_no_probe(data["f16-diagonal"]), path)
    code, out, err = run_cli(capsys, "fit", path, "--method", "hippocampal")
    assert code == 3
    assert_one_error_line(err)
    assert "not persistently exciting" in err and "6 of 9" in err


def test_without_utility_the_cost_is_not_identifiable(data):
    ds = Dataset(tuple(Trajectory(tr.t, tr.X, tr.U, tr.V, None, tr.name) for tr in data["f16-diagonal"]))
    with pytest.raises(NotIdentifiableError) as info:
        ioc.fit(ds, "hippocampal")
    # 3: the costs with the same gain, up to scale, as every method counts them (docs/design.md §4.2)
    assert info.value.dimension == 3


def test_too_few_utility_samples_are_not_identifiable(data):
    ds = data["f16-diagonal"]
    expl = ds[1]
    xi = np.full(expl.k, np.nan)
    xi[:3] = expl.xi[:3]
    few = Dataset((Trajectory(ds[0].t, ds[0].X, ds[0].U), Trajectory(expl.t, expl.X, expl.U, expl.V, xi)))
    with pytest.raises(NotIdentifiableError, match="3 utility samples"):
        ioc.fit(few, "hippocampal")


def test_small_budget_reports_not_converged_and_a_decreasing_error(data):
    name = "f16-nondiagonal-expert-utility"
    res = ioc.fit(data[name], "hippocampal", alpha=0.5, episodes=40)
    assert res.converged is False and res.iterations == 40
    assert any("budget" in w for w in res.warnings)
    assert res.diagnostics["stop_reason"] == "budget"
    truth = ioc.get_scenario(name).truth()
    err_S = np.array([relative_error(S, truth["S"]) for S in res.history["S"]])
    # after the first few episodes both the gain error and the error of S decrease every episode
    assert np.all(np.diff(res.history["gain_error"][5:]) < 0)
    assert np.all(np.diff(err_S[5:]) < 0)


def test_budget_hit_through_the_cli_is_exit_0(capsys, tmp_path, data):
    path = tmp_path / "eu.csv"
    out_json = tmp_path / "res.json"
    write_csv(data["f16-nondiagonal-expert-utility"], path)
    code, out, err = run_cli(capsys, "fit", path, "--method", "hippocampal", "--alpha", "0.5", "--episodes", "10",
                             "--json", out_json)
    assert code == 0
    res = json.loads(out_json.read_text())
    assert res["converged"] is False and res["iterations"] == 10
    assert any("budget" in w for w in res["warnings"])
    assert re.search(r"Converged:\s+False", out) and "Warning:" in out


@pytest.mark.parametrize("alpha", [2.0, 50.0])
def test_a_large_step_diverges_with_an_error_not_nan(data, alpha):
    with pytest.raises(DivergenceError) as info:
        ioc.fit(data["f16-diagonal-expert-utility"], "hippocampal", alpha=alpha)
    msg = str(info.value)
    assert f"episode {info.value.episode}" in msg and "smaller alpha" in msg
    assert "nan" not in msg.lower()


def test_divergence_through_the_cli_is_exit_4(capsys, tmp_path, data):
    path = tmp_path / "eu.csv"
    write_csv(data["f16-diagonal-expert-utility"], path)
    code, out, err = run_cli(capsys, "fit", path, "--method", "hippocampal", "--alpha", "2")
    assert code == 4
    assert_one_error_line(err)
    assert "diverged at episode" in err and "nan" not in (out + err).lower()


def test_cli_happy_path_writes_the_result_json(capsys, tmp_path, data):
    path = tmp_path / "nd.csv"
    out_json = tmp_path / "res.json"
    write_csv(data["f16-nondiagonal"], path)
    code, out, err = run_cli(capsys, "fit", path, "--method", "hippocampal", "--alpha", "0.5", "--S0", "1,1,1",
                             "--R0", "0.8", "--json", out_json, "--quiet")
    assert code == 0, err
    assert re.search(r"Converged:\s+True", out) and "S[0,0]" in out and "R[0,0]" in out
    res = json.loads(out_json.read_text())
    assert set(res) == RESULT_KEYS
    assert res["method"] == "hippocampal" and res["converged"] is True
    assert isinstance(res["iterations"], int) and isinstance(res["seconds"], float)
    truth = ioc.get_scenario("f16-nondiagonal").truth()
    assert relative_error(np.array(res["S"]), truth["S"]) <= 1e-6
    assert relative_error(np.array(res["R"]), truth["R"]) <= 1e-6
    assert np.array(res["K"]).shape == (1, 3) and np.array(res["P"]).shape == (3, 3)
    assert res["diagnostics"]["alpha"] == 0.5


def _episodes_to(res, S_true, level=1e-4):
    err = [relative_error(S, S_true) for S in res.history["S"]]
    return next((k + 1 for k, e in enumerate(err) if e < level), None)


def test_adaptive_step_needs_far_fewer_episodes(data):
    name = "f16-nondiagonal-expert-utility"
    truth = ioc.get_scenario(name).truth()
    fixed = ioc.fit(data[name], "hippocampal", alpha=0.5, episodes=200)
    auto = ioc.fit(data[name], "hippocampal", alpha="auto", episodes=200)
    assert not fixed.converged and auto.converged
    assert auto.iterations <= 200 // 4  # within a quarter of the budget the fixed step does not converge in
    assert relative_error(auto.S, truth["S"]) <= 1e-6 and relative_error(auto.R, truth["R"]) <= 1e-6
    assert relative_error(fixed.S, truth["S"]) > 1e-2
    assert auto.diagnostics["alpha"] == "auto" and auto.diagnostics["gain_error"] <= auto.diagnostics["gain_tolerance"]


def test_every_episode_is_counted_with_its_own_history_entry(data):
    """One PI per episode for the fixed step; every trial point of the robust mode is an episode with an entry."""
    ds = data["f16-diagonal-expert-utility"]
    fixed = ioc.fit(ds, "hippocampal", alpha=0.5, episodes=7)
    assert fixed.diagnostics["policy_iteration_solves"] == 8 and fixed.history["accepted"].all()
    res = ioc.fit(ds, "hippocampal", S0=0.1)
    d, h = res.diagnostics, res.history
    assert res.iterations == d["episodes"] == len(h["S"]) == len(h["accepted"]) == len(h["kind"])
    assert d["newton_episodes"] + d["plain_episodes"] + d["rejected_episodes"] <= res.iterations
    rejected = np.nonzero(~h["accepted"])[0]
    assert all(np.isnan(h["step"][k]) for k in rejected)  # a rejected trial is not a step


def test_the_removed_modal_step_is_an_input_error_naming_the_valid_values(data):
    with pytest.raises(InputError, match=r"alpha must be a positive number or 'auto', got 'modal'"):
        ioc.fit(data["f16-diagonal"], "hippocampal", alpha="modal")


def test_adaptive_step_recovers_where_the_fixed_step_diverges(data):
    """α = 1 diverges on the expert-utility data (docs/design.md §4); the trust region on α does not."""
    name = "f16-diagonal-expert-utility"
    with pytest.raises(DivergenceError):
        ioc.fit(data[name], "hippocampal", alpha=1.0)
    res = ioc.fit(data[name], "hippocampal", alpha="auto")
    assert res.converged
    assert relative_error(res.S, ioc.get_scenario(name).truth()["S"]) <= 1e-6


@pytest.mark.parametrize("alpha", [0.5, "auto"])
def test_unstable_plant_stops_at_its_floor(data, alpha):
    name = "cartpole-unstable"
    truth = ioc.get_scenario(name).truth()
    res = ioc.fit(data[name], "hippocampal", alpha=alpha)
    assert res.converged and res.iterations < 50
    assert relative_error(res.S, truth["S"]) <= 1e-6 and relative_error(res.R, truth["R"]) <= 1e-6
    assert np.isfinite(res.history["S"]).all()


def test_options_projection_estimators_and_given_gain(data, fits):
    ds = data["f16-diagonal"]
    truth = ioc.get_scenario("f16-diagonal").truth()
    proj = ioc.fit(ds, "hippocampal", alpha=0.5, project=True)
    np.testing.assert_allclose(proj.S, fits["f16-diagonal"].S, rtol=1e-9, atol=1e-9)
    given = ioc.fit(ds, "hippocampal", gain=truth["K"])
    assert given.diagnostics["gain_estimator"] == "given"
    assert relative_error(given.S, truth["S"]) <= 1e-6
    tls = ioc.fit(ds, "hippocampal", gain_estimator="tls")
    assert relative_error(tls.S, truth["S"]) <= 1e-6
    heavy = ioc.fit(ds, "hippocampal", utility_weight=10.0, S0=2.0, R0=[[1.0]])
    assert relative_error(heavy.S, truth["S"]) <= 1e-6
    with pytest.raises(InputError):
        ioc.fit(ds, "hippocampal", gain=np.ones((2, 3)))
    with pytest.raises(InputError):
        ioc.fit(ds, "hippocampal", alpha=-1.0)
    with pytest.raises(InputError):
        ioc.fit(ds, "hippocampal", R0=-1.0)


def test_callback_sees_every_episode(data):
    calls = []
    res = ioc.fit(data["f16-diagonal"], "hippocampal", callback=lambda i, total, note="": calls.append((i, total)))
    assert [c[0] for c in calls] == list(range(1, res.iterations + 1))
    assert {c[1] for c in calls} == {DEFAULTS["episodes"]}


def test_convergence_figure_panels(fits):
    from ioc.apps.plots import plot_hippocampal_convergence, pyplot

    res = fits["f16-nondiagonal"]
    truth = ioc.get_scenario("f16-nondiagonal").truth()
    plt = pyplot()
    fig, (ax_c, ax_d) = plt.subplots(1, 2)
    plot_hippocampal_convergence(ax_c, ax_d, res, truth)
    assert ax_c.get_yscale() == "log" and len(ax_c.get_lines()) == 4
    # episode 0 (the initial cost) to the last episode
    x, y = ax_c.get_lines()[2].get_data()  # ||S_{i+1} - S_i||
    np.testing.assert_allclose(y[-1], np.linalg.norm(res.history["S"][-1] - res.history["S"][-2], 2))
    solid = [ln for ln in ax_d.get_lines() if ln.get_linestyle() == "-"]
    dashed = [ln for ln in ax_d.get_lines() if ln.get_linestyle() == "--"]
    assert len(solid) == len(dashed) == 7  # 6 elements of S (upper triangle) + R
    x, y = solid[0].get_data()
    assert x[0] == 0 and y[0] == 1.0 and x[-1] == res.iterations and y[-1] == res.S[0, 0]
    plt.close(fig)


def test_drift_after_the_floor_stops_and_returns_the_best_episode(data, monkeypatch):
    """docs/design.md §4: past its accuracy floor the fixed step can drift; the stopping rule catches it.

    The drift is injected: after episode 8 the least-squares answer is pushed away by a
    perturbation that grows geometrically (the tolerance is 0, so only the drift rule can stop).
    """
    import ioc.methods.hippocampal as hip

    original = hip._Episodes.extract
    calls = {"n": 0}

    def drifting(self, Pc, Kc, full=False):
        S, R = original(self, Pc, Kc)
        calls["n"] += 1
        if calls["n"] > 8:
            S = S + 1e-9 * 1.5 ** (calls["n"] - 8) * np.eye(S.shape[0])
        return S, R

    monkeypatch.setattr(hip._Episodes, "extract", drifting)
    res = ioc.fit(data["f16-diagonal"], "hippocampal", alpha=0.5, tol=0.0, episodes=500, drift_patience=10)
    assert res.diagnostics["stop_reason"] == "drift" and res.converged is False
    assert res.diagnostics["episodes_run"] < 500 and res.iterations < res.diagnostics["episodes_run"]
    assert any("drifted" in w for w in res.warnings)
    np.testing.assert_array_equal(res.history["S"][-1], res.S)
    assert res.history["S"].shape[0] == res.iterations
    # the returned episode is the one with the smallest step, before the drift took over
    assert res.history["step"][-1] == res.history["step"].min()
    assert relative_error(res.S, ioc.get_scenario("f16-diagonal").truth()["S"]) <= 1e-6


# ---- robust mode (issue 12) and discrete time (issue 13) ------------------------------------------------------


def _normalised_errors(res, truth):
    """Relative errors of S and R, each cost normalised by the trace of its R."""
    tS, tR = truth["S"] / np.trace(truth["R"]), truth["R"] / np.trace(truth["R"])
    return (relative_error(res.S / np.trace(res.R), tS), relative_error(res.R / np.trace(res.R), tR))


def _certified(res):
    d = res.diagnostics
    return res.converged and d["mode"] == "robust" and d["gain_error"] <= d["gain_tolerance"]


def test_the_default_is_the_robust_mode_and_auto_selects_it(fits, data):
    assert DEFAULTS["alpha"] == "auto"
    assert fits["f16-diagonal"].diagnostics["mode"] == "paper"  # a fixed α is the paper's rule
    # and without an α the robust mode runs (the name said so; it was not checked)
    default = ioc.fit(data["f16-diagonal"], "hippocampal")
    assert default.diagnostics["mode"] == "robust" and default.diagnostics["alpha"] == "auto" and _certified(default)


@pytest.mark.parametrize("name", ["cartpole-textbook", "aircraft-pitch"])
def test_robust_mode_recovers_where_the_paper_step_diverges(name):
    """The paper's regime (utility on the expert only): α = 0.5 from S0 = I, R0 = 0.8 breaks down at once."""
    sc = ioc.get_scenario(name)
    ds, truth = sc.dataset(), sc.truth()
    with pytest.raises(DivergenceError):
        ioc.fit(ds, "hippocampal", alpha=0.5)
    res = ioc.fit(ds, "hippocampal")
    assert _certified(res)
    eS, eR = _normalised_errors(res, truth)
    assert eS <= 1e-5 and eR <= 1e-5
    K, _ = ioc.lqr(sc.system, res.S, res.R)  # the forward oracle: python-control's lqr
    assert ioc.gain_error(K, truth["K"]) <= 1e-5


def test_the_robust_mode_recovers_an_unstable_plant_and_certifies_it(data):
    """cartpole-unstable: from the paper's (S0, R0) Newton finds a fixed point whose PI gain is not K̂."""
    res = ioc.fit(data["cartpole-unstable"], "hippocampal")
    assert _certified(res) and not res.warnings
    eS, eR = _normalised_errors(res, ioc.get_scenario("cartpole-unstable").truth())
    assert eS <= 1e-6 and eR <= 1e-6
    assert len(res.history["S"]) == res.iterations == len(res.history["kind"])  # one entry per episode


def test_no_certified_fixed_point_raises_the_convergence_error(data, monkeypatch):
    """With a gain tolerance no fixed point can meet, the fit is refused: exit code 4, never converged=True."""
    import ioc.methods.hippocampal as hip

    monkeypatch.setattr(hip, "GAIN_TOL_FLOOR", 1e-15)
    monkeypatch.setattr(hip, "GAIN_TOL_FACTOR", 0.0)
    monkeypatch.setattr(hip, "QUAD_TOL_FACTOR", 0.0)
    with pytest.raises(ioc.SolverError) as info:
        ioc.fit(data["f16-diagonal"], "hippocampal")
    msg = str(info.value)
    assert info.value.exit_code == 4 and info.value.status == "not-converged"
    assert "reproduces the expert gain" in msg and "spurious fixed point" in msg


def test_a_fixed_point_that_fails_its_certificate_is_refused_not_returned(data):
    """Forced: a wrong system makes the certificate fail at any fixed point (its system check and implied gain).

    The robust mode refuses (exit 4, status not-certified, the failed figure named); the paper's fixed
    step is not the robust mode: its result is returned, with the certificate failed.
    """
    ds = Dataset(list(data["f16-diagonal"]))
    sc = ioc.get_scenario("f16-diagonal")
    wrong = ioc.LinearSystem(1.5 * sc.system.A, sc.system.B)
    with pytest.raises(ioc.SolverError) as info:
        ioc.fit(ds, "hippocampal", wrong)
    assert info.value.exit_code == 4 and info.value.status == "not-certified"
    assert "certificate" in str(info.value)
    paper = ioc.fit(ds, "hippocampal", wrong, alpha=0.5)
    assert not paper.certificate.passed and not paper.certificate.checks["system"]["passed"]


def test_a_draw_no_cost_explains_is_never_returned_as_certified():
    """random draw (8, 3, 20), expert-only utility: no fixed point's LQR gain reproduces K̂ (oneshot's fails too).

    Whether the search ends at an uncertified fixed point or at none depends on its path: either way a refusal.
    """
    from ioc.data.scenarios import random_scenario

    ds = random_scenario(8, 3, 20, utility="expert", unstable=True).dataset(0)
    # refused either way: its search finds no certified fixed point (exit 4), or, where the noise estimate
    # reads the fast transients of this unstable plant as noise, the rank decision leaves a family open (exit 3)
    with pytest.raises((ioc.SolverError, ioc.NotIdentifiableError)) as info:
        ioc.fit(ds, "hippocampal")
    if isinstance(info.value, ioc.SolverError):
        assert info.value.exit_code == 4 and info.value.status == "not-certified"
        assert "fails its certificate" in str(info.value)
    else:
        assert info.value.exit_code == 3
    # the paper's fixed step is not the robust mode: its result is returned, flagged
    try:
        ref = ioc.fit(ds, "oneshot")
    except ioc.NotIdentifiableError:  # the same rank decision as above
        return
    assert not ref.certificate.passed


def test_gain_tolerance_follows_the_noise_of_the_gain_regression():
    from ioc.data.scaling import Scaling
    from ioc.methods.hippocampal import GAIN_TOL_FLOOR, NOISY_TOL_FACTOR, gain_tolerance
    from ioc.methods.problem import Problem

    sc = ioc.get_scenario("f16-diagonal")
    tols = []
    for noise in (0.0, 0.01):
        ds = sc.dataset(0, noise=noise)
        pr = Problem("hippocampal", ds, None, {"window": None, "gain": None, "gain_estimator": "ls"},
                     Scaling.identity(3, 1))
        tols.append(gain_tolerance(pr))
    (t0, s0), (t1, s1) = tols
    assert t0 == GAIN_TOL_FLOOR and s0 < GAIN_TOL_FLOOR / 10
    assert s1 > 1e-4 and t1 == pytest.approx(NOISY_TOL_FACTOR * s1)


def test_analytic_jacobian_matches_finite_differences_of_the_whole_episode(data):
    """The Jacobian of the episode map (PI included) against forward differences with PI re-run."""
    from ioc.core.linalg import unvech
    from ioc.data.scaling import Scaling
    from ioc.methods.hippocampal import _Episodes, _pack
    from ioc.methods.problem import Problem

    for name in ("f16-nondiagonal-expert-utility", "two-mass-100hz"):
        ds = data[name] if name in data else ioc.get_scenario(name).dataset()
        truth = ioc.get_scenario(name).truth()
        pr = Problem("hippocampal", ds, None, {"window": None, "gain": None, "gain_estimator": "ls"},
                     Scaling.identity(ds.n, ds.m))
        Ru = pr.statistics().utility.total
        prob = _Episodes(pr.reduced_moments(), Ru[:, :-1], -Ru[:, -1], pr.gain(), 1.0, 50, 1e-13, ds.dt is not None)
        S, R = 1.3 * truth["S"] + 0.1 * np.eye(ds.n), 0.8 * truth["R"]
        P, K, ok, H = prob.policy_iteration(S, R, pr.gain())
        J, g = prob.jacobian(S, R, P, K, H, 0.5)
        theta, h, p = _pack(S, R), 1e-6, prob.p
        J_fd = np.zeros_like(J)
        for j in range(theta.size):
            t = theta.copy()
            t[j] += h
            P2, K2, _, H2 = prob.policy_iteration(unvech(t[:p], ds.n), unvech(t[p:], ds.m), K)
            J_fd[:, j] = (prob.episode_map(P2, K2, 0.5, H2) - g) / h
        assert ok and np.linalg.norm(J - J_fd) <= 1e-4 * np.linalg.norm(J_fd)


@pytest.mark.parametrize("digital", [False, True])
def test_analytic_jacobian_matches_central_differences_at_the_converged_gain(digital):
    """Issue 32: the Jacobian taken through the fit's constant factors and the small derivatives of each direction
    is the derivative of the episode map at the converged gain (m = 2, so R has off-diagonal directions)."""
    from ioc.core.linalg import unvech
    from ioc.data.scaling import Scaling
    from ioc.data.scenarios import random_scenario
    from ioc.methods.hippocampal import _Episodes, _pack
    from ioc.methods.problem import Problem

    sc = random_scenario(3, 2, 2, digital=digital)
    ds, truth = sc.dataset(), sc.truth()
    pr = Problem("hippocampal", ds, None, {"window": None, "gain": None, "gain_estimator": "ls"},
                 Scaling.identity(3, 2))
    Ru = pr.statistics().utility.total
    prob = _Episodes(pr.reduced_moments(), Ru[:, :-1], -Ru[:, -1], pr.gain(), 1.0, 200, 1e-14, digital)
    S, R = 1.3 * truth["S"] + 0.1 * np.eye(3), 0.8 * truth["R"] + 0.05
    P, K, ok, H = prob.policy_iteration(S, R, pr.gain())
    J, g = prob.jacobian(S, R, P, K, H, 0.5)
    theta, p = _pack(S, R), prob.p

    def episode(t):  # policy evaluation at the converged gain, the kernel step and the batch least squares
        S_, R_ = unvech(t[:p], 3), unvech(t[p:], 2)
        P_, K_, k = prob.evaluate(K, S_, R_)
        return prob.episode_map(P_, K_, 0.5, R_ + unvech(k[6:], 2) if digital else None)

    h = 1e-5 * np.linalg.norm(theta)
    J_cd = np.column_stack([(episode(theta + h * d) - episode(theta - h * d)) / (2 * h) for d in np.eye(theta.size)])
    assert ok and np.allclose(g, prob.episode_map(P, K, 0.5, H), rtol=1e-12, atol=0)
    assert np.linalg.norm(J - J_cd) <= 1e-6 * np.linalg.norm(J_cd)


def test_an_accepted_start_forms_no_jacobian(data, monkeypatch):
    """Issue 32: the robust mode's start verified by its own episode needs no Newton step, so no Jacobian (dense
    or as products)."""
    from ioc.methods import hippocampal

    calls = []
    for name in ("jacobian", "tangent"):
        f = getattr(hippocampal._Episodes, name)
        monkeypatch.setattr(hippocampal._Episodes, name, lambda self, *a, f=f: calls.append(a) or f(self, *a))
    res = ioc.fit(data["f16-diagonal"], "hippocampal")
    assert res.diagnostics["verified_start"] and res.diagnostics["newton_episodes"] == 0
    assert calls == []


def _robust_state(digital, n=3, m=2, seed=2):
    """A converged PI away from the fixed point on a random draw: ``(prob, S, R, P, K, H, θ)``."""
    from ioc.data.scaling import Scaling
    from ioc.data.scenarios import random_scenario
    from ioc.methods.hippocampal import _Episodes, _pack
    from ioc.methods.problem import Problem

    sc = random_scenario(n, m, seed, digital=digital)
    ds, truth = sc.dataset(), sc.truth()
    pr = Problem("hippocampal", ds, None, {"window": None, "gain": None, "gain_estimator": "ls"},
                 Scaling.identity(n, m))
    Ru = pr.statistics().utility.total
    prob = _Episodes(pr.reduced_moments(), Ru[:, :-1], -Ru[:, -1], pr.gain(), 1.0, 200, 1e-14, digital)
    S, R = 1.3 * truth["S"] + 0.1 * np.eye(n), 0.8 * truth["R"] + 0.05
    P, K, ok, H = prob.policy_iteration(S, R, pr.gain())
    assert ok
    return prob, S, R, P, K, H, _pack(S, R)


@pytest.mark.parametrize("digital", [False, True])
def test_the_jacobian_vector_product_is_the_derivative_of_the_episode_map(digital):
    """Issue 32: the matrix-free product J δθ agrees with Richardson-extrapolated central differences of the
    episode at the converged gain, and, over the unit directions, with the dense Jacobian."""
    from ioc.core.linalg import unvech

    prob, S, R, P, K, H, theta = _robust_state(digital)
    p, n, m = prob.p, prob.n, prob.m
    jvp, g = prob.tangent(S, R, P, K, H, 0.5)

    def episode(t):  # policy evaluation at the converged gain, the kernel step and the batch least squares
        S_, R_ = unvech(t[:p], n), unvech(t[p:], m)
        P_, K_, k = prob.evaluate(K, S_, R_)
        return prob.episode_map(P_, K_, 0.5, R_ + unvech(k[n * m:], m) if digital else None)

    assert np.array_equal(g, prob.episode_map(P, K, 0.5, H))
    h = 3e-4
    for d in np.random.default_rng(0).standard_normal((3, theta.size)):
        d *= np.linalg.norm(theta) / np.linalg.norm(d)
        c1 = (episode(theta + h * d) - episode(theta - h * d)) / (2 * h)
        c2 = (episode(theta + 2 * h * d) - episode(theta - 2 * h * d)) / (4 * h)
        cd = (4 * c1 - c2) / 3  # the h² term cancelled: truncation far below the episode's rounding / h
        assert np.linalg.norm(jvp(d) - cd) <= 5e-8 * np.linalg.norm(cd)
    J = prob.jacobian(S, R, P, K, H, 0.5)[0]
    assert np.linalg.norm(jvp(np.eye(theta.size)) - J) <= 1e-12 * np.linalg.norm(J)


@pytest.mark.parametrize("digital", [False, True])
def test_the_krylov_newton_step_is_the_dense_step_to_its_tolerance(digital, monkeypatch):
    """Issue 32: GMRES on (J - I) d = -F with Jacobian-vector products leaves a residual within its stated
    tolerance, so its step is the dense solve's to that tolerance times the condition number."""
    from ioc.methods import hippocampal

    prob, S, R, P, K, H, theta = _robust_state(digital)
    F = prob.episode_map(P, K, 0.5, H) - theta
    A = prob.jacobian(S, R, P, K, H, 0.5)[0] - np.eye(theta.size)
    d_dense = np.linalg.solve(A, -F)
    steps = {}
    for solver, budget in (("krylov", 1e9), ("dense", 0.0)):  # the cost model's budget: any, or no product
        monkeypatch.setattr(hippocampal._Episodes, "_step_costs", lambda self, b=budget: (b, 0.0, 1.0))
        monkeypatch.setattr(hippocampal, "KRYLOV_MIN_ITERATIONS", 1)
        d, how = prob.newton_step(S, R, P, K, H, 0.5, F)
        assert how["solver"] == solver and (how["products"] > 0) == (solver == "krylov")
        steps[solver] = d
    assert np.linalg.norm(A @ steps["krylov"] + F) <= 10 * hippocampal.KRYLOV_RTOL * np.linalg.norm(F)
    tol = 10 * hippocampal.KRYLOV_RTOL * np.linalg.cond(A)
    assert np.linalg.norm(steps["krylov"] - d_dense) <= tol * np.linalg.norm(d_dense)
    assert np.linalg.norm(steps["dense"] - d_dense) <= 1e-14 * np.linalg.norm(d_dense)


def test_a_krylov_step_at_the_rounding_floor_is_taken(monkeypatch):
    """Issue 32: where ‖J‖ is large (far from a fixed point), rounding the step alone leaves a residual above
    1e-9 ‖F‖; a GMRES step at that floor is the solve's accuracy (its normwise backward error within
    KRYLOV_BACKWARD) and is taken, equal to the dense solve to that backward error times the condition number."""
    from ioc.methods import hippocampal

    prob, S, R, P, K, H, theta = _robust_state(False)
    D = theta.size
    # J of the episode map's kind: small eigenvalues and a large non-normal low-rank part (‖J‖ = 1e9)
    Q = np.linalg.qr(np.cos(np.outer(np.arange(1, D + 1), np.arange(1, D + 1))))[0]
    J = np.diag(np.linspace(-0.3, 0.3, D)) + 1e9 * np.outer(Q[:, 0], Q[:, 1])
    A = J - np.eye(D)
    d_true = Q[:, 2:5] @ np.array([1.0, -2.0, 0.5])
    F = -A @ d_true
    monkeypatch.setattr(hippocampal._Episodes, "tangent", lambda self, *a: (lambda x: J @ x, None))
    monkeypatch.setattr(hippocampal._Episodes, "jacobian", lambda self, *a: (J, None))
    monkeypatch.setattr(hippocampal._Episodes, "_step_costs", lambda self: (1e9, 0.0, 1.0))
    d, how = prob.newton_step(S, R, P, K, H, 0.5, F)
    r = np.linalg.norm(A @ d + F)
    assert r > hippocampal.KRYLOV_CHECK * np.linalg.norm(F)  # the case: above the relative check
    assert how["solver"] == "krylov" and how["products"] > 0
    backward = r / (np.linalg.norm(A, 2) * np.linalg.norm(d) + np.linalg.norm(F))
    assert backward <= hippocampal.KRYLOV_BACKWARD
    d_dense = np.linalg.solve(A, -F)
    tol = 10 * hippocampal.KRYLOV_BACKWARD * np.linalg.cond(A)
    assert np.linalg.norm(d - d_dense) <= tol * np.linalg.norm(d_dense)


def test_policy_evaluation_poses_the_window_least_squares_of_its_blocks():
    """Issue 32: a continuous PI step on the compressed rows (the blocks with Ixx coefficients, P's rows by their
    coefficients) is the least squares of the full window blocks (_pe_blocks), to rounding."""
    from ioc.core.linalg import unvech
    from ioc.methods.hippocampal import _lstsq, _solve_tri

    prob, S, R, P, K, H, theta = _robust_state(False, n=4)
    prob._compressed = True  # (a flop model keeps the full blocks at this size; the path is tested here)
    W, w = prob._pe_blocks(prob.Xpe, K, R, S)
    c = prob.rows_c
    k = _lstsq(W[:c], w[:c])
    P_blocks = unvech(_solve_tri(prob.Rp, w[c:] - W[c:] @ k), prob.n)
    P_, K_, k_ = prob.evaluate(K, S, R)
    assert np.linalg.norm(k_ - k) <= 1e-12 * np.linalg.norm(k)
    assert np.linalg.norm(P_ - P_blocks) <= 1e-12 * np.linalg.norm(P_blocks)
    assert np.array_equal(K_, k_.reshape(prob.m, prob.n))


def test_the_batch_least_squares_reuses_only_its_own_kernel():
    """Issue 32: the batch least squares kept for the Newton step's derivative is returned for the same kernel
    only; another kernel gets its own answer, as a fresh solve gives it."""
    from ioc.methods.hippocampal import _Episodes

    prob, S, R, P, K, H, theta = _robust_state(False)
    prob._compressed = True  # (the kept least squares is the compressed path's)
    Pc, Kc = prob.gradient_kernel(P, K, 0.5)
    first = prob.extract(Pc, Kc, full=True)
    again = prob.extract(Pc.copy(), Kc.copy(), full=True)
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    other = _Episodes(prob.Rf, prob.U, prob.u, prob.Ke, 1.0, 200, 1e-14)
    other._compressed = True
    Pc2 = Pc + 1e-3 * np.eye(prob.n)
    for a, b in zip(prob.extract(Pc2, Kc, full=True), other.extract(Pc2, Kc, full=True)):
        assert np.array_equal(a, b)
    assert not np.array_equal(prob.extract(Pc2, Kc)[0], first[0])


def test_the_robust_fit_is_the_same_with_either_newton_step(monkeypatch):
    """Issue 32: the draw (6, 1, 2104) takes Newton steps; solved matrix-free or by the dense Jacobian, the
    fit converges to the same cost. The two paths' rounding differs (and with the BLAS's thread count), so
    their iteration counts may too (12 against 19 on one thread, 8 against 8 on two): what must agree is
    the answer, to far within its own distance from the true cost (the quadrature's, about 2e-6)."""
    from ioc.data.scenarios import random_scenario
    from ioc.methods import hippocampal

    sc = random_scenario(6, 1, 2104)
    ds = sc.dataset()
    fits = {}
    for solver, budget in (("krylov", 1e9), ("dense", 0.0)):
        monkeypatch.setattr(hippocampal._Episodes, "_step_costs", lambda self, b=budget: (b, 0.0, 1.0))
        monkeypatch.setattr(hippocampal, "KRYLOV_MIN_ITERATIONS", 1)
        fits[solver] = ioc.fit(ds, "hippocampal", certify=False)
    kry, den = fits["krylov"], fits["dense"]
    assert kry.diagnostics["newton"]["steps"]["krylov_steps"] > 0 == kry.diagnostics["newton"]["steps"]["dense_steps"]
    assert den.diagnostics["newton"]["steps"]["krylov_steps"] == 0 < den.diagnostics["newton"]["steps"]["dense_steps"]
    assert kry.converged and den.converged
    truth = sc.truth()
    for key in ("S", "R"):
        off = min(relative_error(getattr(f, key), truth[key]) for f in (kry, den))
        assert relative_error(getattr(kry, key), getattr(den, key)) <= 1e-3 * max(off, 1e-12), key


@pytest.mark.parametrize("name", ["dc-servo-200hz", "dc-servo-200hz-expert-utility", "two-mass-100hz"])
def test_discrete_time_recovers_the_cost_exactly(name):
    """Issue 13: the Q-function PI on the per-sample Bellman equation; python-control's dlqr as the oracle."""
    import control

    sc = ioc.get_scenario(name)
    res = ioc.fit(sc.dataset(), "hippocampal")
    assert _certified(res)
    truth = sc.truth()
    eS, eR = _normalised_errors(res, truth)
    assert eS <= 1e-9 and eR <= 1e-9
    K, _, _ = control.dlqr(sc.system.A, sc.system.B, truth["S"], truth["R"])
    assert ioc.gain_error(res.K, K) <= 1e-9


def test_discrete_paper_step_is_the_h_uu_kernel_rule():
    """At the true cost the discrete episode is a fixed point: PI gives dlqr's (P, K), the batch LS (S, R)."""
    from ioc.data.scaling import Scaling
    from ioc.methods.hippocampal import _Episodes
    from ioc.methods.problem import Problem

    sc = ioc.get_scenario("two-mass-100hz")
    ds, truth = sc.dataset(), sc.truth()
    pr = Problem("hippocampal", ds, None, {"window": None, "gain": None, "gain_estimator": "ls"},
                 Scaling.identity(ds.n, ds.m))
    Ru = pr.statistics().utility.total
    prob = _Episodes(pr.reduced_moments(), Ru[:, :-1], -Ru[:, -1], pr.gain(), 1.0, 50, 1e-13, True)
    P, K, ok, Huu = prob.policy_iteration(truth["S"], truth["R"], pr.gain())
    assert ok and relative_error(P, truth["P"]) <= 1e-10 and relative_error(K, truth["K"]) <= 1e-10
    np.testing.assert_allclose(Huu, truth["R"] + sc.system.B.T @ truth["P"] @ sc.system.B, rtol=1e-9)
    S, R = prob.extract(*prob.gradient_kernel(P, K, 0.5, Huu))
    assert relative_error(S, truth["S"]) <= 1e-10 and relative_error(R, truth["R"]) <= 1e-10


def test_policy_iteration_converges_at_the_true_cost_on_noisy_data():
    """1 % noise: PI from K̂ at a reasonable cost converges (to the data's fixed point of the PI map)."""
    from ioc.data.scaling import Scaling
    from ioc.methods.hippocampal import _Episodes
    from ioc.methods.problem import Problem

    sc = ioc.get_scenario("f16-diagonal")
    ds, truth = sc.dataset(0, noise=0.01), sc.truth()
    pr = Problem("hippocampal", ds, None, {"window": None, "gain": None, "gain_estimator": "ls"},
                 Scaling.identity(3, 1))
    Ru = pr.statistics().utility.total
    prob = _Episodes(pr.reduced_moments(), Ru[:, :-1], -Ru[:, -1], pr.gain(), 1.0, 50, 1e-12)
    P, K, ok, _ = prob.policy_iteration(truth["S"], truth["R"], pr.gain())
    assert ok and np.linalg.eigvalsh(P).min() > 0


def test_the_robust_mode_recovers_a_draw_whose_fixed_point_moves_with_alpha():
    """Property-test draw (6, 1, 2104): the α = 0.5 fixed point reached from the paper's start was 1.8e-5 from the
    truth (a bias proportional to α from the windows' quadrature error); the default's answer is within 1e-5."""
    from ioc.data.scenarios import random_scenario

    sc = random_scenario(6, 1, 2104)
    ds, truth = sc.dataset(), sc.truth()
    res = ioc.fit(ds, "hippocampal")
    assert _certified(res)
    assert relative_error(res.S, truth["S"]) <= 1e-5 and relative_error(res.R, truth["R"]) <= 1e-5
    K, _ = ioc.lqr(sc.system, res.S, res.R)
    assert ioc.gain_error(K, truth["K"]) <= 1e-5


# ---- noisy data: the errors-in-variables policy evaluation (issue 28, item 4; docs/design.md §3.1, *Noise*) ----

def _noisy_problem(name, seed, noise):
    from ioc.data.scaling import Scaling
    from ioc.methods.problem import Problem

    ds = ioc.get_scenario(name).dataset(seed, noise=noise)
    return Problem("hippocampal", ds, None, {"window": None, "gain": None, "gain_estimator": "ls"},
                   Scaling.identity(ds.n, ds.m))


def test_the_compensated_factor_carries_the_window_gram_less_its_noise():
    from scipy.linalg import solve_triangular

    from ioc.methods.hippocampal import compensated_factor

    st = _noisy_problem("f16-nondiagonal", 0, 0.01).statistics()
    Rf, Rn = st.windows.total, st.windows_noise
    Rc = compensated_factor(Rf, Rn)
    T = solve_triangular(Rf, Rn.T, trans="T").T
    lam, V = np.linalg.eigh(T.T @ T)
    expected = Rf.T @ (V * np.clip(1 - lam, 0, None)) @ V.T @ Rf
    np.testing.assert_allclose(Rc.T @ Rc, expected, atol=1e-10 * np.abs(expected).max())
    assert (lam > 1).any()  # the noise fills some directions completely (the window equations' null space)
    assert compensated_factor(Rf, np.zeros_like(Rn)) is Rf


def test_compensated_policy_evaluation_removes_most_of_the_noise_bias():
    """1 % noise on the F-16 data: PI at the true cost by plain least squares on the windows is off by a
    third or more (attenuation of an errors-in-variables regression); compensated, by a fraction of that."""
    from ioc.equations.bellman import implied_gain_from_data
    from ioc.methods.hippocampal import pe_factor

    sc = ioc.get_scenario("f16-nondiagonal")
    truth = sc.truth()
    plain, comp = [], []
    for seed in range(3):
        pr = _noisy_problem("f16-nondiagonal", seed, 0.01)
        st = pr.statistics()
        for out, Rf in ((plain, st.windows.total), (comp, pe_factor(pr))):
            out.append(ioc.gain_error(implied_gain_from_data(Rf, pr.gain(), truth["S"], truth["R"], False),
                                      truth["K"]))
    assert np.mean(plain) > 0.3 and np.mean(comp) < 0.5 * np.mean(plain)


def test_noise_free_data_are_not_compensated():
    from ioc.methods.hippocampal import is_noisy, pe_factor

    pr = _noisy_problem("f16-diagonal", 0, 0.0)
    assert not is_noisy(pr) and pe_factor(pr) is pr.statistics().windows.total


@pytest.mark.parametrize(("name", "seed"), [("f16-diagonal", 0), ("f16-nondiagonal", 1), ("two-mass-100hz", 0)])
def test_noisy_data_are_answered_with_the_data_least_squares(name, seed):
    """1 % noise: the start (the batch LS at K = K̂, oneshot's least squares) is a fixed point within what the
    noise explains, so it is the answer (refused before: its PI gain was 30–60 % off K̂ from the EIV bias)."""
    sc = ioc.get_scenario(name)
    ds = sc.dataset(seed, noise=0.01)
    res = ioc.fit(ds, "hippocampal")
    ref = ioc.fit(ds, "oneshot")
    d = res.diagnostics
    assert d["noise_compensated"] and d["verified_start"] and d["newton_episodes"] == 0
    assert relative_error(res.S, ref.S) <= 1e-8 and relative_error(res.R, ref.R) <= 1e-8


def test_a_noisy_non_optimal_expert_is_never_returned_certified():
    """A gain K (1 + 0.3 N(0, 1)) at 1 % noise: flagged or refused, never a confident answer."""
    rng = np.random.default_rng(3)
    sc = ioc.get_scenario("f16-nondiagonal")
    bad = sc.truth()["K"] * (1 + 0.3 * rng.standard_normal(sc.truth()["K"].shape))
    from ioc.data.simulate import add_noise, simulate_trajectory

    trajs = [add_noise(simulate_trajectory(sc.system, sc.cost, s.x0, np.arange(0, s.duration + s.dt / 2, s.dt),
                                           s.probe, name=s.name, gain=bad), 0.01, rng) for s in sc.specs]
    try:
        res = ioc.fit(Dataset(trajs, sc.system), "hippocampal")
    except ioc.SolverError:
        return
    assert not res.success


def test_discrete_policy_iteration_on_window_moments_runs_more_than_one_step():
    """implied_gain_from_data in discrete time: the gain of each step is not the Gram of the next (a name clash)."""
    from ioc.equations.bellman import implied_gain_from_data

    sc = ioc.get_scenario("two-mass-100hz")
    pr = _noisy_problem("two-mass-100hz", 0, 0.0)
    truth = sc.truth()
    K = implied_gain_from_data(pr.statistics().windows.total, 0.9 * truth["K"], truth["S"], truth["R"], True)
    assert relative_error(K, truth["K"]) <= 1e-9


@pytest.mark.parametrize("seed", [0, 3, 4])
def test_a_noisy_least_squares_outside_the_cones_is_solved_on_them(seed):
    """Paper-regime draw (4, 2, 30) at 1 % noise, the first three noise seeds whose batch LS at K = K̂ has an
    indefinite S (seeds 1, 2 are refused for their precision): the least squares constrained to S ⪰ 0, R ≻ 0
    is a converged solve, inside the cones, and its certificate fails or its error is within 3x its stated
    precision (its eigenvalue-floored projection was returned unconverged, 0.38-0.42 off at a stated 8-22 %)."""
    from ioc.data.scenarios import random_scenario

    sc = random_scenario(4, 2, 30, utility="expert", unstable=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = ioc.fit(sc.dataset(seed, noise=0.01), "hippocampal", seed=seed)
    d = res.diagnostics
    assert d["start_outside_cones"] > 1e-6 and d["start_constrained"]
    assert res.converged
    assert np.linalg.eigvalsh(res.S).min() >= -1e-9 * np.abs(res.S).max() and np.linalg.eigvalsh(res.R).min() > 0
    error = relative_error(res.S, sc.truth()["S"])
    assert not res.certificate.passed or error <= 3 * res.certificate.precision["S"]


def test_the_cone_least_squares_solves_its_problem():
    """cone_lstsq: inside the cones it is the least squares; outside, a feasible point no worse than the
    eigenvalue-floored projection of the least squares and optimal (no feasible direction lowers it)."""
    from ioc.core.linalg import eig_floor, unvech, vech
    from ioc.methods.cone import cone_lstsq

    rng = np.random.default_rng(1)
    M = rng.standard_normal((30, 9))  # θ = [free (3), vech S (3), vech R (3)], 2x2 blocks
    blocks = [(3, 2, 0.0), (6, 2, 1e-8)]
    inside = np.concatenate([rng.standard_normal(3), vech(np.diag([1.0, 2.0])), vech(np.diag([1.0, 0.5]))])
    theta, _ = cone_lstsq(M, M @ inside, blocks)
    assert np.allclose(theta, inside, atol=1e-6)
    outside = inside.copy()
    outside[3:6] = vech(np.array([[1.0, 0.0], [0.0, -2.0]]))
    b = M @ outside + 0.1 * rng.standard_normal(30)
    theta, _ = cone_lstsq(M, b, blocks)
    S, R = unvech(theta[3:6], 2), unvech(theta[6:9], 2)
    assert np.linalg.eigvalsh(S).min() >= -1e-9 and np.linalg.eigvalsh(R).min() > 0

    def f(t):
        return float(np.sum((M @ t - b) ** 2))

    free = np.linalg.lstsq(M, b, rcond=None)[0]
    proj = free.copy()
    proj[3:6] = vech(eig_floor(unvech(free[3:6], 2))[0])
    proj[6:9] = vech(eig_floor(unvech(free[6:9], 2), 1e-8)[0])
    assert f(theta) <= f(proj) + 1e-9
    for _ in range(20):  # feasible trial points along random directions: none is better beyond rounding
        trial = theta + 1e-3 * rng.standard_normal(9)
        trial[3:6] = vech(eig_floor(unvech(trial[3:6], 2))[0])
        trial[6:9] = vech(eig_floor(unvech(trial[6:9], 2), 1e-8)[0])
        assert f(trial) >= f(theta) - 1e-7 * max(f(theta), 1.0)


def test_a_probe_at_the_quadratures_resolution_is_fitted_however_long_the_record():
    """Noise-free data probed from rest (n = 6, m = 2; eight sinusoids up to 12 rad/s at 100 Hz): the window
    quadrature moves the start's PI gain by about 2e-5 whatever the record's length, above the fixed floor of
    1e-5, while the noise spread shrinks with the length; 10^5 and 10^6 samples of such data were refused
    (exit 4) where oneshot fits them (issue 32). The tolerance allows for the quadrature, and the answer is
    as close to the true cost as that quadrature allows."""
    from ioc.data.simulate import SinusoidProbe, TrajectorySpec, simulate_dataset

    rng = np.random.default_rng(6)
    n, m = 6, 2
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    A -= (np.linalg.eigvals(A).real.max() + 0.5) * np.eye(n)
    B = rng.standard_normal((n, m))
    L, G = rng.standard_normal((n, n)), rng.standard_normal((m, m))
    cost = ioc.QuadraticCost(L @ L.T / n + 0.1 * np.eye(n), G @ G.T / m + 0.5 * np.eye(m))
    spec = TrajectorySpec((0.0,) * n, 49.99, 0.01, SinusoidProbe(np.geomspace(0.3, 12.0, 8), 0.5, seed=0))
    ds = simulate_dataset(ioc.LinearSystem(A, B), cost, (spec,), "all", seed=0)
    res = ioc.fit(ds, "hippocampal")
    assert _certified(res) and res.diagnostics["gain_error"] > 1e-5  # beyond the old fixed tolerance
    assert ioc.fit(ds, "oneshot").converged
    eS, eR = _normalised_errors(res, {"S": cost.S, "R": cost.R})
    assert max(eS, eR) < 1e-3


def test_policy_iteration_still_contracting_at_its_budget_is_converged_to_its_tail():
    """Noisy windows make PI contract linearly; a budget spent while the geometric tail is below the 1e-8
    floor is converged (it refused a short noisy record on one seed in eight), and is the fixed point."""
    from ioc.data.scaling import Scaling
    from ioc.methods.hippocampal import _Episodes
    from ioc.methods.problem import Problem

    sc = ioc.get_scenario("f16-diagonal")
    ds, truth = sc.dataset(noise=0.01), sc.truth()
    pr = Problem("hippocampal", ds, None, {"window": None, "gain": None, "gain_estimator": "ls"},
                 Scaling.identity(ds.n, ds.m))
    Ru = pr.statistics().utility.total

    def pi(budget):
        prob = _Episodes(pr.reduced_moments(), Ru[:, :-1], -Ru[:, -1], pr.gain(), 1.0, budget, 1e-13, False)
        return prob.policy_iteration(truth["S"], truth["R"], pr.gain())

    P, K, ok, _ = pi(400)
    assert ok
    budgets = [b for b in range(8, 60) if pi(b)[2]]
    assert budgets and budgets[0] < 30  # accepted well before the plain test's 1e-13 (at 36-38 here)
    _, K_b, _, _ = pi(budgets[0])
    assert np.linalg.norm(K_b - K) <= 1e-7 * np.linalg.norm(K)
    assert not pi(3)[2]  # far from the fixed point: not converged
