"""Method mle: errors-in-variables maximum likelihood over the exact closed loop (docs/design.md §3.7)."""

import warnings

import numpy as np
import pytest

import ioc
from ioc.data.simulate import TrajectorySpec

PLANT = ioc.LinearSystem([[0.0, 1.0], [-1.0, -0.3]], [[0.0], [1.0]])
DIGITAL = ioc.LinearSystem(PLANT.A * 0.05 + np.eye(2), PLANT.B * 0.05, 0.05)
COST = ioc.QuadraticCost([[2.0, 0.3], [0.3, 1.0]], [[0.5]])
PROBE = ioc.SinusoidProbe((0.7, 1.9, 4.3), (1.0, 0.7, 0.4), seed=1)


def design(system=PLANT, utility="all", noise=0.0, seed=0, duration=4.0, attach=True):
    dt = system.dt or 0.02
    specs = (TrajectorySpec((1.0, -0.5), duration, dt, name="expert"),
             TrajectorySpec((-0.5, 0.5), duration, dt, PROBE, name="probed"))
    data = ioc.simulate_dataset(system, COST, specs, utility=utility, noise=noise, seed=seed)
    return data if attach else ioc.Dataset(data.trajectories, dt=data.dt)


def rel(X, Y):
    return float(np.linalg.norm(np.asarray(X) - Y) / np.linalg.norm(Y))


@pytest.mark.parametrize("system", [PLANT, DIGITAL], ids=["continuous", "discrete"])
def test_noise_free_recovers_the_cost_and_the_gain(system):
    control = pytest.importorskip("control")
    r = ioc.fit(design(system), "mle")
    assert r.converged and r.success
    assert rel(r.S, COST.S) < 1e-6 and rel(r.R, COST.R) < 1e-6
    K = control.dlqr(system.A, system.B, r.S, r.R)[0] if system.dt else control.lqr(system.A, system.B, r.S, r.R)[0]
    assert np.allclose(r.K, K, rtol=1e-8, atol=1e-10)


def test_noise_free_with_utility_on_the_expert_only():
    r = ioc.fit(design(utility="expert"), "mle")
    assert rel(r.S, COST.S) < 1e-5 and rel(r.R, COST.R) < 1e-5


def test_model_free_noise_free():
    r = ioc.fit(design(attach=False), "mle")  # no system: A and B estimated with the cost
    assert r.diagnostics["model"].startswith("model-free")
    assert rel(r.S, COST.S) < 1e-5 and rel(r.R, COST.R) < 1e-5
    assert np.allclose(r.diagnostics["A"], PLANT.A, atol=1e-5)


def test_through_fit_with_certificate_and_fisher_uncertainty():
    data = design(noise=0.01, seed=4)
    r = ioc.fit(data, "mle", uncertainty="auto")
    assert r.certificate is not None and r.certificate.passed
    assert r.diagnostics["certificate"]["checks"]["likelihood-fit"]["passed"]
    u = r.uncertainty
    assert u["method"] == "fisher"
    S_std = np.asarray(u["S_std"])
    assert np.isfinite(S_std).all() and (S_std > 0).all()
    assert (np.asarray(u["S_lower"]) < r.S).all() and (r.S < np.asarray(u["S_upper"])).all()
    # the observed information at the estimate is the bound at the estimated cost and noise
    bound = ioc.crlb(data, PLANT, r)
    assert 0.7 < np.linalg.norm(S_std) / np.linalg.norm(bound["S_std"]) < 1.4


def test_is_more_accurate_than_the_convex_start_on_average():
    # the efficiency claim in miniature (comparisons/efficiency.py measures it against the bound)
    err = {"mle": [], "sdp": []}
    for seed in range(4):
        data = design(noise=0.01, seed=10 + seed)
        for method in err:
            r = ioc.fit(data, method, certify=False)
            err[method].append(rel(r.R, COST.R) ** 2 + rel(r.S, COST.S) ** 2)
    assert np.mean(err["mle"]) < np.mean(err["sdp"])


