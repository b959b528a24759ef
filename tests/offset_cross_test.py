"""Experts around an operating point and costs with a cross term (issue 33, DESIGN §8).

The oracles are python-control's ``lqr(A, B, Q, R, N)`` / ``dlqr`` for the cross term and the
closed loop shifted by the operating point; one dataset is simulated independently with
``control.forced_response``.
"""


import control
import numpy as np
import pytest
from conftest import assert_cross_recovered, cross_oracle, quiet_fit, run_cli

import ioc
from ioc.data.formats.csv import write_csv
from ioc.data.scenarios import get_scenario
from ioc.data.simulate import SinusoidProbe, TrajectorySpec, simulate_dataset, zero_order_hold
from ioc.equations.identifiability import undetermined_with_cross

_PROBE = SinusoidProbe(frequencies=(0.7, 1.9, 4.3, 8.9), amplitudes=(1.0, 0.8, 0.5, 0.3), seed=1)
_SPECS = (TrajectorySpec((1.0, -0.5, 0.8), 6.0, 0.01, name="expert"),
          TrajectorySpec((-0.4, 0.6, -0.3), 6.0, 0.01, _PROBE, name="exploratory"))
_N = np.array([[0.5], [-0.3], [0.4]])


def _plant(digital):
    system = get_scenario("f16-nondiagonal").system
    return zero_order_hold(system, 0.05) if digital else system


def _specs(digital):
    if not digital:
        return _SPECS
    return tuple(TrajectorySpec(s.x0, 6.0, 0.05, s.probe, s.name) for s in _SPECS)


def _cost():
    return get_scenario("f16-nondiagonal").cost




# --- the forward oracle ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("digital", [False, True])
def test_lqr_takes_a_cross_weight_as_python_control_does(digital):
    system, cost = _plant(digital), _cost()
    K, P = ioc.lqr(system, cost.S, cost.R, N=_N)
    assert np.allclose(K, cross_oracle(system, cost.S, cost.R, _N), rtol=1e-10, atol=1e-12)
    A, B = system.A, system.B
    if not digital:  # K = R⁻¹(B'P + N')
        assert np.allclose(cost.R @ K, B.T @ P + _N.T, atol=1e-10)
    else:
        assert np.allclose((cost.R + B.T @ P @ B) @ K, B.T @ P @ A + _N.T, atol=1e-10)


# --- cross terms ----------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module", params=[False, True], ids=["continuous", "digital"])
def cross_data(request):
    digital = request.param
    system = _plant(digital)
    return system, simulate_dataset(system, _cost(), _specs(digital), N=_N)


@pytest.mark.parametrize("method", ["oneshot", "utility-ls"])  # sdp: tests/sdp_cross_test.py
def test_a_cross_term_expert_is_recovered_with_cross(cross_data, method):
    system, ds = cross_data
    cost = _cost()
    r = quiet_fit(ds, method, cross=True)
    assert_cross_recovered(r, system, cost, _N)
    d = r.to_dict()
    assert np.allclose(d["N"], r.N) and d["x_ref"] is None and d["u_ref"] is None


@pytest.mark.parametrize("method", ["oneshot", "utility-ls", "sdp", "trajectory"])
def test_without_cross_the_fit_is_flagged_and_says_a_cross_term_explains_it(cross_data, method):
    _, ds = cross_data
    r = quiet_fit(ds, method)
    assert r.status == "not-certified" and r.N is None and r.to_dict()["N"] is None
    assert any("cross" in w and "certificate" in w for w in r.warnings)
    assert any("cross=True" in w and method in w for w in r.warnings)  # its own refit with the option passes


def test_a_plain_expert_gives_no_cross_hint_and_a_near_zero_N():
    sc = get_scenario("f16-nondiagonal")
    ds = simulate_dataset(sc.system, sc.cost, _SPECS)
    r = quiet_fit(ds, "utility-ls", cross=True)
    assert r.status == "certified"
    assert np.linalg.norm(r.N) <= 1e-8 * np.linalg.norm(sc.cost.S)
    plain = quiet_fit(ds, "utility-ls")
    assert not any("cross=True" in w for w in plain.warnings)
    assert plain.diagnostics["certificate"]["checks"]["operating-point"]["passed"] is True  # no false alarm


