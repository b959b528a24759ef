"""Trajectory fit (docs/design.md §3.4): CasADi/IPOPT fit of inputs, states and utility.

Every expected value comes from the scenario's hidden cost and python-control's ``lqr`` (the
forward oracle); nothing is hard-coded.
"""

import dataclasses
import json

import numpy as np
import pytest
from conftest import assert_one_error_line, run_cli

import ioc
from ioc.core.linalg import relative_error
from ioc.core.riccati import gain_error, lqr
from ioc.data.scenarios import random_scenario
from ioc.data.simulate import simulate_dataset
from ioc.errors import InputError, NotIdentifiableError, SolverError
from ioc.methods.trajectory import gain_family_dimension
from ioc.methods.trajectory import nlp as trajectory_nlp
from ioc.methods.trajectory.nlp import ACCEPTED

pytest.importorskip("casadi")

TOL = 1e-6


@pytest.fixture(scope="module")
def data():
    cache = {}

    def get(name, noise=0.0):
        if (name, noise) not in cache:
            sc = ioc.get_scenario(name)
            cache[name, noise] = (sc, sc.dataset(noise=noise), sc.truth())
        return cache[name, noise]

    return get


def _errors(res, truth):
    return (relative_error(res.S, truth["S"]), relative_error(res.R, truth["R"]),
            relative_error(res.K, truth["K"]))


@pytest.mark.parametrize("name,objective", [
    ("f16-diagonal", "input"), ("f16-diagonal", "state"), ("f16-diagonal", "both"),
    ("f16-nondiagonal", "input"), ("f16-nondiagonal", "state"), ("f16-nondiagonal", "both"),
    ("two-mass-mimo", "input"), ("two-mass-mimo", "state"),
])
def test_noise_free_recovery(data, name, objective):
    sc, ds, truth = data(name)
    res = ioc.fit(ds, "trajectory", sc.system, objective=objective, warm_start=None)
    eS, eR, eK = _errors(res, truth)
    assert eS <= TOL and eR <= TOL and eK <= TOL, (eS, eR, eK)
    d = res.diagnostics
    assert d["return_status"] in ACCEPTED and res.converged  # which of the two is IPOPT's path, not the property
    expected_terms = {"input": {"input"}, "state": {"state"}, "both": {"input", "state"}}[objective] | {"utility"}
    assert set(d["objective_terms"]) == expected_terms
    # noise-free: every term is fitted to (quadrature) rounding level
    assert all(v < 1e-12 for v in d["objective_terms"].values()), d["objective_terms"]
    assert d["care_residual"] < 1e-8 and d["gain_consistency"] < 1e-8
    assert res.iterations >= d["iter_count"] >= 1 and d["solve_seconds"] > 0


def test_result_gain_is_the_lqr_resolve_and_matches_the_expert(data):
    sc, ds, truth = data("f16-nondiagonal")
    res = ioc.fit(ds, "trajectory", sc.system, objective="both", warm_start=None)
    K, P = lqr(sc.system, res.S, res.R)
    np.testing.assert_allclose(res.K, K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.P, P, rtol=0, atol=1e-10)
    assert gain_error(K, truth["K"]) <= TOL
    assert np.linalg.eigvals(sc.system.A - sc.system.B @ res.K).real.max() < 0
    assert set(res.to_dict()) >= {"method", "S", "R", "P", "K", "converged", "iterations", "seconds", "diagnostics"}


@pytest.mark.parametrize("name", ["f16-diagonal", "f16-nondiagonal"])
@pytest.mark.parametrize("objective", ["input", "both"])
def test_poor_start_without_warm_start_still_converges(data, name, objective):
    sc, ds, truth = data(name)
    res = ioc.fit(ds, "trajectory", sc.system, objective=objective, warm_start=None, S0=1.0, R0=10.0)
    assert res.diagnostics["warm_start"].startswith("S0/R0")
    assert max(_errors(res, truth)) <= TOL


def test_state_objective_from_poor_start_goes_through_the_input_presolve(data):
    """Alone, the output error from (I, 10) has local minima (docs/trajectory.md: on
    f16-diagonal it stalls at a relative error of 0.6 in S); the default presolve avoids them."""
    sc, ds, truth = data("f16-diagonal")
    res = ioc.fit(ds, "trajectory", sc.system, objective="state", warm_start=None, S0=1.0, R0=10.0)
    assert max(_errors(res, truth)) <= TOL
    assert res.diagnostics["presolve"].startswith("input fit")


