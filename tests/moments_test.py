import numpy as np
import pytest

import ioc
from ioc.core.linalg import qr_reduce, svec_coeff, unvech, vech


def _exp_dataset(t):
    x = np.exp(-t)[:, None] * np.array([[1.0, 2.0]])
    u = np.exp(-2 * t)[:, None]
    return ioc.Dataset.of(ioc.Trajectory(t, x, u))


def _closed_form(a, b):
    """∫ x x' and ∫ x u' over [a, b] for x = e^{-t} (1, 2), u = e^{-2t}."""
    ixx = ((np.exp(-2 * a) - np.exp(-2 * b)) / 2)[:, None, None] * np.array([[1.0, 2.0], [2.0, 4.0]])[None]
    ixu = ((np.exp(-3 * a) - np.exp(-3 * b)) / 3)[:, None, None] * np.array([[1.0], [2.0]])[None]
    return ixx, ixu


def test_simpson_matches_closed_form_integrals():
    t = np.linspace(0, 2, 201)
    mo = ioc.window_moments(_exp_dataset(t), window=10)
    assert mo.rule == "simpson" and mo.count == 20
    a, b = t[0:200:10], t[10::10]
    ixx, ixu = _closed_form(a, b)
    # composite Simpson: relative error ≈ (c h)⁴/180 for e^{-ct}; c = 3, h = 0.01 gives 4.5e-9
    np.testing.assert_allclose(mo.Ixx, ixx, rtol=1e-8)
    np.testing.assert_allclose(mo.Ixu, ixu, rtol=1e-8)
    xa, xb = np.exp(-a)[:, None] * [1, 2], np.exp(-b)[:, None] * [1, 2]
    np.testing.assert_allclose(mo.dxx, np.einsum("wi,wj->wij", xb, xb) - np.einsum("wi,wj->wij", xa, xa), rtol=1e-12)


def test_trapezoid_on_nonuniform_sampling_converges_at_second_order():
    errs = []
    for k in (100, 200):
        base = np.linspace(0, 1, k + 1)
        t = base + 0.3 / k * np.sin(7 * base) * (base > 0) * (base < 1)
        mo = ioc.window_moments(_exp_dataset(t), window=4, rule="trapezoid")
        assert mo.rule == "trapezoid"
        a, b = t[0:k - k % 4:4][: mo.count], t[4::4][: mo.count]
        ixx, _ = _closed_form(a, b)
        errs.append(np.abs(mo.Ixx - ixx).max() / np.abs(ixx).max())
    assert errs[0] < 1e-3
    assert 3.0 < errs[0] / errs[1] < 5.0  # h² convergence


