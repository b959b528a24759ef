"""The confident-wrong patterns of the "Honest results" issue, each on data generated here.

Every run must refuse, say ``converged=False`` / warn, or be right (the sweep in
comparisons/silent_wrong.py does the same over many more draws).
"""

import dataclasses

import numpy as np
import pytest
from conftest import delayed_digital_expert

import ioc
from ioc.core.linalg import relative_error
from ioc.data.dataset import Dataset
from ioc.data.model import Trajectory
from ioc.data.scenarios import random_scenario
from ioc.data.simulate import simulate_trajectory


def _outcome(ds, method, cost, limit, system=None, seen=None, **options):
    """``refused``, ``flagged`` (not converged or certificate failed), ``right`` or ``silent wrong``.

    A warning alone is not a flag: a library that warned on everything must not pass. A result is
    right when its error is within ``limit``, or within three times the precision it states for itself.
    ``seen`` (a list), when given, receives ``(result, error)`` of a fit that returned.
    """
    try:
        r = ioc.fit(ds, method, system=system, **options)
    except ioc.IOCError:
        return "refused"
    c = np.trace(cost.R) / np.trace(r.R)
    err = max(relative_error(c * r.S, cost.S), relative_error(c * r.R, cost.R))
    if seen is not None:
        seen.append((r, err))
    if not r.converged or not r.certificate.passed:
        return "flagged"
    stated = max(r.certificate.precision.values(), default=0.0) if r.certificate.precision else 0.0
    return "right" if err <= max(limit, 3 * stated) else f"silent wrong ({err:.2e}, stated {stated:.1e})"


def _no_utility(ds):
    return Dataset([Trajectory(t.t, t.X, t.U, t.V, None, t.name) for t in ds], ds.system)


@pytest.mark.parametrize("noise", [1e-4, 1e-3])
def test_noise_does_not_make_an_open_family_look_identifiable(noise):
    # gain-only data leave a 3-dimensional family on the F-16, whatever the noise lifts
    sc = ioc.get_scenario("f16-nondiagonal")
    ds = _no_utility(sc.dataset(noise=noise))
    for method in ("sdp", "oneshot", "trajectory"):
        with pytest.raises(ioc.NotIdentifiableError, match="family"):
            ioc.fit(ds, method)


def test_trajectory_checks_identifiability_with_utility_on_the_expert_only():
    sc = dataclasses.replace(random_scenario(5, 1, 8, duration=8.0), utility="expert")
    ds = sc.dataset(8)
    for method in ("trajectory", "sdp", "oneshot"):
        assert not _outcome(ds, method, sc.cost, 1e-3).startswith("silent"), method


# IPOPT forced to stop early at its "acceptable" level, whatever the CPU: (acceptable_tol, acceptable_iter)
_EARLY_STOPS = [(1e-2, 1), (1e-6, 3), (1e-8, 1), (1e-8, 3)]


def test_a_trajectory_fit_stopped_short_does_not_certify_itself():
    # Clean data, utility on the expert only: the utility fit has a flat valley, where a solve stopped
    # short has a small residual and a large error in S. Stopped there on purpose, the fit must come
    # back flagged or refused, or state a precision that covers its error. From S0 = I, R0 = I: from the
    # convex warm start the solve with S free takes one step on these clean data, before any stop can bite.
    # IPOPT's note of the early stop is in diagnostics (how the solve went), not a warning: the flag is the
    # certificate's (whose floor holds the accuracy the stop accepted) or the stated precision's.
    sc = dataclasses.replace(random_scenario(5, 1, 8, duration=8.0), utility="expert")
    ds = sc.dataset(8)
    short = 0
    for tol, iters in _EARLY_STOPS:
        ipopt = {"acceptable_tol": tol, "acceptable_iter": iters, "acceptable_constr_viol_tol": 1e10,
                 "acceptable_dual_inf_tol": 1e10, "acceptable_compl_inf_tol": 1e10}
        seen = []
        outcome = _outcome(ds, "trajectory", sc.cost, 1e-3, seen=seen, ipopt_options=ipopt, warm_start=None)
        assert not outcome.startswith("silent"), (tol, iters, outcome)
        if not seen:
            short += 1  # refused: left short enough that it says nothing
            continue
        r, err = seen[0]
        noted = any("acceptable level" in note for note in r.diagnostics["solver_notes"])
        assert noted == (r.diagnostics["return_status"] != "Solve_Succeeded"), r.diagnostics["solver_notes"]
        assert not any("acceptable level" in w for w in r.warnings)
        short += err > 1e-3
    assert short >= 2  # the early stops did leave the fit short, so the check above was exercised


