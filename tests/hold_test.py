"""The input hold (docs/design.md §4.7): its detection, its exact rules and the ``hold=`` contract.

Random plants, costs and probes drawn by hypothesis; the data made by independent simulators —
python-control's ``forced_response`` of the closed loop on the sample grid (a first-order-held
probe), scipy's ``solve_ivp`` one sample interval at a time with a zero-order-held input (a
digital controller) or a first-order-held probe, and ioc's own simulator (smooth) — so that no
property rests on one solver's path or on one seed.
"""

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_error_line, run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ioc
from ioc.errors import InputError
from ioc.statistics.hold import HoldRegressions, dataset_hold

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))
import generators as gen  # noqa: E402  (the sweep's held-input simulator, shared)

settings.register_profile("ci", max_examples=6, deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("nightly", max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

DT = 0.01


@st.composite
def plants(draw):
    """``(A, B, S, R, K, frequencies)``: a random stable plant with a random cost and its LQR gain."""
    from scipy.linalg import solve_continuous_are

    n = draw(st.integers(2, 4))
    m = draw(st.integers(1, 2))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 31)))
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    A -= (np.linalg.eigvals(A).real.max() + rng.uniform(0.2, 1.0)) * np.eye(n)
    B = rng.standard_normal((n, m))
    L = rng.standard_normal((n, n))
    S = L @ L.T / n + 0.1 * np.eye(n)
    G = rng.standard_normal((m, m))
    R = G @ G.T / m + 0.5 * np.eye(m)
    P = solve_continuous_are(A, B, S, R)
    K = np.linalg.solve(R, B.T @ P)
    freqs = np.geomspace(0.5, 8.0, n + 2) * rng.uniform(0.9, 1.1, n + 2)
    phases = rng.uniform(0, 2 * np.pi, (2, freqs.size, m))
    x0 = rng.standard_normal((2, n))
    return A, B, S, R, K, freqs, phases, x0


def _probe(freqs, phases, t):
    return np.sin(t[:, None, None] * freqs[None, :, None] + phases[None]).sum(axis=1) / np.sqrt(freqs.size)


def _dataset(case, generator, duration=5.0, noise=0.0, kind="white", seed=0):
    """Two probed trajectories of ``duration`` s (utility on every sample) made by ``generator``."""
    A, B, S, R, K, freqs, phases, x0 = case
    n, m = B.shape
    t = np.arange(int(round(duration / DT)) + 1) * DT
    trajs = []
    for i in range(2):
        V = _probe(freqs, phases[i], t)
        if generator.startswith("forced_response"):  # "forced_response/r": on a grid r times finer, then sampled
            import control

            r = int(generator.partition("/")[2] or 1)
            tf = np.arange((t.size - 1) * r + 1) * (DT / r)
            loop = control.ss(A - B @ K, B, np.vstack([np.eye(n), -K]), np.vstack([np.zeros((n, m)), np.eye(m)]))
            Y = np.asarray(control.forced_response(loop, tf, _probe(freqs, phases[i], tf).T, x0[i]).outputs)
            Y = Y.reshape(n + m, -1).T[::r]
            X, U = Y[:, :n], Y[:, n:]
        elif generator in ("ivp-zoh", "ivp-foh"):
            X, U = gen.held_ivp(A, B, K, x0[i], t, V, generator[-3:])
        else:  # ioc's own simulator: smooth sinusoidal probe, continuous feedback
            probe = ioc.SinusoidProbe(tuple(freqs), np.full((freqs.size, m), 1 / np.sqrt(freqs.size)),
                                      phases=phases[i])
            tr = ioc.simulate_trajectory(ioc.LinearSystem(A, B), ioc.QuadraticCost(S, R), x0[i], t, probe)
            X, U, V = tr.X, tr.U, tr.V
        xi = np.einsum("ki,ij,kj->k", X, S, X) + np.einsum("ki,ij,kj->k", U, R, U)
        if noise:
            rng = np.random.default_rng([seed, i])
            X, U, xi = (_noisy(Y, noise, kind, rng) for Y in (X, U, xi[:, None]))
            xi = xi[:, 0]
        trajs.append(ioc.Trajectory(t, X, U, V, xi, name=f"t{i}"))
    return ioc.Dataset(trajs)


def _noisy(Y, level, kind, rng):
    e = rng.standard_normal(Y.shape)
    if kind == "ar1":  # stationary AR(1), φ = 0.9, unit variance: the filter started from a stationary draw
        from scipy.signal import lfilter

        e = lfilter([np.sqrt(1 - 0.81)], [1, -0.9], e, axis=0, zi=0.9 * rng.standard_normal((1, Y.shape[1])))[0]
    return Y + level * np.sqrt(np.mean(Y ** 2, axis=0)) * e