def test_convex_warm_start_is_used_and_reported(data):
    sc, ds, truth = data("f16-nondiagonal")
    res = ioc.fit(ds, "trajectory", sc.system, objective="input")
    assert res.diagnostics["warm_start"] == "convex (sdp)"
    assert max(_errors(res, truth)) <= TOL


def test_noisy_data_estimate_is_close_and_terms_are_reported(data):
    sc, ds, truth = data("f16-nondiagonal", 0.01)
    res = ioc.fit(ds, "trajectory", sc.system, objective="input")
    eS, eR, eK = _errors(res, truth)
    assert eS < 0.05 and eR < 0.05 and eK < 0.05, (eS, eR, eK)
    assert res.diagnostics["objective_terms"]["input"] > 0


def test_without_utility_only_the_gain_is_determined(data):
    sc, _, truth = data("f16-nondiagonal")
    ds = simulate_dataset(sc.system, sc.cost, sc.specs, "none")
    assert gain_family_dimension(sc.system, truth["K"]) == 3  # (n-m)(n-m+1)/2 + m - 1 for n=3, m=1
    with pytest.raises(NotIdentifiableError) as exc:
        ioc.fit(ds, "trajectory", sc.system, objective="input")
    assert exc.value.dimension == 3 and "3-dimensional" in str(exc.value)
    res = ioc.fit(ds, "trajectory", sc.system, objective="input", normalize="trace", R0=2.0)
    assert res.warnings and "3-dimensional" in res.warnings[0]
    assert np.trace(res.R) == pytest.approx(2.0, rel=1e-9)          # the scale is fixed by tr(R0)
    assert gain_error(res.K, truth["K"]) <= TOL                     # the member reproduces the expert
    fixed = ioc.fit(ds, "trajectory", sc.system, objective="input", R_fixed=3.0)
    np.testing.assert_array_equal(fixed.R, [[3.0]])
    assert gain_error(fixed.K, truth["K"]) <= TOL


@pytest.mark.parametrize("n,m,seed", [(2, 1, 1), (3, 1, 3), (3, 2, 5)])
def test_singular_state_weight_is_recovered_exactly_by_the_polish(n, m, seed):
    """Odd seeds of random_scenario have a rank-deficient S: the optimum sits on the boundary of
    the PSD cone, where S = L L' is degenerate and IPOPT alone stalls at ~1e-5..1e-4 in S; the
    fit solves in a parametrisation regular there (free S, first or as the polish, or the rank-r face)."""
    sc = random_scenario(n, m, seed=seed)
    ds, truth = sc.dataset(), sc.truth()
    assert np.linalg.eigvalsh(truth["S"]).min() < 1e-12 * np.abs(truth["S"]).max()
    res = ioc.fit(ds, "trajectory", sc.system)
    eS, eR, eK = _errors(res, truth)
    assert eS <= 1e-9 and eR <= 1e-9 and eK <= 1e-9, (eS, eR, eK)
    assert np.linalg.eigvalsh(res.S).min() >= -1e-12 * np.abs(res.S).max()
    d = res.diagnostics
    assert d["S_parametrisation"] in ("free", "face"), d["polish"]
    assert res.iterations == d["iter_count"] + d["polish_iterations"] + d["presolve_iterations"]
    # without the polish, from S0 = I (from the exact convex start a stalled L L' solve gives way to that start)
    off = ioc.fit(ds, "trajectory", sc.system, polish=False, warm_start=None)
    assert off.diagnostics["polish"] == "off" and off.diagnostics["S_parametrisation"] == "chol"
    # the polish is kept only if it fits the data at least as well as the L L' solution
    assert sum(d["objective_terms"].values()) <= sum(off.diagnostics["objective_terms"].values())