def test_the_least_norm_member_gives_the_expert_gain_and_no_larger_N():
    """Without utility the family is open; ``cross='minimal'`` returns the member of least ||N||."""
    sc = get_scenario("f16-nondiagonal")
    ds = simulate_dataset(sc.system, sc.cost, _SPECS, utility="none", N=_N)
    r = quiet_fit(ds, "oneshot", cross="minimal")
    K_true = cross_oracle(sc.system, sc.cost.S, sc.cost.R, _N)
    assert ioc.gain_error(ioc.lqr(sc.system, r.S, r.R, N=r.N)[0], K_true) <= 1e-6
    assert np.isclose(np.trace(r.R), 1.0)
    # the truth, scaled to trace(R) = 1, is a member: the least-norm one is no larger
    assert np.linalg.norm(r.N) <= np.linalg.norm(_N) / np.trace(sc.cost.R) * (1 + 1e-6)
    with pytest.raises(ioc.NotIdentifiableError, match="cross"):
        quiet_fit(ds, "oneshot", cross=True)


def test_forced_response_cross_expert_is_recovered():
    """Data simulated apart from ioc: python-control's closed loop under a probe, its own lqr gain."""
    sc = get_scenario("f16-nondiagonal")
    A, B, S, R = sc.system.A, sc.system.B, sc.cost.S, sc.cost.R
    K = control.lqr(A, B, S, R, _N)[0]
    t = np.linspace(0.0, 6.0, 601)
    parts = []
    for x0, probe in (((1.0, -0.5, 0.8), None), ((-0.4, 0.6, -0.3), _PROBE)):
        v = np.zeros((1, t.size)) if probe is None else np.asarray(probe(t, 1)).reshape(1, -1)
        resp = control.forced_response(control.ss(A - B @ K, B, np.eye(3), 0), t, v, X0=x0)
        X = resp.states.T
        U = -X @ K.T + v.T
        xi = np.einsum("ki,ij,kj->k", X, S, X) + 2 * np.einsum("ki,ij,kj->k", X, _N, U) + R[0, 0] * U[:, 0] ** 2
        parts.append(ioc.Trajectory(t, X, U, None if probe is None else v.T, xi))
    r = quiet_fit(ioc.Dataset(parts), "utility-ls", cross=True)
    assert np.linalg.norm(r.N - _N) <= 1e-6 * np.linalg.norm(_N)
    assert np.linalg.norm(r.S - S) <= 1e-6 * np.linalg.norm(S)


def test_the_trajectory_fit_recovers_a_cross_term_expert_from_a_cold_start(cross_data):
    """The NLP itself (not its convex start): from S = I, R = I, N = 0, python-control's gain with N to 1e-8."""
    system, ds = cross_data
    r = quiet_fit(ds, "trajectory", system, cross=True, warm_start=None)
    assert_cross_recovered(r, system, _cost(), _N)
    assert r.diagnostics["returned"] == "the fit's optimum"


def test_the_trajectory_fit_of_a_singular_block_stays_in_the_cone():
    """A cost whose block [[S, N], [N', R]] is singular: the answer on the cone's boundary, not outside it."""
    system = _plant(True)
    R = _cost().R
    S = np.diag([2.0, 1.0, 0.0]) + _N @ np.linalg.solve(R, _N.T)  # S - NR⁻¹N' of rank 2
    cost = ioc.QuadraticCost(S, R)
    r = quiet_fit(simulate_dataset(system, cost, _specs(True), N=_N), "trajectory", system, cross=True)
    assert_cross_recovered(r, system, cost, _N)


def test_the_trajectory_fit_states_the_family_a_free_N_leaves_open():
    """Without utility, as sdp: refused (exit 3) naming the family, or its least-||N|| member with a warning."""
    sc = get_scenario("f16-nondiagonal")
    ds = simulate_dataset(sc.system, sc.cost, _SPECS, utility="none", N=_N)
    with pytest.raises(ioc.NotIdentifiableError, match="cross") as info:
        quiet_fit(ds, "trajectory", sc.system, cross=True)
    assert info.value.dimension == undetermined_with_cross(3, 1)
    r = quiet_fit(ds, "trajectory", sc.system, cross="minimal")
    assert ioc.gain_error(r.K, cross_oracle(sc.system, sc.cost.S, sc.cost.R, _N)) <= 1e-8
    ref = quiet_fit(ds, "sdp", sc.system, cross="minimal")  # sdp's member (its LMI: tests/sdp_cross_test.py)
    assert np.linalg.norm(r.N / np.trace(r.R) - ref.N / np.trace(ref.R)) <= 1e-6 * max(np.linalg.norm(_N), 1.0)
    assert any("family" in w for w in r.warnings)