def test_vectorised_moments_equal_a_naive_loop():
    ds = ioc.get_scenario("two-mass-mimo").dataset()
    mo = ioc.window_moments(ds, window=6)
    tr, L = ds[1], 6
    w = int(np.flatnonzero(mo.trajectory == 1)[3])
    j = w - int(np.flatnonzero(mo.trajectory == 1)[0])
    sl = slice(j * L, j * L + L + 1)
    h = tr.t[1] - tr.t[0]
    c = h / 3 * np.array([1, 4, 2, 4, 2, 4, 1])
    X, U = tr.X[sl], tr.U[sl]
    np.testing.assert_allclose(mo.Ixx[w], sum(ci * np.outer(x, x) for ci, x in zip(c, X)), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(mo.Ixu[w], sum(ci * np.outer(x, u) for ci, x, u in zip(c, X, U)), rtol=1e-12, atol=1e-15)
    assert mo.exploratory[w]


def test_cubic_rule_on_nonuniform_sampling_converges_at_fourth_order():
    errs = []
    for k in (100, 200):
        base = np.linspace(0, 1, k + 1)
        t = base + 0.3 / k * np.sin(7 * base) * (base > 0) * (base < 1)
        mo = ioc.window_moments(_exp_dataset(t), window=4)
        assert mo.rule == "cubic"
        a, b = t[0:k - k % 4:4][: mo.count], t[4::4][: mo.count]
        ixx, _ = _closed_form(a, b)
        errs.append(np.abs(mo.Ixx - ixx).max() / np.abs(ixx).max())
    assert errs[0] < 1e-7
    assert 12.0 < errs[0] / errs[1] < 20.0  # h⁴ convergence


def test_quadrature_error_estimates_match_the_true_error():
    """The alternative rule of the same order, scaled, estimates each rule's error (docs/design.md §4.5)."""
    from ioc.statistics.moments import alternative_rule, choose_rule, segment_features

    base = np.linspace(0, 2, 201)
    for t, expected in ((base, "simpson"), (base + 0.003 * np.sin(37 * base) * (base > 0) * (base < 2), "cubic")):
        tr = _exp_dataset(t)[0]
        rule = choose_rule(tr, 10, "auto", False)
        alt, factor, exact = alternative_rule(rule, 10)
        assert exact
        assert rule == expected
        out = segment_features(tr.t, tr.X, tr.U, 10, (rule, alt), 0, 20)
        a, b = t[0:200:10], t[10::10]
        ixx = _closed_form(a, b)[0][:, 0, 0]          # the (1, 1) entry: svec column 2 of the features
        err = out[rule][0][:, 3] - ixx
        est = factor * (out[alt][0][:, 3] - out[rule][0][:, 3])
        ratio = est / err
        assert np.all((ratio > 0.5) & (ratio < 3.0)), ratio


def test_boole_rule_is_the_default_for_a_window_of_eight_and_its_error_is_estimated():
    """Boole's rule (sixth order) and its estimate by Boole's at twice the step (factor 1/63)."""
    from ioc.statistics.moments import alternative_rule, choose_rule, segment_features

    errs = []
    for k in (48, 96):
        t = np.linspace(0, 2, k + 1)
        tr = _exp_dataset(t)[0]
        rule = choose_rule(tr, 8, "auto", False)
        alt, factor, exact = alternative_rule(rule, 8)
        assert (rule, alt, exact) == ("boole", "boole2", True)
        w = k // 8
        out = segment_features(tr.t, tr.X, tr.U, 8, (rule, alt), 0, w)
        ixx = _closed_form(t[0:k:8], t[8::8])[0][:, 0, 0]
        err = out[rule][0][:, 3] - ixx
        est = factor * (out[alt][0][:, 3] - out[rule][0][:, 3])
        assert np.all((est / err > 0.8) & (est / err < 1.25)), est / err
        errs.append(np.abs(err).max() / np.abs(ixx).max())
    assert errs[0] < 1e-8
    assert 40.0 < errs[0] / errs[1] < 90.0  # h⁶ convergence (64)
    assert ioc.window_moments(_exp_dataset(np.linspace(0, 2, 201)), window=8).rule == "boole"
    assert ioc.window_moments(_exp_dataset(np.linspace(0, 2, 201)), window=12).rule == "simpson"


def test_boole_rule_on_request_is_checked():
    ds = ioc.get_scenario("f16-diagonal").dataset()
    assert ioc.window_moments(ds, window=12, rule="boole").rule == "boole"
    with pytest.raises(ioc.InputError, match="multiple of 4"):
        ioc.window_moments(ds, window=10, rule="boole")
    with pytest.raises(ioc.InputError, match="rule must be one of"):
        ioc.window_moments(ds, window=10, rule="gauss")


def test_odd_window_uses_the_cubic_rule_and_options_are_checked():
    ds = ioc.get_scenario("f16-diagonal").dataset()
    assert ioc.window_moments(ds, window=5).rule == "cubic"
    with pytest.raises(ioc.InputError, match="window"):
        ioc.window_moments(ds, window=1)
    with pytest.raises(ioc.InputError, match="Simpson"):
        ioc.window_moments(ds, window=5, rule="simpson")
    with pytest.raises(ioc.InputError, match="fewer than one window"):
        ioc.window_moments(ds, window=5000)


def test_features_give_the_window_equations():
    ds = ioc.get_scenario("f16-nondiagonal").dataset()
    mo = ioc.window_moments(ds)
    F = mo.features()
    P = ioc.get_scenario("f16-nondiagonal").truth()["P"]
    np.testing.assert_allclose(F[:, :6] @ vech(P), np.einsum("wij,ij->w", mo.dxx, P), rtol=1e-12, atol=1e-14)
    Rf = mo.reduced()
    c = np.random.default_rng(0).standard_normal(F.shape[1])
    np.testing.assert_allclose(np.linalg.norm(Rf @ c), np.linalg.norm(F @ c), rtol=1e-10)


def test_linalg_helpers_round_trip(rng):
    M = rng.standard_normal((4, 4))
    M = M + M.T
    np.testing.assert_array_equal(unvech(vech(M)), M)
    X = rng.standard_normal((4, 4))
    X = X + X.T
    assert np.isclose(svec_coeff(X) @ vech(M), np.sum(X * M))
    rows = rng.standard_normal((1000, 5))
    Rf = qr_reduce([rows[:300], rows[300:]])
    np.testing.assert_allclose(Rf.T @ Rf, rows.T @ rows, rtol=1e-10)


def test_utility_rows_reproduce_the_stage_cost():
    sc = ioc.get_scenario("two-mass-mimo")
    ur = ioc.utility_rows(sc.dataset())
    theta = np.concatenate([vech(sc.cost.S), vech(sc.cost.R)])
    np.testing.assert_allclose(ur.matrix() @ theta, ur.xi, rtol=1e-10)
    assert ur.exploratory.any() and (~ur.exploratory).any()


@pytest.mark.parametrize("rule", ["simpson", "trapezoid", "cubic"])
def test_segment_features_leave_no_reference_cycle(rule):
    # A cycle holding a chunk's arrays is freed only when the collector next runs, which arrays do not
    # trigger: a 10^6-row streamed fit held 150 MB of them (issue 32).
    import gc

    from ioc.statistics.moments import segment_features

    tr = ioc.get_scenario("f16-nondiagonal").dataset()[1]
    gc.collect()
    gc.disable()
    gc.set_debug(gc.DEBUG_SAVEALL)  # what the collector finds unreachable is kept in gc.garbage to look at
    try:
        out = segment_features(tr.t, tr.X, tr.U, 10, (rule,), 0, 50)
        gc.collect()
        # other threads of the test session may leave garbage of their own meanwhile: only this call's counts
        left = [g for g in gc.garbage if getattr(g, "__qualname__", "").startswith("segment_features.")]
        assert not left
    finally:
        gc.set_debug(0)
        gc.garbage.clear()
        gc.enable()
    F, lin = out[rule]
    assert F.shape[0] == lin.shape[0] == 50


def test_noise_factor_size_hardly_moves_with_the_seed_on_a_short_record():
    # What the noise puts along a direction (‖windows_noise v‖) decides identifiability; on a short
    # record one fresh-noise draw moved it by ±12-29 % with the seed (the median direction ±19 %).
    from ioc.statistics.blocks import compute_statistics

    ds = ioc.get_scenario("f16-nondiagonal").dataset(noise=0.01)
    short = ioc.Dataset(tuple(ioc.Trajectory(tr.t[:120], tr.X[:120], tr.U[:120],
                                             None if tr.V is None else tr.V[:120],
                                             None if tr.xi is None else tr.xi[:120], name=tr.name) for tr in ds))
    stats = [compute_statistics(short, seed=seed) for seed in range(8)]
    V = np.linalg.svd(stats[0].windows.total)[2].T
    sizes = np.array([np.linalg.norm(st.windows_noise @ V, axis=0) for st in stats])
    spread = sizes.std(axis=0) / sizes.mean(axis=0)
    assert np.median(spread) < 0.1
