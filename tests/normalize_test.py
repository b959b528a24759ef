"""Internal unit normalisation: the maps between units agree with the forward oracle."""

import numpy as np

import ioc
from ioc.data.scaling import Scaling
from ioc.result import IOCResult


def _rescaled(ds, sx, su):
    trajs = [ioc.Trajectory(tr.t, tr.X * sx, tr.U * su, None if tr.V is None else tr.V * su, tr.xi, name=tr.name)
             for tr in ds]
    return ioc.Dataset(tuple(trajs))


def test_scaled_units_agree_with_lqr_in_those_units():
    sc = ioc.get_scenario("two-mass-mimo")
    ds = _rescaled(sc.dataset(), np.array([1e6, 1e6, 1e-5, 1.0]), np.array([1e-4, 1.0]))
    scaling = Scaling.decades(ds)
    assert not scaling.is_identity
    # the same physical system in the data's units, then in the scaled units
    Dx, Du = np.diag([1e6, 1e6, 1e-5, 1.0]), np.diag([1e-4, 1.0])
    sys_data = ioc.LinearSystem(Dx @ sc.system.A @ np.linalg.inv(Dx), Dx @ sc.system.B @ np.linalg.inv(Du))
    S_data = np.linalg.inv(Dx) @ sc.cost.S @ np.linalg.inv(Dx)
    R_data = np.linalg.inv(Du) @ sc.cost.R @ np.linalg.inv(Du)
    K_data, P_data = ioc.lqr(sys_data, S_data, R_data)
    K_s, P_s = ioc.lqr(scaling.system(sys_data), scaling.state_weight(S_data), scaling.input_weight(R_data))
    np.testing.assert_allclose(scaling.gain(K_s, inverse=True), K_data, rtol=1e-8)
    np.testing.assert_allclose(scaling.state_weight(P_s, inverse=True), P_data, rtol=1e-8)
    np.testing.assert_allclose(ioc.estimate_gain(scaling.dataset(ds)), K_s, rtol=1e-7)


def test_well_scaled_data_are_left_alone():
    assert Scaling.decades(ioc.get_scenario("f16-nondiagonal").dataset()).is_identity


def test_pipeline_maps_options_and_results_back(monkeypatch):
    import ioc.methods as registry
    from ioc.methods import options as opt

    seen = {}

    def solve(problem):
        seen["S0"], seen["R0"] = problem.options["S0"], problem.options["R0"]
        seen["X"] = problem.dataset[0].X
        n, m = problem.n, problem.m
        return IOCResult("fake", np.eye(n), np.eye(m), np.eye(n), np.ones((m, n)),
                         history={"S": np.stack([np.eye(n)] * 2)})

    fake = registry.Method("fake", "a test method", model_based=False, needs_probe=False, options=(opt.S0, opt.R0),
                           solve=solve)
    real = registry.get_method
    lookup = lambda name: fake if name == "fake" else real(name)  # noqa: E731
    monkeypatch.setattr(registry, "get_method", lookup)
    monkeypatch.setattr(ioc.pipeline, "get_method", lookup)  # where ioc.fit looks it up
    ds = _rescaled(ioc.get_scenario("f16-diagonal").dataset(), 1e6, 1.0)
    res = ioc.fit(ds, "fake", S0=np.eye(3), R0=np.eye(1), certify=False)  # the certificate refits with other S0
    sc = Scaling.decades(ds)
    np.testing.assert_array_equal(sc.dx, 1e5)  # RMS of the states is ~3e5: the nearest decade
    assert np.abs(seen["X"]).max() <= 100
    np.testing.assert_allclose(seen["S0"], 1e10 / sc.c * np.eye(3))
    np.testing.assert_allclose(res.S, sc.c * 1e-10 * np.eye(3))
    np.testing.assert_allclose(res.history["S"][-1], res.S)
    np.testing.assert_allclose(res.K, 1e-5 * np.ones((1, 3)))
    assert "scaling" in res.diagnostics