def test_wrong_system_fails_the_likelihood_fit():
    A = PLANT.A.copy()
    A[1, 0] *= 1.2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = ioc.fit(design(noise=0.01, seed=5), "mle", (A, PLANT.B))
    check = r.diagnostics["certificate"]["checks"]["likelihood-fit"]
    assert not check["passed"] and check["value"] > check["tolerance"]
    assert not r.success


def test_a_family_of_costs_is_refused():
    data = ioc.Dataset(design(utility="none").trajectories[:1], PLANT)  # one pure expert, no utility
    with pytest.raises(ioc.NotIdentifiableError):
        ioc.fit(data, "mle", warm_start="none")


def test_fisher_uncertainty_is_for_likelihoods_only():
    with pytest.raises(ioc.InputError, match="fisher"):
        ioc.fit(design(), "sdp", uncertainty="fisher")


def test_budget_spent_is_not_converged():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = ioc.fit(design(noise=0.01, seed=6), "mle", warm_start="none", max_iter=1, certify=False)
    assert not r.converged and any("max_iter" in w for w in r.warnings)


def with_noise(data, kind, level, seed):
    """``data`` with noise added per channel: white or Student t (3 dof, heavy tails) at ``level`` of the
    channel's RMS, or white noise proportional to the signal (``level`` of each sample)."""
    rng = np.random.default_rng(seed)

    def add(Y):
        Y = np.asarray(Y, float)
        rms = np.sqrt(np.mean(Y ** 2, axis=0))
        if kind == "student-t":
            return Y + level * rms * rng.standard_t(3, Y.shape) / np.sqrt(3.0)
        if kind == "white":
            return Y + level * rms * rng.standard_normal(Y.shape)
        return Y + level * Y * rng.standard_normal(Y.shape)

    return ioc.Dataset(tuple(ioc.Trajectory(tr.t, add(tr.X), add(tr.U), tr.V, None if tr.xi is None else add(tr.xi),
                                            name=tr.name) for tr in data), data.system)


@pytest.mark.parametrize("kind", ["student-t", "proportional"])
def test_certificate_holds_under_heavy_tailed_and_proportional_noise(kind):
    # the residuals and the model-free noise estimate are read by the same robust estimator: heavy tails or a
    # level that follows the signal move both alike (the residuals' RMS against a robust scale failed every time)
    for seed in (0, 1):
        r = ioc.fit(with_noise(design(), kind, 0.01, seed), "mle")
        check = r.diagnostics["certificate"]["checks"]["likelihood-fit"]
        assert check["passed"], (seed, check)
        assert rel(r.S, COST.S) < 0.05


def test_certificate_of_an_efficient_answer_holds_on_white_noise():
    # an efficient answer's figures vary as the data's free estimates do (Hausman): a convex reference's moves,
    # which track the free estimates more closely, made its tolerances too tight (p-values 0 to 0.05 here)
    fits = [ioc.fit(design(noise=0.001, seed=20 + s, duration=8.0), "mle") for s in range(4)]
    p = [r.certificate.checks["utility"]["p_value"] for r in fits]
    assert np.median(p) > 0.1 and min(p) > 0.001, p
    assert all(r.certificate.passed for r in fits)


def test_a_non_optimal_expert_is_flagged():
    K = ioc.lqr(PLANT, COST.S, COST.R)[0] * np.array([[1.3, 0.8]])  # no cost has this gain's ratio of entries
    t = np.arange(0.0, 4.0 + 1e-9, 0.02)
    trajs = (ioc.simulate_trajectory(PLANT, COST, (1.0, -0.5), t, name="expert", gain=K),
             ioc.simulate_trajectory(PLANT, COST, (-0.5, 0.5), t, PROBE, name="probed", gain=K))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = ioc.fit(with_noise(ioc.Dataset(trajs, PLANT), "white", 0.01, 3), "mle")
    assert r.certificate is not None and not r.certificate.passed
    assert not r.success


def test_tol_in_likelihood_units_does_not_loosen_the_certificate():
    # mle's tol is a gain in log-likelihood; the certificate's floor reads the answer's own accuracy instead
    data = design(noise=0.001, seed=7)
    tight, loose = (ioc.fit(data, "mle", tol=t).certificate.gain_tolerance for t in (1e-6, 1e-1))
    assert loose < 10 * tight