def _rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


# --------------------------------------------------------------------------------------------
# detection
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("generator, hold", [("forced_response", "foh"), ("ivp-foh", "foh"), ("ivp-zoh", "zoh"),
                                             ("ioc", "smooth")])
@given(case=plants())
def test_auto_recognises_the_hold_of_noise_free_data(case, generator, hold):
    _, info = dataset_hold(_dataset(case, generator, duration=3.0))
    assert info["hold"] == hold, info
    assert info["requested"] == "auto" and info["how"].startswith("from the data")


@given(case=plants(), r=st.sampled_from([4, 8, 16]))
def test_a_hold_finer_than_the_samples_is_smooth_with_its_share_measured(case, r):
    """A probe linear between points r times finer than the samples: 1/r² of a first-order hold's effect."""
    ds = _dataset(case, f"forced_response/{r}")
    _, info = dataset_hold(ds)
    assert info["hold"] == "smooth", info
    assert abs(info["subsample"] * r ** 2 - 1) < 0.25, info
    result = ioc.fit(ds, "oneshot")
    assert _rel(result.S, case[2]) < 1e-6 and result.success, result.message


@pytest.mark.parametrize("level, kind", [(1e-3, "white"), (1e-2, "white"), (1e-2, "ar1")])
@given(case=plants())
def test_noise_never_makes_a_smooth_input_look_held(case, level, kind):
    _, info = dataset_hold(_dataset(case, "ioc", noise=level, kind=kind))
    assert info["hold"] == "smooth", info


@given(case=plants())
def test_a_zero_order_hold_shows_through_small_noise(case):
    _, info = dataset_hold(_dataset(case, "ivp-zoh", noise=1e-3))
    assert info["hold"] == "zoh", info