def test_polish_does_not_change_noisy_estimates():
    sc = random_scenario(3, 1, seed=3)
    ds, truth = sc.dataset(noise=0.01), sc.truth()
    on, off = ioc.fit(ds, "trajectory", sc.system, polish=True), ioc.fit(ds, "trajectory", sc.system, polish=False)
    assert on.diagnostics["polish_iterations"] >= 1
    assert sum(on.diagnostics["objective_terms"].values()) <= sum(off.diagnostics["objective_terms"].values())
    # the two are the same optimum (up to IPOPT's slow approach of the boundary), far inside the noise
    assert relative_error(on.S, off.S) < 1e-2 * relative_error(off.S, truth["S"])
    assert np.linalg.eigvalsh(on.S).min() >= -1e-12 * np.abs(on.S).max()


def _main_solve_altered(monkeypatch, *, ipopt=None, status=None, kind="chol", state_only=False):
    """Make the main (S = L L') solve loose (``ipopt`` options) or report ``status``: the branch, forced.

    ``kind="free"``: the solve with S free from the start instead (its first one only; with ``state_only``,
    the first of the fit with the state term, not of its input presolve).
    """
    solve, seen = trajectory_nlp.ipopt_solve, []

    def altered(setup, S_param, *args, **kwargs):
        if S_param.kind != kind or (kind == "free" and seen) or (state_only and "state" not in setup.terms):
            return solve(setup, S_param, *args, **kwargs)
        if ipopt:
            setup = dataclasses.replace(setup, ipopt={**setup.ipopt, **ipopt})
        out = solve(setup, S_param, *args, **kwargs)
        out = dataclasses.replace(out, status=status) if status else out
        seen.append(out)
        return out

    monkeypatch.setattr(trajectory_nlp, "ipopt_solve", altered)
    return seen


def test_polish_also_tightens_an_interior_optimum_ipopt_left_loose(monkeypatch):
    """random_scenario(3, 1, 22) has a PD S (λmin/λmax = 0.03). The main solve is stopped loose on purpose
    (IPOPT tol 1e-3): the polish in the free parametrisation (S is interior) must take it to the optimum."""
    sc = random_scenario(3, 1, seed=22)
    truth = sc.truth()
    seen = _main_solve_altered(monkeypatch, ipopt={"tol": 1e-3, "acceptable_tol": 1e-2, "acceptable_iter": 1})
    res = ioc.fit(sc.dataset(), "trajectory", sc.system, polish=True)  # L L', then the polish ("auto": S free first)
    assert seen and res.diagnostics["polish_iterations"] >= 1
    assert max(_errors(res, truth)) <= 1e-6
    assert res.diagnostics["S_parametrisation"] == "free"


def test_main_solve_stopped_by_max_iter_is_rescued_by_the_polish(monkeypatch):
    """Forced: the main solve reports Maximum_Iterations_Exceeded (on random_scenario(3, 2, 15), a singular S,
    it does on some machines); the polish from there converges, and diagnostics name the main solve's status
    (a note on how the solve went, not a warning: the answer means what it would have)."""
    sc = random_scenario(3, 2, seed=15)
    _main_solve_altered(monkeypatch, status="Maximum_Iterations_Exceeded")
    res = ioc.fit(sc.dataset(), "trajectory", sc.system)
    assert res.converged and max(_errors(res, sc.truth())) <= 1e-6
    assert any("Maximum_Iterations_Exceeded" in note for note in res.diagnostics["solver_notes"])
    assert not any("Maximum_Iterations_Exceeded" in w for w in res.warnings), res.warnings
    assert res.diagnostics["S_parametrisation"] in ("free", "face")


def test_a_failed_main_solve_without_the_polish_is_a_solver_error(monkeypatch, data):
    sc, ds, _ = data("f16-diagonal")
    _main_solve_altered(monkeypatch, status="Maximum_Iterations_Exceeded")
    with pytest.raises(SolverError) as exc:  # from S0 = I: no convex start to return instead
        ioc.fit(ds, "trajectory", sc.system, polish=False, warm_start=None)
    assert exc.value.status == "Maximum_Iterations_Exceeded"