def test_hippocampal_recovers_a_cross_term_expert(cross_data):
    """The paper's iteration with 2x'Nu in its policy evaluation and batch LS: the robust mode's fixed point."""
    system, ds = cross_data
    r = quiet_fit(ds, "hippocampal", cross=True)
    assert_cross_recovered(r, system, _cost(), _N)


def test_hippocampal_fixed_step_iteration_takes_the_cross_term():
    """The paper's fixed step (alpha = 0.5, from S0 = I, R0 = 0.8, N = 0) converges to the cross-term cost."""
    system = _plant(False)
    r = quiet_fit(simulate_dataset(system, _cost(), _SPECS, N=_N), "hippocampal", cross=True, alpha=0.5)
    assert r.diagnostics["mode"] == "paper" and r.converged
    assert_cross_recovered(r, system, _cost(), _N)
    assert r.history["N"].shape[1:] == _N.shape


def test_hippocampal_states_what_a_cross_term_leaves_open():
    """Without utility a free N leaves a family (exit 3, its dimension named); cross='minimal' is refused by name."""
    sc = get_scenario("f16-nondiagonal")
    ds = simulate_dataset(sc.system, sc.cost, _SPECS, utility="none", N=_N)
    with pytest.raises(ioc.NotIdentifiableError, match="cross") as info:
        quiet_fit(ds, "hippocampal", cross=True)
    assert info.value.dimension == undetermined_with_cross(3, 1)
    with pytest.raises(ioc.InputError, match="minimal"):
        quiet_fit(simulate_dataset(sc.system, sc.cost, _SPECS, N=_N), "hippocampal", cross="minimal")


# --- operating points -----------------------------------------------------------------------------------------------

def _points(system):
    """A set-point (a steady state of the model), a sensor bias (x* alone) and an input bias (u* alone)."""
    A, B = system.A, system.B
    u_sp = np.array([0.5])
    x_sp = -np.linalg.solve(A - (np.eye(3) if system.dt is not None else 0.0), B @ u_sp)
    return {"set-point": (x_sp, u_sp), "sensor-bias": (np.array([0.3, -0.2, 0.1]), np.zeros(1)),
            "input-bias": (np.zeros(3), np.array([0.7]))}


@pytest.fixture(scope="module", params=[False, True], ids=["continuous", "digital"])
def offset_data(request):
    digital = request.param
    system = _plant(digital)
    return system, {name: (x, u, simulate_dataset(system, _cost(), _specs(digital), x_ref=x, u_ref=u))
                    for name, (x, u) in _points(system).items()}


@pytest.fixture(scope="module", params=[False, True], ids=["continuous", "digital"])
def cross_offset_data(request):
    digital = request.param
    system = _plant(digital)
    x_ref, u_ref = np.array([0.3, -0.2, 0.1]), np.array([0.5])
    return system, x_ref, u_ref, simulate_dataset(system, _cost(), _specs(digital), N=_N, x_ref=x_ref, u_ref=u_ref)


@pytest.mark.parametrize("method", ["oneshot", "utility-ls", "sdp", "hippocampal", "trajectory"])
def test_a_cross_term_expert_around_an_operating_point_is_recovered_with_both(cross_offset_data, method):
    # the utility's constant is estimated beside N's features: without them the probe's share of 2z'Nv
    # was read as a constant, and every method came back about 1 % off (flagged)
    system, x_ref, u_ref, ds = cross_offset_data
    cost = _cost()
    r = quiet_fit(ds, method, system if ioc.get_method(method).model_based else None, cross=True, offset=True)
    assert_cross_recovered(r, system, cost, _N)
    assert np.abs(r.x_ref - x_ref).max() <= 1e-8 and np.abs(r.u_ref - u_ref).max() <= 1e-8