def test_irregular_sampling_is_right_or_flagged():
    sc = ioc.get_scenario("f16-nondiagonal")
    rng = np.random.default_rng(0)
    trajs = []
    for spec in sc.specs:
        k = int(round(spec.duration / spec.dt))
        t = np.concatenate([[0.0], np.cumsum(spec.dt * (1 + 0.3 * rng.uniform(-1, 1, k)))])
        trajs.append(simulate_trajectory(sc.system, sc.cost, spec.x0, t, spec.probe, name=spec.name))
    ds = Dataset(trajs, sc.system)
    for method in ("oneshot", "hippocampal", "sdp", "utility-ls"):
        assert not _outcome(ds, method, sc.cost, 1e-3).startswith("silent"), method


def test_singular_state_weight_on_exact_data_gives_no_warning():
    sc = random_scenario(4, 1, 3)  # odd seed: S of rank n - 1
    assert np.linalg.eigvalsh(sc.cost.S).min() < 1e-12
    r = ioc.fit(sc.dataset(), "utility-ls")
    assert r.converged and not r.warnings
    assert relative_error(r.S, sc.cost.S) < 1e-8


def test_weak_probe_with_noise_is_not_answered_silently():
    sc = ioc.get_scenario("f16-nondiagonal")
    specs = tuple(s if s.probe is None else dataclasses.replace(
        s, probe=dataclasses.replace(s.probe, amplitudes=np.asarray(s.probe.amplitudes) * 0.03)) for s in sc.specs)
    ds = dataclasses.replace(sc, specs=specs).dataset(noise=0.01)
    for method in ("oneshot", "utility-ls", "sdp"):
        assert not _outcome(ds, method, sc.cost, 0.05).startswith("silent"), method


def test_delayed_expert_is_flagged():
    sc = ioc.get_scenario("dc-servo-200hz")
    ds = delayed_digital_expert(20)  # 0.1 s at 200 Hz
    for method in ("oneshot", "sdp", "utility-ls"):
        assert _outcome(ds, method, sc.cost, 1e-3) in ("refused", "flagged"), method


def test_an_answer_the_data_do_not_determine_is_refused(monkeypatch):
    # forced: a certificate stating that noise moves S by 150 %; such an answer says nothing about the cost
    import ioc.assess.certificate as certificate

    certify = certificate.certify

    def imprecise(problem, result, spec, *level):
        c = certify(problem, result, spec, *level)
        c.precision["S"] = 1.5
        return c

    monkeypatch.setattr(ioc.pipeline, "make_certificate", imprecise)  # where ioc.fit looks it up
    sc = ioc.get_scenario("f16-nondiagonal")
    with pytest.raises(ioc.NotIdentifiableError) as exc:
        ioc.fit(sc.dataset(), "utility-ls")
    assert exc.value.exit_code == 3 and "150" in str(exc.value)


def test_a_constrained_answer_is_no_more_precise_than_its_move_from_the_least_squares():
    # noisy draws whose plain least squares is not a valid cost (oneshot solves the constrained problem)
    moved = 0
    for seed in (0, 3, 7, 9):
        try:
            r = ioc.fit(random_scenario(3, 1, seed).dataset(seed, noise=1e-2), "oneshot")
        except ioc.NotIdentifiableError:  # a direction the noise leaves open (draw 0: 10 % off when answered)
            continue
        if "free_cost" in r.extras:
            moved += 1
            S_free, R_free = r.extras["free_cost"]
            assert r.certificate.precision["S"] >= relative_error(S_free, r.S) * (1 - 1e-12), seed
            assert r.certificate.precision["R"] >= relative_error(R_free, r.R) * (1 - 1e-12), seed
    assert moved >= 2  # the branch was exercised
