"""The certificate: passes on data the methods' assumptions hold for, fails (and says why) otherwise."""

import warnings

import numpy as np
import pytest
from conftest import delayed_digital_expert

import ioc
from ioc.data.dataset import Dataset
from ioc.data.model import LinearSystem, Trajectory
from ioc.data.scenarios import random_scenario
from ioc.data.simulate import simulate_trajectory
from ioc.errors import category_of

CERT_KEYS = {"gain_error", "gain_tolerance", "residual", "residual_tolerance", "passed", "level"}


@pytest.fixture(scope="module")
def f16():
    sc = ioc.get_scenario("f16-nondiagonal")
    return sc, sc.dataset()


@pytest.mark.parametrize("method", ["oneshot", "sdp", "utility-ls"])
def test_clean_identifiable_data_pass(f16, method):
    sc, ds = f16
    r = ioc.fit(ds, method)
    d = r.to_dict()["certificate"]
    assert set(d) == CERT_KEYS and d["passed"] and r.converged and not r.warnings
    assert d["gain_error"] <= d["gain_tolerance"] and d["residual"] <= d["residual_tolerance"]
    # the tolerances are what rounding and quadrature explain on clean data: far below any real error
    assert d["gain_tolerance"] < 1e-6 and d["residual_tolerance"] < 1e-5


@pytest.mark.parametrize("method", ["oneshot", "sdp"])
def test_noisy_identifiable_data_pass_with_wider_tolerances(f16, method):
    sc, _ = f16
    for data_seed in (3, 4):
        ds = sc.dataset(seed=data_seed, noise=0.01)
        verdicts = set()
        for seed in range(3):
            r = ioc.fit(ds, method, seed=seed)
            c = r.certificate
            # measured from the noise, not a constant: far above the clean data's (< 1e-6), for every seed
            assert c.gain_tolerance > 1e-4, seed
            figures = (c.gain_error <= c.gain_tolerance and c.residual <= c.residual_tolerance)
            assert c.passed == (figures and all(v["passed"] for v in c.checks.values()))
            verdicts.add(c.passed)
        assert len(verdicts) == 1, (method, data_seed)  # no draw in the certificate: the seed cannot move it


def _experts(sc, gain):
    return Dataset([simulate_trajectory(sc.system, sc.cost, s.x0, np.arange(0, s.duration + s.dt / 2, s.dt), s.probe,
                                        name=s.name, gain=gain) for s in sc.specs], sc.system)


@pytest.mark.parametrize("method", ["oneshot", "sdp", "utility-ls"])
def test_non_optimal_expert_is_flagged(f16, method):
    sc, _ = f16
    K = sc.truth()["K"]
    ds = _experts(sc, K * np.array([[1.4, 0.7, 1.2]]))
    r = ioc.fit(ds, method)
    assert not r.certificate.passed
    # the gain figure is what fails (and its sentence is among the warnings): beyond its quantile
    assert r.certificate.gain_error > r.certificate.gain_tolerance
    assert r.certificate.p_values["gain"] < r.certificate.level
    assert any("gain" in w for w in r.certificate.failures()) and set(r.certificate.failures()) <= set(r.warnings)
    assert r.status == "not-certified" and any(issubclass(category_of(w), ioc.CertificateWarning) for w in r.warnings)


def test_wrong_system_file_is_named(f16):
    sc, ds = f16
    wrong = LinearSystem(sc.system.A * 1.5, sc.system.B)
    r = ioc.fit(Dataset(list(ds), None), "sdp", system=wrong)
    assert not r.certificate.passed
    sys_check = r.certificate.checks["system"]
    assert not sys_check["passed"] and sys_check["value"] > sys_check["tolerance"]
    assert sys_check["message"] in r.warnings


def test_saturated_digital_expert_is_named():
    sc = ioc.get_scenario("dc-servo-200hz")
    K = sc.truth()["K"]
    A, B = sc.system.A, sc.system.B
    trajs = []
    for spec in sc.specs:
        t = np.arange(0, spec.duration + spec.dt / 2, spec.dt)
        V = spec.probe(t, 1) if spec.probe is not None else np.zeros((t.size, 1))
        umax = 0.3 * np.abs(K @ np.asarray(spec.x0)).max()
        X, U = np.zeros((t.size, 3)), np.zeros((t.size, 1))
        X[0] = spec.x0
        for k in range(t.size):
            U[k] = np.clip(-K @ X[k], -umax, umax) + V[k]
            if k + 1 < t.size:
                X[k + 1] = A @ X[k] + B @ U[k]
        trajs.append(Trajectory(t, X, U, V if spec.probe is not None else None, sc.cost.stage_cost(X, U), spec.name))
    r = ioc.fit(Dataset(trajs, sc.system), "oneshot")
    assert not r.certificate.passed
    check = r.certificate.checks["linear-policy"]
    assert not check["passed"] and check["value"] > check["tolerance"] and check["message"] in r.warnings