def _shifted_closed_loop_oracle(system, ds, x_ref, u_ref, K):
    """The recorded inputs are those of the shifted closed loop ``u = u* - K (x - x*) + v``."""
    return max(float(np.abs(tr.U - (u_ref - (tr.X - x_ref) @ K.T + (0 if tr.V is None else tr.V))).max())
               for tr in ds)


@pytest.mark.parametrize("method", ["oneshot", "utility-ls", "sdp"])
def test_an_expert_around_an_operating_point_is_recovered_with_offset(offset_data, method):
    system, cases = offset_data
    cost = _cost()
    K = ioc.lqr(system, cost.S, cost.R)[0]
    for name, (x_ref, u_ref, ds) in cases.items():
        if method == "sdp" and name != "set-point":  # the model-based method once: on the model's steady state
            continue
        assert _shifted_closed_loop_oracle(system, ds, x_ref, u_ref, K) <= 1e-9  # the data are what they claim
        r = quiet_fit(ds, method, system if method == "sdp" else None, offset=True)
        assert r.status == "certified", (name, r.warnings)
        assert np.linalg.norm(r.S - cost.S) <= 1e-8 * np.linalg.norm(cost.S), name
        assert np.linalg.norm(r.R - cost.R) <= 1e-8 * np.linalg.norm(cost.R), name
        assert np.abs(r.x_ref - x_ref).max() <= 1e-8 and np.abs(r.u_ref - u_ref).max() <= 1e-8, name
        assert ioc.gain_error(r.K, K) <= 1e-8
        d = r.to_dict()
        assert np.allclose(d["x_ref"], x_ref, atol=1e-8) and np.allclose(d["u_ref"], u_ref, atol=1e-8)
        assert d["N"] is None


@pytest.mark.parametrize("method", ["oneshot", "utility-ls"])
def test_without_offset_the_fit_is_flagged_and_names_the_operating_point(offset_data, method):
    _, cases = offset_data
    x_ref, u_ref, ds = cases["sensor-bias"]
    r = quiet_fit(ds, method)
    assert r.status == "not-certified" and r.x_ref is None and r.to_dict()["x_ref"] is None
    hint = [w for w in r.warnings if "operating point" in w and "offset=True" in w]
    assert hint
    assert r.diagnostics["certificate"]["checks"]["operating-point"]["passed"] is False
    assert f"{x_ref[0]:.4g}" in hint[0]  # the point it would take, in the user's units


def test_a_plain_expert_fitted_with_offset_gets_a_zero_point():
    sc = get_scenario("f16-nondiagonal")
    ds = simulate_dataset(sc.system, sc.cost, _SPECS)
    r = quiet_fit(ds, "utility-ls", offset=True)
    assert r.status == "certified"
    assert np.abs(r.x_ref).max() <= 1e-8 and np.abs(r.u_ref).max() <= 1e-8


def test_the_operating_point_comes_back_with_its_uncertainty():
    sc = get_scenario("f16-nondiagonal")
    x_ref, u_ref = np.array([0.3, -0.2, 0.1]), np.array([0.2])
    ds = simulate_dataset(sc.system, sc.cost, _SPECS, noise=0.01, seed=3, x_ref=x_ref, u_ref=u_ref)
    r = quiet_fit(ds, "utility-ls", offset=True, uncertainty="linearized")
    u = r.uncertainty
    for key, truth in (("x_ref", x_ref), ("u_ref", u_ref)):
        assert np.all(u[f"{key}_std"] > 0)
        assert np.all(u[f"{key}_lower"] < getattr(r, key)) and np.all(getattr(r, key) < u[f"{key}_upper"])
        # the truth within a generous band of the stated error (a property, not one seed's draw)
        assert np.all(np.abs(getattr(r, key) - truth) <= 6 * u[f"{key}_std"] + 1e-9)
    assert "x_ref[0]" in str(r.summary())


def test_offset_with_streamed_statistics_is_an_input_error(tmp_path):
    with pytest.raises(ioc.InputError, match="offset"):
        ioc.fit(str(tmp_path / "none.csv"), "oneshot", backend="stream", offset=True)