def test_with_the_state_term_the_polish_runs_only_when_needed(data, monkeypatch):
    """polish="auto" with the state term: no re-solve when the main solve succeeded with S well inside the cone,
    a re-solve when it stopped at IPOPT's acceptable level (all forced: which one IPOPT ends with is its path).
    The main solve is the one with S free from the start or, where that fails, S = L L'."""
    sc, ds, truth = data("f16-diagonal")
    assert np.linalg.eigvalsh(truth["S"]).min() > 1e-2 * np.linalg.eigvalsh(truth["S"]).max()
    for kind in ("free", "chol"):
        for status, resolved in (("Solve_Succeeded", False), ("Solved_To_Acceptable_Level", True)):
            monkeypatch.undo()
            if kind == "chol":  # the free start fails: S = L L' is the main solve
                _main_solve_altered(monkeypatch, status="Maximum_Iterations_Exceeded", kind="free", state_only=True)
            _main_solve_altered(monkeypatch, status=status, kind=kind, state_only=True)
            res = ioc.fit(ds, "trajectory", sc.system, objective="state")
            d = res.diagnostics
            assert (d["polish_solves"] >= 1) == resolved, (kind, status, d["polish"])
            assert resolved or d["S_parametrisation"] == kind, (kind, status, d["polish"])
            assert max(_errors(res, truth)) <= TOL
            assert res.iterations == d["iter_count"] + d["polish_iterations"] + d["presolve_iterations"]


def test_gauss_newton_hessian_reaches_the_exact_hessian_optimum_on_noisy_data(data):
    """The Gauss-Newton Hessian of the output error only changes IPOPT's steps, not the KKT point."""
    sc, ds, truth = data("f16-nondiagonal", 0.01)
    gn = ioc.fit(ds, "trajectory", sc.system, objective="state")
    exact = ioc.fit(ds, "trajectory", sc.system, objective="state", hessian="exact")
    assert gn.diagnostics["return_status"] in ACCEPTED and exact.diagnostics["return_status"] in ACCEPTED
    assert relative_error(gn.S, exact.S) < 1e-8 and relative_error(gn.R, exact.R) < 1e-8
    assert gain_error(gn.K, exact.K) < 1e-8
    assert relative_error(gn.S, truth["S"]) < 0.1  # and it is an estimate of the truth


def test_forced_ipopt_failure_raises_solver_error_with_status(data):
    sc, ds, _ = data("f16-nondiagonal", 0.01)
    with pytest.raises(SolverError) as exc:  # IPOPT's own limit; max_iter= is a budget (converged: false, issue 35)
        ioc.fit(ds, "trajectory", sc.system, objective="input", warm_start=None,
                ipopt_options={"max_iter": 1}, tol=1e-14)
    assert exc.value.status == "Maximum_Iterations_Exceeded"
    assert "Maximum_Iterations_Exceeded" in str(exc.value)


def test_ipopt_options_pass_through(data):
    sc, ds, _ = data("f16-diagonal")
    with pytest.raises(SolverError, match="Maximum_Iterations_Exceeded"):
        ioc.fit(ds, "trajectory", sc.system, objective="input", warm_start=None,
                ipopt_options={"max_iter": 1, "tol": 1e-14})


def test_multiple_trajectories_with_different_sampling(data):
    sc, ds, truth = data("f16-diagonal")
    coarse = [ioc.Trajectory(tr.t[::2], tr.X[::2], tr.U[::2], None if tr.V is None else tr.V[::2],
                             None if tr.xi is None else tr.xi[::2], name=tr.name + "-coarse") for tr in ds]
    both = ioc.Dataset.of(list(ds) + coarse, sc.system)
    res = ioc.fit(both, "trajectory", objective="state", warm_start=None)  # system taken from the dataset
    assert len(both) == 4 and res.diagnostics["shooting_segments"] > 0
    assert max(_errors(res, truth)) <= TOL


@pytest.mark.parametrize("kwargs,match", [
    ({"objective": "outputs"}, "objective"),
    ({"weights": {"input": -1.0}}, "weights"),
    ({"weights": {"input": 0.0, "state": 0.0, "utility": 0.0}}, "switched off"),
    ({"normalize": "l1"}, "normalize"),
    ({"R_fixed": -1.0}, "positive definite"),
    ({"warm_start": "random"}, "warm_start"),
    ({"polish": "always"}, "polish"),
    ({"hessian": "bfgs"}, "hessian"),
])
def test_invalid_options_are_input_errors(data, kwargs, match):
    sc, ds, _ = data("f16-diagonal")
    with pytest.raises(InputError, match=match):
        ioc.fit(ds, "trajectory", sc.system, **kwargs)


def test_needs_the_system(data):
    _, ds, _ = data("f16-diagonal")
    with pytest.raises(InputError, match="system"):
        ioc.fit(ioc.Dataset(ds.trajectories), "trajectory")