def test_implied_gain_without_a_system_uses_the_identified_model(f16):
    sc, ds = f16
    from ioc.assess.certificate import identified_system
    from ioc.statistics.blocks import compute_statistics

    est = identified_system(compute_statistics(ds, 10))
    assert np.linalg.norm(est.A - sc.system.A) / np.linalg.norm(sc.system.A) < 1e-6
    assert np.linalg.norm(est.B - sc.system.B) / np.linalg.norm(sc.system.B) < 1e-6


@pytest.mark.parametrize("seed", [0, 2])
def test_the_certificate_passes_well_specified_data_and_fails_a_non_optimal_expert(seed):
    """Replaces a check that was true by construction: the certificate must tell the two apart.

    Noise-free random draws (their tolerances rest on rounding and quadrature, not on a re-noised draw):
    the optimal expert's data pass; the same plant under a gain 30 % off optimal fails on its gain figure.
    """
    sc = random_scenario(2 + seed % 3, 1 + seed % 2, seed, duration=6.0)
    K = sc.truth()["K"]
    good = sc.dataset(seed)
    bad = Dataset([simulate_trajectory(sc.system, sc.cost, s.x0, np.arange(0, s.duration + s.dt / 2, s.dt), s.probe,
                                       name=s.name, gain=1.3 * K) for s in sc.specs], sc.system)
    for method in ("oneshot", "sdp", "utility-ls"):
        r = ioc.fit(good, method)
        assert r.certificate.passed and r.converged, (method, r.warnings)
        assert r.certificate.gain_error <= r.certificate.gain_tolerance
        r = ioc.fit(bad, method)
        assert not r.certificate.passed and r.certificate.failures(), method


@pytest.mark.parametrize("delay", [1, 3])
def test_the_certificate_fails_a_delayed_expert(delay):
    ds = delayed_digital_expert(delay)
    for method in ("oneshot", "sdp", "utility-ls"):
        r = ioc.fit(ds, method)
        c = r.certificate
        assert not c.passed, method
        assert not c.checks["linear-policy"]["passed"], method  # the input is not -K x of the current state


def test_refits_see_the_noise_of_the_data_not_of_their_own_statistics():
    """A perturbed or resampled set of statistics inherits the parent's re-noised gain change.

    Recomputed from the child's own statistics it would be zero for the noise-perturbed set (its
    re-noised totals are itself) and a design difference for a resample.
    """
    from ioc.assess.uncertainty import _resample
    from ioc.data.scaling import Scaling
    from ioc.methods.problem import Problem

    sc = ioc.get_scenario("f16-nondiagonal")
    ds = sc.dataset(seed=1, noise=0.01)
    pr = Problem("sdp", ds, sc.system, {"window": None, "gain": None, "gain_estimator": "ls"}, Scaling.identity(3, 1))
    dK = pr.gain_noise()
    assert 1e-4 < np.linalg.norm(dK) / np.linalg.norm(pr.gain()) < 0.1
    st = pr.statistics()
    for child_stats in (st.perturbed("noise"), _resample(st, np.random.default_rng(0))):
        child = pr.with_statistics(child_stats)
        (kind, _, Kp), *_ = child.perturbations()
        assert kind == "noise"
        # (K + dK) - K recovers dK to the rounding of K: not bit-exact
        np.testing.assert_allclose(Kp - child.gain(), dK, rtol=0, atol=1e-12 * np.linalg.norm(pr.gain()))
    # what the child's own statistics would have said: nothing, for the noise-perturbed set
    bare = Problem("sdp", ds, sc.system, pr.options, pr.scaling, None,
                   {("statistics", pr.window): st.perturbed("noise")})
    assert np.linalg.norm(bare.gain_noise()) == 0.0


def test_a_failed_misspecification_check_alone_fails_the_certificate(monkeypatch):
    # a delayed or saturated expert, or a wrong system file, may leave both figures inside their
    # tolerances and show only in its check: the check alone must make the fit unsuccessful
    import ioc.assess.certificate as certificate

    real = certificate._specification

    def failing(factor, base, extra, targets):
        out = real(factor, base, extra, targets)
        if out is None or extra != base + targets:  # the utility's test ([Fx, Fu | x⊗u, x, u | ξ]): as it is
            return out
        beta, metric, residual, size = out  # the policy's: a probe leak no noise explains, in every replicate
        return np.full_like(beta, 1.0), metric, residual, size

    monkeypatch.setattr(certificate, "_specification", failing)
    sc = ioc.get_scenario("f16-nondiagonal")
    r = ioc.fit(sc.dataset(), "sdp", sc.system)
    assert r.converged and not r.certificate.passed and not r.success
    assert r.status == "not-certified"
    assert any(issubclass(category_of(w), ioc.CertificateWarning) for w in r.warnings)