# --- the command line -----------------------------------------------------------------------------------------------

def test_cli_offset_and_cross_flags_and_json_keys(capsys, tmp_path):
    import json

    sc = get_scenario("f16-nondiagonal")
    x_ref, u_ref = np.array([0.3, -0.2, 0.1]), np.zeros(1)
    for name, ds in (("offset", simulate_dataset(sc.system, sc.cost, _SPECS, x_ref=x_ref, u_ref=u_ref)),
                     ("cross", simulate_dataset(sc.system, sc.cost, _SPECS, N=_N))):
        path = tmp_path / f"{name}.csv"
        write_csv(ds, path)
        out = tmp_path / f"{name}.json"
        code, _, _ = run_cli(capsys, "fit", str(path), "--method", "utility-ls", f"--{name}", "--json", str(out),
                             "--quiet")
        assert code == 0
        d = json.loads(out.read_text())
        assert d["status"] == "certified"
        if name == "offset":
            assert np.allclose(d["x_ref"], x_ref, atol=1e-8) and d["N"] is None
        else:
            assert np.allclose(d["N"], _N, atol=1e-8) and d["x_ref"] is None and d["u_ref"] is None


def test_the_operating_point_estimate_is_within_its_stated_error():
    """The jackknife standard errors of the point cover its error at 1 % noise (no fit needed)."""
    from ioc.statistics.offset import operating_point

    sc = get_scenario("f16-nondiagonal")
    x_ref, u_ref = _points(sc.system)["set-point"]
    z = []
    for seed in range(3):
        ds = simulate_dataset(sc.system, sc.cost, _SPECS, noise=0.01, seed=seed, x_ref=x_ref, u_ref=u_ref)
        p = operating_point(ds)
        z.append(np.abs(np.concatenate([p.x - x_ref, p.u - u_ref])) / np.concatenate([p.x_std, p.u_std]))
    assert np.max(z) <= 6.0
    clean = operating_point(simulate_dataset(sc.system, sc.cost, _SPECS, noise=0.01, seed=0))
    assert clean.significance() <= 6.0  # a regulator to zero shows no point


def _long_probed():
    sc = get_scenario("f16-nondiagonal")
    probed = sc.specs[1]
    return simulate_dataset(sc.system, sc.cost, (sc.specs[0], TrajectorySpec(probed.x0, 400.0, probed.dt,
                                                                              probed.probe, name=probed.name)))