@pytest.fixture(scope="module")
def csv_files(tmp_path_factory):
    from ioc.io import write_csv, write_system

    d = tmp_path_factory.mktemp("traj")
    sc = ioc.get_scenario("f16-nondiagonal")
    write_csv(sc.dataset(), d / "clean.csv")
    write_csv(sc.dataset(noise=0.01), d / "noisy.csv")
    write_system(sc.system, d / "sys.json")
    return d, sc.truth()


def test_cli_fit_writes_result_json(csv_files, capsys):
    d, truth = csv_files
    code, out, err = run_cli(capsys, "fit", d / "clean.csv", "--method", "trajectory", "--system", d / "sys.json",
                             "--objective", "input", "--json", d / "out.json", "--quiet")
    assert code == 0, err
    assert "ioc fit: trajectory" in out and "S[0,0]" in out
    res = json.loads((d / "out.json").read_text())
    assert res["method"] == "trajectory" and res["converged"] is True
    assert relative_error(res["S"], truth["S"]) <= TOL and relative_error(res["R"], truth["R"]) <= TOL
    assert res["diagnostics"]["return_status"] in ACCEPTED
    assert set(res["diagnostics"]["objective_terms"]) == {"input", "utility"}


def test_cli_without_system_exits_2(csv_files, capsys):
    d, _ = csv_files
    code, out, err = run_cli(capsys, "fit", d / "clean.csv", "--method", "trajectory")
    assert code == 2
    assert_one_error_line(err)
    assert "system" in err


def test_cli_spent_iteration_budget_exits_0_not_converged(csv_files, capsys):
    # --max-iter is the method's budget: spending it is converged: false, exit 0 (docs/design.md §5; issue 35)
    d, _ = csv_files
    out_json = d / "budget.json"
    code, out, err = run_cli(capsys, "fit", d / "noisy.csv", "--method", "trajectory", "--system", d / "sys.json",
                             "--objective", "input", "--max-iter", "1", "--tol", "1e-14", "--json", out_json)
    assert code == 0, err
    result = json.loads(out_json.read_text())
    assert result["converged"] is False and result["status"] == "not-converged"
    assert any("budget" in w for w in result["warnings"])


def test_ctrl_c_during_the_solve_is_raised_when_it_returns():
    # CasADi turns Ctrl-C inside IPOPT into a failed solve ("NonIpopt_Exception_Thrown"), which
    # lost the interrupt; the solve's handler notes it and raises it once IPOPT returns.
    import os
    import signal

    from ioc.methods.trajectory.nlp import _interrupts_kept

    before = signal.getsignal(signal.SIGINT)
    done = []
    with pytest.raises(KeyboardInterrupt):
        with _interrupts_kept():
            os.kill(os.getpid(), signal.SIGINT)  # delivered while "IPOPT runs": only noted
            done.append("the solve went on to its end")
    assert done
    assert signal.getsignal(signal.SIGINT) is before


# ---- the certificate's floor, solver notes, and the convex start where the fit cannot improve on it (issue 34) ----

def _accuracy_stats(inf_pr, inf_du):
    return {"iterations": {"inf_pr": [1.0, inf_pr], "inf_du": [1.0, inf_du]}}


def test_stopping_accuracy_is_what_the_fit_accepts_whichever_status_ipopt_ends_with():
    opts = dict(trajectory_nlp.DEFAULT_IPOPT_OPTIONS)
    stats = _accuracy_stats(1e-15, 1e-14)
    done = trajectory_nlp.stopping_accuracy(stats, "Solve_Succeeded", opts)
    acceptable = trajectory_nlp.stopping_accuracy(stats, "Solved_To_Acceptable_Level", opts)
    assert done == acceptable >= opts["acceptable_tol"] >= opts["tol"]  # IPOPT's path is no property of the point
    loose = trajectory_nlp.stopping_accuracy(stats, "Solve_Succeeded", {**opts, "tol": 1e-3})
    assert loose >= 1e-3  # a tolerance asked for counts as it is
    assert trajectory_nlp.stopping_accuracy(_accuracy_stats(1e-2, 1e-15), "Solve_Succeeded", opts) >= 1e-2
    assert trajectory_nlp.stopping_accuracy({}, "Maximum_Iterations_Exceeded", opts) == np.inf