def test_a_wrong_system_entry_is_named():
    # one entry of A off by 10 %: the system check fails and names that entry first
    sc = ioc.get_scenario("f16-nondiagonal")
    A = np.array(sc.system.A, float)
    i, j = np.unravel_index(np.argmax(np.abs(A)), A.shape)
    A[i, j] *= 1.1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ioc.IOCWarning)
        r = ioc.fit(sc.dataset(seed=1, noise=1e-3), "sdp", system=ioc.LinearSystem(A, sc.system.B))
    check = r.certificate.checks["system"]
    assert not check["passed"]
    named = check["message"].split("estimate: ")[1]
    assert named.startswith(f"A[{i},{j}]")


def test_a_noiseless_system_entry_is_named_without_a_ratio_to_round_off():
    # where the data show no noise along an entry its standard error is zero: the message names the entry
    # and says so, rather than printing the difference over a floor (it printed 1e149 standard errors)
    from ioc.assess.certificate import _disagreeing_entries
    n, m = 2, 1
    d = np.array([0.0, 0.5, 0.0, 0.0, 0.02, 0.0])
    se = np.array([0.0, 0.0, 1e-3, 1e-3, 1e-3, 1e-3])
    text = _disagreeing_entries(d, se, n, m)
    first, second = text.split(", ")[:2]
    assert first.startswith("A[0,1]") and "no noise" in first  # no spread at all: first, without a ratio
    assert second.startswith("A[1,1]") and "+20.0 standard errors" in second
    assert "e+" not in text
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an entry with neither a difference nor a spread divides nothing
        assert "nan" not in _disagreeing_entries(np.zeros(6), np.zeros(6), n, m)


def test_conditioning_warnings_give_way_to_a_good_measured_precision():
    # a regressor's condition number times the data error only bounds the answer's error; where the
    # certificate measured the precision as good, that bound is no warning (it stays in diagnostics)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ioc.IOCWarning)
        r = ioc.fit(ioc.get_scenario("two-mass-mimo").dataset(seed=1, noise=0.01), "oneshot")
        raw = ioc.fit(ioc.get_scenario("two-mass-mimo").dataset(seed=1, noise=0.01), "oneshot", certify=False)
    assert max(r.certificate.precision.values()) <= 0.01
    assert any("(condition number " in w for w in raw.warnings)  # what the bound alone says
    assert not any("(condition number " in w for w in r.warnings)
    assert r.diagnostics["condition"] > 1


def test_deletions_at_the_groups_ends_are_the_blocks_left(f16):
    # the down-weighted statistics' factors, reduced at the groups' ends only (and lazily for any other run),
    # hold exactly the Gram of the blocks left plus the weighted run: Σ_{b ∉ g} R_b'R_b + w Σ_{b ∈ g} R_b'R_b
    from ioc.assess.jackknife import Deletions, group_blocks
    from ioc.methods import get_method
    from ioc.methods.problem import prepare

    sc, ds = f16
    problem, _ = prepare(ds, get_method("oneshot"), get_method("oneshot").validate({}))
    stats = problem.statistics()
    index, _ = group_blocks(stats)
    assert len(index) > 2
    kinds = ("windows", "utility", "gain")
    for deletions in (Deletions(stats, kinds, groups=index), Deletions(stats, kinds)):
        runs = [index[0], index[len(index) // 2], index[-1], np.arange(3, 7)]  # the last: no group's ends
        for run in runs:
            for w in (0.0, 0.9):
                st = deletions.statistics(run, w)
                for kind in kinds:
                    f = getattr(stats, kind)
                    gram = sum((w if i in set(run.tolist()) else 1.0) * (B.T @ B) for i, B in enumerate(f.blocks))
                    got = getattr(st, kind).total
                    np.testing.assert_allclose(got.T @ got, gram, rtol=1e-10, atol=1e-10 * np.abs(gram).max())



@pytest.mark.parametrize("method, utility", [("sdp", True), ("sdp", False), ("oneshot", True), ("utility-ls", True)])
def test_an_answer_only_solve_gives_the_full_solves_cost(f16, method, utility):
    # the certificate's refits read S and R alone; the solve that leaves out K, P and the diagnostics
    # must return the same cost (with and without utility: the member under the trace rule)
    from dataclasses import replace

    from ioc.methods import get_method
    from ioc.methods.problem import prepare

    sc, ds = f16
    if not utility:
        ds = Dataset(tuple(Trajectory(tr.t, tr.X, tr.U, tr.V, None, name=tr.name) for tr in ds), None, dict(ds.meta),
                     ds.dt)
    spec = get_method(method)
    problem, _ = prepare(ds, spec, spec.validate({} if utility else {"normalize": "trace"}), sc.system)
    full = spec.solve(problem)
    alone = replace(problem, answer_only=True).solve_with(spec, dict(problem.options))
    np.testing.assert_allclose(alone.S, full.S, rtol=1e-12, atol=1e-14 * np.abs(full.S).max())
    np.testing.assert_allclose(alone.R, full.R, rtol=1e-12, atol=1e-14 * np.abs(full.R).max())