def test_the_operating_points_jackknife_is_the_delete_a_group_one_on_the_rows():
    """The point and its standard errors from the groups' triangular factors equal the plain delete-a-group
    jackknife of the two least squares on the rows themselves (issue 32: the factors spare the rows' copies)."""
    import ioc.statistics.offset as off

    ds = get_scenario("f16-nondiagonal").dataset(noise=0.01, seed=3)
    point = off.operating_point(ds)
    lin, _, gain, _ = off._rows(ds, 10, "auto")
    L, Z = np.vstack(lin), np.asarray(gain)
    n, m = ds.n, ds.m

    def solve(Lr, Zr):
        coef = np.linalg.lstsq(Zr[:, :n + 1], Zr[:, n + 1:], rcond=None)[0]
        K, c = -coef[:n].T, coef[n]
        theta = np.linalg.lstsq(Lr[:, :n + m + 1], Lr[:, n + m + 1:], rcond=None)[0]
        M = np.block([[theta[:n].T, theta[n:n + m].T], [K, np.eye(m)]])
        return np.linalg.solve(M, np.concatenate([-theta[n + m], c]))

    g = point.groups
    assert g == min(off.GROUPS, L.shape[0] // 4)
    ga, gb = np.array_split(np.arange(L.shape[0]), g), np.array_split(np.arange(Z.shape[0]), g)
    reps = np.array([solve(np.delete(L, a, axis=0), np.delete(Z, b, axis=0)) for a, b in zip(ga, gb)])
    std = np.sqrt((g - 1) / g * np.sum((reps - reps.mean(axis=0)) ** 2, axis=0))
    np.testing.assert_allclose(np.concatenate([point.x, point.u]), solve(L, Z), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(np.concatenate([point.x_std, point.u_std]), std, rtol=1e-6)


def test_the_operating_point_of_a_long_record_works_in_pieces(monkeypatch):
    # Working memory a few times the data, not the many copies of its rows a long record's fit held
    # (10^6 samples: 350 MB beside the data, issue 32); chunks made small so that a short record shows it.
    import tracemalloc

    import ioc.statistics.hold as hold
    import ioc.statistics.offset as off

    ds = _long_probed()
    monkeypatch.setattr(hold, "PIECE_SAMPLES", 256)
    monkeypatch.setattr(off, "CHUNK_WINDOWS", 64)
    size = sum(a.nbytes for tr in ds for a in (tr.t, tr.X, tr.U))
    tracemalloc.start()
    try:
        point = off.operating_point(ds)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 6 * size
    assert point.significance() < 5  # a plain expert: no operating point


@pytest.mark.parametrize("digital", [False, True], ids=["continuous", "digital"])
def test_a_given_system_makes_the_operating_point_more_precise(digital):
    """With A, B given, the window rows estimate the constant alone: exact on clean data, and at 1 % noise a
    smaller error and a smaller stated error than with A, B estimated, still covering the error."""
    from ioc.statistics.offset import operating_point

    system = _plant(digital)
    x_ref, u_ref = _points(system)["set-point"]
    clean = simulate_dataset(system, _cost(), _specs(digital), x_ref=x_ref, u_ref=u_ref)
    p = operating_point(clean, system=system)
    assert np.allclose(p.x, x_ref, atol=1e-8) and np.allclose(p.u, u_ref, atol=1e-8)
    err, std = {True: [], False: []}, {True: [], False: []}
    for seed in range(3):
        ds = simulate_dataset(system, _cost(), _specs(digital), noise=0.01, seed=seed, x_ref=x_ref, u_ref=u_ref)
        for given in (True, False):
            p = operating_point(ds, system=system if given else None)
            e, sd = np.concatenate([p.x - x_ref, p.u - u_ref]), np.concatenate([p.x_std, p.u_std])
            assert np.max(np.abs(e) / sd) <= 6.0
            err[given].append(np.linalg.norm(e))
            std[given].append(np.linalg.norm(sd))
    assert np.median(err[True]) < np.median(err[False]) and np.median(std[True]) < np.median(std[False])
    with pytest.raises(ioc.InputError, match="system"):
        operating_point(clean, system=_plant(not digital))


@pytest.mark.parametrize("method", ["utility-ls", "sdp"])
def test_a_cross_term_fit_states_the_spread_of_N(method):
    """The bootstrap resamples the cross term's utility rows too: N's stated error is of the size of its spread
    over independent noise draws (4 draws: a factor of 3 either way, outside the draws' own error)."""
    sc = get_scenario("f16-nondiagonal")
    specs = tuple(TrajectorySpec(x0, 4.0, 0.01, _PROBE if i % 2 else None, name=f"t{i}")
                  for i, x0 in enumerate([(1.0, -0.5, 0.8), (-0.4, 0.6, -0.3), (0.7, 0.2, -0.5), (0.3, -0.8, 0.4)]))
    Ns, stds = [], []
    for seed in range(4):
        ds = simulate_dataset(sc.system, sc.cost, specs, N=_N, noise=0.01, seed=seed)
        r = quiet_fit(ds, method, sc.system if method == "sdp" else None, cross=True, uncertainty="auto",
                       samples=20, certify=None)
        u = r.uncertainty
        assert u is not None and u["method"] == "bootstrap"
        assert np.all(np.isfinite(u["N_std"])) and np.all(u["N_std"] > 0)
        assert np.allclose(u["N_upper"] - u["N_lower"], 2 * 1.959964 * u["N_std"])
        Ns.append(r.N)
        stds.append(u["N_std"])
    spread, stated = np.linalg.norm(np.std(Ns, axis=0, ddof=1)), np.linalg.norm(np.mean(stds, axis=0))
    assert spread / 3 <= stated <= 3 * spread


def test_the_trajectory_fit_of_a_cross_term_states_the_spread_of_N():
    """Its bootstrap goes through sdp with the same cross term (the delta bootstrap): N gets a standard error."""
    sc = get_scenario("f16-nondiagonal")
    specs = tuple(TrajectorySpec(s.x0, 4.0, 0.01, s.probe, s.name) for s in _SPECS)
    ds = simulate_dataset(sc.system, sc.cost, specs, N=_N, noise=0.01, seed=1)
    r = quiet_fit(ds, "trajectory", sc.system, cross=True, uncertainty="auto", samples=10, certify=None)
    u = r.uncertainty
    assert u is not None and u["method"] == "bootstrap"
    assert np.all(np.isfinite(u["N_std"])) and np.all(u["N_std"] > 0)


def test_cli_cross_in_every_method_that_takes_a_system_or_not(capsys, tmp_path):
    import json

    sc = get_scenario("f16-nondiagonal")
    path = tmp_path / "cross.csv"
    write_csv(simulate_dataset(sc.system, sc.cost, _SPECS, N=_N), path)
    from ioc.data.formats.system import write_system

    write_system(sc.system, tmp_path / "system.json")
    out = tmp_path / "cross.json"
    code, _, _ = run_cli(capsys, "fit", str(path), "--method", "sdp", "--system", str(tmp_path / "system.json"),
                         "--cross", "--json", str(out), "--quiet")
    assert code == 0 and np.allclose(json.loads(out.read_text())["N"], _N, atol=1e-8)
    for method in ("hippocampal", "trajectory"):  # every method takes --cross
        out = tmp_path / f"{method}.json"
        code, _, err = run_cli(capsys, "fit", str(path), "--method", method, "--system", str(tmp_path / "system.json"),
                               "--cross", "--json", str(out), "--quiet")
        assert code == 0 and np.allclose(json.loads(out.read_text())["N"], _N, atol=1e-7), err


def test_a_cross_term_fits_gain_figure_is_calibrated_as_a_plain_fits():
    # the certificate's refits of a cross-term fit fit N again: held at the answer's N, the replicates
    # missed N's own error, the gain figure sat at 0.55 of its tolerance in the median (4 of 20 such fits
    # failed at level 0.01) against 0.37 for the plain model's fit of a plain expert on the same design
    sc = get_scenario("f16-nondiagonal")
    ratios = {}
    for cross in (False, True):
        figs = []
        for seed in range(100, 112):
            ds = simulate_dataset(sc.system, sc.cost, sc.specs, noise=0.01, seed=seed, N=_N if cross else None)
            c = quiet_fit(ds, "oneshot", cross=cross).certificate
            figs.append(c.gain_error / c.gain_tolerance)
        ratios[cross] = float(np.median(figs))
    assert ratios[True] <= 1.25 * ratios[False], ratios


def test_without_a_system_the_operating_point_is_the_likelihoods_and_costs_little():
    # without a system the windows' regression estimates A, B beside the point's constant: the cost fitted in
    # deviations from that point was 1.8× the plain expert's error (F-16 at 1 %); the likelihood's joint fit of
    # the point (mle) serves the model-free methods, within 1.5× (issue 33)
    sc = get_scenario("f16-nondiagonal")
    u_ref = np.array([0.5])
    x_ref = -np.linalg.solve(sc.system.A, sc.system.B @ u_ref)

    def data(seed, **kw):
        ds = simulate_dataset(sc.system, sc.cost, sc.specs, noise=0.01, seed=seed, **kw)
        return ioc.Dataset(ds.trajectories, None, dict(ds.meta), ds.dt)

    def err(r):
        return np.linalg.norm(r.S - sc.cost.S) / np.linalg.norm(sc.cost.S)

    plain, shifted = [], []
    for seed in range(4):
        plain.append(err(quiet_fit(data(seed), "oneshot")))
        r = quiet_fit(data(seed, x_ref=x_ref, u_ref=u_ref), "oneshot", offset=True)
        assert r.diagnostics["offset"]["point"] == "likelihood"
        std = np.concatenate([r.diagnostics["offset"]["x_ref_std"], r.diagnostics["offset"]["u_ref_std"]])
        assert np.all(np.abs(np.concatenate([r.x_ref - x_ref, r.u_ref - u_ref])) <= 5 * std)
        shifted.append(err(r))
    assert np.median(shifted) <= 1.5 * np.median(plain), (shifted, plain)