@pytest.fixture(scope="module")
def expert_utility_6x1():
    """random_scenario(6, 1, 0) with utility on the pure expert trajectory only, noise-free: the trajectory
    fit ends a step or two from sdp's answer, whose utility figure is rounding-level (4e-10 relative)."""
    sc = dataclasses.replace(random_scenario(6, 1, 0), utility="expert")
    return sc, sc.dataset(0)


def test_trajectory_certificate_is_no_tighter_than_its_accuracy_nor_looser_than_sdps(expert_utility_6x1):
    sc, ds = expert_utility_6x1
    sdp = ioc.fit(ds, "sdp", sc.system)
    res = ioc.fit(ds, "trajectory", sc.system)
    assert sdp.success and max(_errors(sdp, sc.truth())[:2]) < 1e-5
    assert max(_errors(res, sc.truth())[:2]) < 1e-5
    assert res.success, res.warnings  # a right answer at rounding level is not a false alarm
    assert res.extras["accuracy"] >= trajectory_nlp.DEFAULT_IPOPT_OPTIONS["acceptable_tol"]
    assert res.certificate.gain_tolerance <= sdp.certificate.gain_tolerance
    assert res.certificate.residual_tolerance <= sdp.certificate.residual_tolerance


def test_ipopt_status_notes_go_to_diagnostics_not_warnings(monkeypatch):
    sc = random_scenario(3, 1, seed=22)
    _main_solve_altered(monkeypatch, status="Solved_To_Acceptable_Level")  # the L L' solve, not polished
    res = ioc.fit(sc.dataset(), "trajectory", sc.system, warm_start=None, certify=False, polish=False)
    assert res.diagnostics["return_status"] == "Solved_To_Acceptable_Level"
    assert any("acceptable level" in note for note in res.diagnostics["solver_notes"])
    assert not res.warnings and res.converged


@pytest.fixture(scope="module")
def ill_conditioned_R():
    """cond(R) = 1e6 on a random 3x2 plant: IPOPT ends with Search_Direction_Becomes_Too_Small here (exit 4
    before; forced below, whatever IPOPT's path), where sdp's convex answer is exact to 1e-10."""
    sc = random_scenario(3, 2, 0)
    sc = dataclasses.replace(sc, cost=ioc.QuadraticCost(sc.cost.S, np.diag([1.0, 1e-6])))
    return sc, sc.dataset()


def test_a_failed_fit_returns_its_convex_start_instead_of_exit_4(ill_conditioned_R, monkeypatch):
    sc, ds = ill_conditioned_R
    solve = trajectory_nlp.ipopt_solve

    def failing(*args, **kwargs):  # whatever IPOPT's path on this CPU: every solve fails
        return dataclasses.replace(solve(*args, **kwargs), status="Search_Direction_Becomes_Too_Small")

    monkeypatch.setattr(trajectory_nlp, "ipopt_solve", failing)
    res = ioc.fit(ds, "trajectory", sc.system, certify=False)
    assert "warm start" in res.diagnostics["returned"] and "failed" in res.diagnostics["returned"]
    assert res.converged and max(_errors(res, sc.truth())[:2]) < 1e-6
    with pytest.raises(SolverError):  # without a convex start there is nothing to fall back on
        ioc.fit(ds, "trajectory", sc.system, certify=False, warm_start=None)


def test_a_fit_that_moves_away_from_an_exact_start_returns_the_start(monkeypatch):
    """Forced: every solve ends at a point 30 % off in S (its misfit the NLP's own at that point); the exact
    convex start fits the data far better, and stands."""
    sc = random_scenario(3, 1, seed=22)
    solve = trajectory_nlp.ipopt_solve

    def moved(setup, S_param, St, rest, nodes, **kwargs):
        out = solve(setup, S_param, St, rest, nodes, **kwargs)
        St = 1.3 * out.St
        return dataclasses.replace(out, St=St, fit=trajectory_nlp.misfit(setup, St, out.rest))

    monkeypatch.setattr(trajectory_nlp, "ipopt_solve", moved)
    res = ioc.fit(sc.dataset(), "trajectory", sc.system, certify=False)
    assert "warm start" in res.diagnostics["returned"] and "worse" in res.diagnostics["returned"]
    assert max(_errors(res, sc.truth())) < 1e-6