@given(case=plants(), data=st.data())
def test_regressions_do_not_depend_on_how_a_trajectory_is_cut(case, data):
    ds = _dataset(case, "forced_response", duration=2.0)
    n, m = ds.n, ds.m
    whole, pieces = HoldRegressions(n, m, 64), HoldRegressions(n, m, 64)
    for i, tr in enumerate(ds):
        whole.begin(i)
        whole.add(tr.t, tr.X, tr.U, tr.V)
        whole.end()
        cuts = sorted(set(data.draw(st.lists(st.integers(1, tr.k - 1), max_size=6))))
        pieces.begin(i)
        for a, b in zip([0, *cuts], [*cuts, tr.k]):
            pieces.add(tr.t[a:b], tr.X[a:b], tr.U[a:b], tr.V[a:b])
        pieces.end()
    for key in whole.ident:
        np.testing.assert_allclose(np.abs(pieces.ident[key].factor), np.abs(whole.ident[key].factor), rtol=1e-9,
                                   atol=1e-12)
    assert sorted(whole.detect) == sorted(pieces.detect)
    for key, f in whole.detect.items():
        np.testing.assert_allclose(np.abs(pieces.detect[key].factor), np.abs(f.factor), rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------------------------
# the exact rules and the fits
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("generator", ["forced_response", "ivp-zoh"])
@given(case=plants())
def test_held_rules_integrate_the_held_input_exactly(case, generator):
    """The hold's window integrals against ∫ of the same closed loop simulated 32x finer."""
    A, B, S, R, K, freqs, phases, x0 = case
    ds = _dataset(case, generator, duration=1.0)
    moments = ioc.window_moments(ds, window=10)
    assert moments.rule == ("foh" if generator == "forced_response" else "zoh")
    fine = 32
    n, m = B.shape
    tr = ds[0]
    tf = np.linspace(0.0, tr.t[-1], (tr.k - 1) * fine + 1)
    V = _probe(freqs, phases[0], tr.t)
    if generator == "forced_response":
        import control

        loop = control.ss(A - B @ K, B, np.vstack([np.eye(n), -K]), np.vstack([np.zeros((n, m)), np.eye(m)]))
        vf = np.column_stack([np.interp(tf, tr.t, V[:, j]) for j in range(m)])
        Y = np.asarray(control.forced_response(loop, tf, vf.T, x0[0]).outputs).reshape(n + m, -1).T
        Xf, Uf = Y[:, :n], Y[:, n:]
    else:  # the plant from each sample with the sample's input held
        from scipy.linalg import expm

        M = np.zeros((n + m, n + m))
        M[:n, :n], M[:n, n:] = A, B
        Phi = np.array([expm(M * s * DT / fine) for s in range(fine + 1)])[:, :n]
        Z = np.hstack([tr.X[:-1], tr.U[:-1]])
        Xf = np.einsum("sab,kb->ksa", Phi, Z)  # (intervals, fine + 1, n)
        Uf = np.repeat(tr.U[:-1, None], fine + 1, axis=1)
    w = (tr.k - 1) // 10
    if generator == "forced_response":
        idx = np.arange(w * 10)[:, None] * fine + np.arange(fine + 1)[None]
        Xf, Uf = Xf[idx], Uf[idx]
    c = np.ones(fine + 1)
    c[1:-1:2], c[2:-1:2] = 4.0, 2.0
    c *= DT / fine / 3
    Ixx = np.einsum("j,kja,kjb->kab", c, Xf[:w * 10], Xf[:w * 10]).reshape(w, 10, n, n).sum(axis=1)
    Ixu = np.einsum("j,kja,kjb->kab", c, Xf[:w * 10], Uf[:w * 10]).reshape(w, 10, n, m).sum(axis=1)
    mine = moments.trajectory == 0
    assert _rel(moments.Ixx[mine], Ixx) < 1e-9
    assert _rel(moments.Ixu[mine], Ixu) < 1e-9


@pytest.mark.parametrize("method", ["oneshot", "utility-ls"])
@given(case=plants(), seed=st.integers(0, 1000))
def test_forced_response_data_fit_and_certify_at_their_answer(case, method, seed):
    A, B, S, R, K, *_ = case
    result = ioc.fit(_dataset(case, "forced_response"), method, seed=seed)
    assert result.diagnostics["hold"]["hold"] == "foh"
    assert _rel(result.S, S) < 1e-8 and _rel(result.R, R) < 1e-8
    assert result.success, result.message


@given(case=plants())
def test_zero_order_held_data_fit_with_the_hold_found(case):
    A, B, S, R, K, *_ = case
    ds = _dataset(case, "ivp-zoh")
    result = ioc.fit(ds, "oneshot")
    assert result.diagnostics["hold"]["hold"] == "zoh"
    assert _rel(result.S, S) < 1e-8 and result.success, result.message
    smooth = ioc.fit(ds, "oneshot", hold="smooth")  # the held input integrated as if smooth is caught
    assert smooth.diagnostics["hold"] == {"hold": "smooth", "requested": "smooth", "how": "as requested"}
    assert not smooth.success


# --------------------------------------------------------------------------------------------
# the contract
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def f16():
    return ioc.get_scenario("f16-nondiagonal").dataset()


@pytest.mark.parametrize("bad", ["linear", "FOH", "", None, 1, "auto "])
def test_a_bad_hold_is_an_input_error_naming_it(f16, bad):
    with pytest.raises(InputError, match="hold must be one of") as exc:
        ioc.fit(f16, "oneshot", hold=bad)
    assert repr(bad) in str(exc.value)
    with pytest.raises(InputError, match=repr(bad).replace("(", r"\(")):
        ioc.window_moments(f16, hold=bad)


def test_discrete_data_hold_their_input(f16):
    sc = ioc.get_scenario("dc-servo-200hz")
    ds = sc.dataset()
    for hold in ("smooth", "foh"):
        with pytest.raises(InputError, match="discrete-time"):
            ioc.fit(ds, "oneshot", hold=hold)
    result = ioc.fit(ds, "oneshot", hold="zoh")
    assert result.diagnostics["hold"]["hold"] == "zoh"
    assert ioc.fit(ds, "oneshot").diagnostics["hold"]["hold"] == "zoh"


def test_every_continuous_result_reports_its_hold(f16):
    sc = ioc.get_scenario("f16-nondiagonal")
    for method in ("oneshot", "sdp", "utility-ls"):
        hold = ioc.fit(f16, method, sc.system if method == "sdp" else None).diagnostics["hold"]
        assert hold["hold"] == "smooth" and hold["requested"] == "auto" and hold["how"]
    forced = ioc.fit(f16, "oneshot", hold="foh").diagnostics["hold"]
    assert forced == {"hold": "foh", "requested": "foh", "how": "as requested"}


def test_cli_hold(tmp_path, capsys, f16):
    from ioc.io import write_csv

    data = tmp_path / "d.csv"
    write_csv(f16, data)
    code, _, err = run_cli(capsys, "fit", data, "--method", "oneshot", "--hold", "bogus")
    assert code == 2 and "bogus" in err
    assert_one_error_line(err)
    out = tmp_path / "r.json"
    code, _, err = run_cli(capsys, "fit", data, "--method", "oneshot", "--hold", "zoh", "--json", out, "--quiet")
    assert code == 0, err
    import json

    assert json.loads(out.read_text())["diagnostics"]["hold"]["hold"] == "zoh"


def test_streamed_statistics_decide_the_same_hold(tmp_path):
    from scipy.linalg import solve_continuous_are

    from ioc.io import write_csv
    from ioc.statistics.streamed import stream_statistics

    rng = np.random.default_rng(5)
    A, B = np.array([[-1.0, 1.0], [0.0, -2.0]]), np.array([[0.0], [1.0]])
    S, R = np.diag([2.0, 1.0]), np.array([[0.5]])
    K = np.linalg.solve(R, B.T @ solve_continuous_are(A, B, S, R))
    case = (A, B, S, R, K, np.array([0.7, 2.1, 5.3, 7.9]), rng.uniform(0, 6, (2, 4, 1)), rng.standard_normal((2, 2)))
    path = tmp_path / "d.csv"
    write_csv(_dataset(case, "forced_response"), path)
    memory = ioc.fit(path, "oneshot")
    streamed = ioc.fit(path, "oneshot", backend="stream")
    assert memory.diagnostics["hold"]["hold"] == streamed.diagnostics["hold"]["hold"] == "foh"
    np.testing.assert_allclose(streamed.S, memory.S, rtol=1e-9)
    assert streamed.success
    with pytest.raises(InputError, match="hold"):
        ioc.fit(stream_statistics(path, hold="smooth", progress=False), "oneshot", hold="foh")


def test_stiff_plant_in_raw_units_shows_its_first_order_hold():
    # a quarter-car (wheel mode at 70 rad/s, ‖A‖ ≈ 4600 in SI units) simulated by python-control's
    # forced_response at 1 ms: the hold is recognised and the noise-free data certify at the exact cost
    import control

    ms, mu, ks, kt, cs = 250.0, 35.0, 16000.0, 160000.0, 1000.0
    A = np.array([[0, 1, 0, 0], [-ks / ms, -cs / ms, ks / ms, cs / ms], [0, 0, 0, 1],
                  [ks / mu, cs / mu, -(ks + kt) / mu, -cs / mu]])
    B = np.array([[0.0], [1 / ms], [0.0], [-1 / mu]])
    Q, R = np.diag([1e3, 1.0, 1e2, 1.0]), np.array([[1e-4]])
    K = control.lqr(A, B, Q, R)[0]
    loop = control.ss(A - B @ K, B, np.eye(4), 0)
    t = np.linspace(0.0, 2.0, 2001)
    trajectories = []
    for i, (x0, phase) in enumerate((([0.05, 0.0, 0.01, 0.0], 0.3), ([-0.02, 0.3, 0.0, -1.0], 1.7))):
        v = sum(a * np.sin(w * t + phase * w) for a, w in ((40.0, 7.0), (25.0, 23.0), (15.0, 61.0)))
        X = control.forced_response(loop, t, v, X0=x0).states.T
        U = (v - K @ X.T).T
        xi = np.einsum("ki,ij,kj->k", X, Q, X) + np.einsum("ki,ij,kj->k", U, R, U)
        trajectories.append(ioc.Trajectory(t, X, U, v[:, None], xi, name=f"run{i}"))
    r = ioc.fit(ioc.Dataset(trajectories), "oneshot")
    assert r.diagnostics["hold"]["hold"] == "foh"
    assert r.certificate.passed
    assert np.linalg.norm(r.S - Q) <= 1e-8 * np.linalg.norm(Q)


def test_the_hold_detection_of_a_long_trajectory_works_in_pieces(monkeypatch):
    # Its working memory is a piece's, not the trajectory's (a 10^6-sample fit held 240 MB of rows), and the
    # decision is the one of the whole trajectory at once (issue 32).
    import tracemalloc

    import ioc.statistics.hold as hold
    from ioc.data.simulate import TrajectorySpec

    scenario = ioc.get_scenario("f16-nondiagonal")
    probed = scenario.specs[1]
    spec = TrajectorySpec(probed.x0, 200.0, probed.dt, probed.probe, name=probed.name)
    long = ioc.simulate_dataset(scenario.system, scenario.cost, (spec,))
    whole = dataset_hold(long)
    monkeypatch.setattr(hold, "PIECE_SAMPLES", 256)
    tr = long[0]
    size = sum(a.nbytes for a in (tr.t, tr.X, tr.U, tr.V))
    tracemalloc.start()
    try:
        pieces = dataset_hold(long)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < size
    assert pieces[1]["hold"] == whole[1]["hold"]
    assert (pieces[0] is None) == (whole[0] is None)