def test_stated_precision_is_at_least_its_own_information():
    # DAREX #5 (a nilpotent A): the convex reference's deleted-group refits barely move, which stated 1e-7 for an
    # answer 0.5 % off; the Fisher information's own spread is the floor
    from published_cases_test import DAREX5, data

    clean = data(DAREX5, "all")
    ratios = []
    for seed in range(2):
        r = ioc.fit(with_noise(clean, "white", 0.01, seed), "mle")
        truth = np.asarray(DAREX5["Q"], float)
        ratios.append(rel(r.S, truth) / r.certificate.precision["S"])
    assert max(ratios) < 5, ratios


@pytest.mark.parametrize("system,hold", [(PLANT, "smooth"), (PLANT, "foh"), (PLANT, "zoh"), (DIGITAL, "auto")],
                         ids=["smooth", "foh", "zoh", "discrete"])
@pytest.mark.parametrize("model_free", [False, True], ids=["model-based", "model-free"])
def test_exact_jacobian_agrees_with_central_differences(system, hold, model_free):
    from ioc.equations import likelihood as lk

    data = design(system, noise=0.01, duration=2.0)
    des = lk.design(data, hold)
    lay = lk.Layout(2, 1, len(des.tracks), model_free)
    # off the truth, so that no term vanishes at a special point
    theta = lay.pack(COST.S * [[1.1, 0.8], [0.8, 0.9]], COST.R * 1.2, [tr.X[0] for tr in des.tracks],
                     system.A * 1.05, system.B * 0.9)
    J = lk.jacobian(des, lay, theta, system, rel=None)  # exact (rel=None), the default
    # the reference: central differences of the means themselves, column by column
    h = 1e-5 * np.maximum(np.abs(theta), 1.0)
    E = np.diag(h)
    ref = ((lk.means(des, lay, theta + E, system) - lk.means(des, lay, theta - E, system)) / (2 * h)[:, None]).T
    assert J.shape == ref.shape
    err = np.linalg.norm(J - ref, axis=0) / np.linalg.norm(ref, axis=0)
    assert err.max() < 1e-6


@pytest.mark.parametrize("system", [PLANT, DIGITAL], ids=["continuous", "discrete"])
def test_gain_sensitivities_are_the_riccati_derivatives(system):
    from ioc.equations import likelihood as lk

    lay = lk.Layout(2, 1, 1, True)
    rng = np.random.default_rng(0)
    idx = np.r_[lay.cost.start:lay.cost.stop, lay.system.start:lay.system.stop]
    d = rng.standard_normal(idx.size)  # one random direction through every parameter
    dS, dR, dA, dB = (np.tensordot(d, x, 1)[None] for x in lk.directions(lay, idx))
    K, P = ioc.lqr(system, COST.S, COST.R)
    dK, dP = lk.gain_sensitivities(system.A, system.B, COST.R, K, P, dS, dR, dA, dB, system.dt is not None)

    def at(t):
        sysm = ioc.LinearSystem(system.A + t * dA[0], system.B + t * dB[0], system.dt)
        return ioc.lqr(sysm, COST.S + t * dS[0], COST.R + t * dR[0])

    h = 1e-5
    (Kp, Pp), (Km, Pm) = at(h), at(-h)
    assert rel(dK[0], (Kp - Km) / (2 * h)) < 1e-6
    assert rel(dP[0], (Pp - Pm) / (2 * h)) < 1e-6


@pytest.mark.parametrize("budget,segments", [(30_000, False), (3_000, True)], ids=["trajectories", "segments"])
def test_per_block_fit_agrees_with_the_whole_fit(budget, segments):
    starts = [(1.0, -0.5), (-0.5, 0.5), (0.8, 0.3), (-0.3, -0.9)]
    specs = tuple(TrajectorySpec(x0, 4.0, 0.02, PROBE if i % 2 else None, name=f"t{i}") for i, x0 in enumerate(starts))
    data = ioc.simulate_dataset(PLANT, COST, specs, noise=0.01, seed=3)
    data = ioc.Dataset(data.trajectories)  # model-free: A and B shared by the blocks too
    whole = ioc.fit(data, "mle", certify=False)
    blocked = ioc.fit(data, "mle", certify=False, jacobian_budget=budget)
    assert "blocks" not in whole.diagnostics
    blocks = blocked.diagnostics["blocks"]
    assert blocks["count"] > 1 and "block" in blocks["note"]
    # a trajectory cut into segments: more pieces than trajectories
    assert (sum(blocks["trajectories"]) > len(starts)) == segments
    assert blocked.converged
    for key in ("S", "R"):
        sd = np.asarray(blocked.extras["fisher"][key])
        sd_whole = np.asarray(whole.extras["fisher"][key])
        # the same data, within the blocked answer's stated spread; cutting loses information, never adds it
        assert (np.abs(getattr(blocked, key) - getattr(whole, key)) <= 3 * sd).all()
        assert (sd >= sd_whole * (1 - 1e-3)).all()
        if not segments:  # whole trajectories per block: the blocks' steps sum to the whole data's
            assert (np.abs(getattr(blocked, key) - getattr(whole, key)) <= 0.05 * sd).all()


# ---- a cost with a cross term (issue 33) ---------------------------------------------------------------------------

CROSS_N = np.array([[0.3], [-0.2]])


@pytest.mark.parametrize("system", [PLANT, DIGITAL], ids=["continuous", "discrete"])
def test_cross_term_noise_free_recovers_python_controls_lqr_with_N(system):
    control = pytest.importorskip("control")
    # continuous time at 100 Hz: the model's cubic between samples is exact to O(h⁴), below 1e-8 here (5e-8 at 50 Hz)
    dt = system.dt or 0.01
    specs = (TrajectorySpec((1.0, -0.5), 4.0, dt, name="expert"), TrajectorySpec((-0.5, 0.5), 4.0, dt, PROBE))
    data = ioc.simulate_dataset(system, COST, specs, N=CROSS_N)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = ioc.fit(data, "mle", system, cross=True, certify=False)
    oracle = control.dlqr if system.dt else control.lqr
    K = oracle(system.A, system.B, COST.S, COST.R, CROSS_N)[0]
    assert r.N is not None and r.N.shape == (2, 1)
    assert max(rel(r.S, COST.S), rel(r.R, COST.R), rel(r.N, CROSS_N), rel(r.K, K)) < 1e-8
    assert r.extras["fisher"]["N"].shape == (2, 1)


def test_cross_term_is_refused_by_name_where_N_is_not_identifiable():
    # utility on the expert alone: x'Nu = -x'NKx folds into S, and with N free any gain is optimal for some cost
    for utility in ("none", "expert"):
        with pytest.raises(ioc.NotIdentifiableError, match="N"):
            ioc.fit(design(utility=utility), "mle", PLANT, cross=True)
    with pytest.raises(ioc.InputError, match="minimal"):
        ioc.fit(design(), "mle", PLANT, cross="minimal")


# ---- an expert around an operating point (issue 33): the point fitted with the cost --------------------------------

POINT = {"x_ref": [0.2, -0.1], "u_ref": [0.3]}


@pytest.mark.parametrize("system", [PLANT, DIGITAL], ids=["continuous", "discrete"])
def test_offset_noise_free_recovers_the_point_and_the_cost(system):
    dt = system.dt or 0.01
    specs = (TrajectorySpec((1.0, -0.5), 4.0, dt, name="expert"), TrajectorySpec((-0.5, 0.5), 4.0, dt, PROBE))
    data = ioc.simulate_dataset(system, COST, specs, **POINT)
    r = ioc.fit(data, "mle", system, offset=True, certify=False)
    assert max(rel(r.S, COST.S), rel(r.R, COST.R)) < 1e-8
    assert np.allclose(r.x_ref, POINT["x_ref"], atol=1e-9) and np.allclose(r.u_ref, POINT["u_ref"], atol=1e-9)


def test_offset_point_is_the_likelihoods_with_its_fisher_errors():
    from ioc.statistics.offset import operating_point

    specs = (TrajectorySpec((1.0, -0.5), 4.0, 0.02, name="expert"), TrajectorySpec((-0.5, 0.5), 4.0, 0.02, PROBE))
    data = ioc.simulate_dataset(PLANT, COST, specs, noise=0.01, seed=3, **POINT)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = ioc.fit(data, "mle", PLANT, offset=True, uncertainty="auto")
    windows = operating_point(data, system=PLANT)
    std = np.r_[r.uncertainty["x_ref_std"], r.uncertainty["u_ref_std"]]
    assert (std < np.r_[windows.x_std, windows.u_std]).all()  # the likelihood's point is the more precise
    err = np.r_[r.x_ref - POINT["x_ref"], r.u_ref - POINT["u_ref"]]
    assert (np.abs(err) < 5 * std).all(), (err, std)


# ---- the certificate's restart (issue 32) --------------------------------------------------------------------------

def test_line_search_with_rounding_stops_where_the_step_is_below_the_answers_rounding():
    # no decrease anywhere: the plain search tries all its halvings; with ``rounding`` it stops once the halved
    # step is below eps·‖θ‖, where a trial is θ to rounding, and a decrease found there would move nothing
    from ioc.equations import likelihood as lk
    from ioc.methods import mle

    lay = lk.Layout(2, 1, 0, False)
    theta = lay.pack(np.array(COST.S), np.array(COST.R), np.zeros((0, 2)))
    delta = 1e-10 * np.linalg.norm(theta) * np.ones_like(theta) / np.sqrt(theta.size)
    seen = []

    def flat(trial):
        seen.append(np.linalg.norm(trial - theta))
        return (1.0,)

    assert mle._backtrack(lay, theta, delta, 1.0, flat) is None
    assert len(seen) == mle.HALVINGS
    seen.clear()
    assert mle._backtrack(lay, theta, delta, 1.0, flat, rounding=True) is None
    assert 0 < len(seen) < mle.HALVINGS
    assert min(seen) >= 0.5 * np.finfo(float).eps * np.linalg.norm(theta)
    # a decrease above the rounding is still found
    assert mle._backtrack(lay, theta, delta, 1.0, lambda trial: (0.0,), rounding=True) is not None


@pytest.mark.parametrize("seed", [1, 2])
def test_restart_step_moves_a_loosely_stopped_fit_onto_its_optimum(seed):
    # the certificate's restart of mle is the Gauss–Newton step left at the answer (``spec.restart``): from a
    # fit stopped at a loose tol it lands far closer to the converged answer than the fit stopped; from the
    # converged answer it moves by round-off alone
    from ioc.data.scaling import Scaling
    from ioc.pipeline import Problem

    data = design(noise=1e-3, seed=seed, duration=2.0)
    spec = ioc.get_method("mle")

    def solved(**options):  # from S0 = I, R0 = 1: no convex warm start
        p = Problem("mle", data, data.system, spec.validate(dict(options, warm_start="none")),
                    Scaling.identity(2, 1))
        return p, spec.solve(p)

    def far(S, R, to):
        return max(np.linalg.norm(S - to.S) / np.linalg.norm(to.S), np.linalg.norm(R - to.R) / np.linalg.norm(to.R))

    _, loose = solved(tol=10.0)
    p, tight = solved(tol=1e-10)
    before = far(loose.S, loose.R, tight)
    assert before > 1e-6  # stopped short: the case is a real one
    assert far(*spec.restart(p, loose), tight) <= 0.1 * before
    assert far(*spec.restart(p, tight), tight) <= 1e-8


def test_restart_at_the_answer_reading_it_alone_moves_it_as_the_full_solve_does():
    # the certificate's restart (answer_only: S and R alone, the line search stopped at rounding) against the
    # same restart reporting everything: the same move, to rounding (noise-free data, where the line search
    # at the optimum reaches the rounding)
    from dataclasses import replace

    from ioc.data.scaling import Scaling
    from ioc.pipeline import Problem

    data = design(duration=2.0)
    spec = ioc.get_method("mle")
    p = Problem("mle", data, data.system, spec.validate({}), Scaling.identity(2, 1))
    r = spec.solve(p)
    opts = dict(p.options, S0=r.S, R0=r.R)
    full, alone = (replace(p, answer_only=a).solve_with(spec, opts) for a in (False, True))
    for key in ("S", "R"):
        X = getattr(r, key)
        assert np.linalg.norm(getattr(alone, key) - getattr(full, key)) <= 1e-13 * np.linalg.norm(X)
