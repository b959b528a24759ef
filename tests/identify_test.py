"""``system="identify"`` / ``--system identify``: the model-based methods on the data's own [A B] (issue 34).

The estimate is the least squares of the window rows that the certificate's system check compares a
given system with. Every expected value here is the simulated truth (the scenario's own system and
cost); nothing is hard-coded.
"""

import json

import numpy as np
import pytest
from conftest import assert_one_error_line, run_cli

import ioc
from ioc.core.linalg import relative_error
from ioc.data.scenarios import random_scenario
from ioc.equations.likelihood import identified_system
from ioc.statistics.blocks import compute_statistics


def _off(diag_system, system):
    AB = np.hstack([np.array(diag_system["A"]), np.array(diag_system["B"])])
    return relative_error(AB, np.hstack([system.A, system.B]))


@pytest.fixture(scope="module")
def f16():
    sc = ioc.get_scenario("f16-nondiagonal")
    return sc, sc.dataset()


@pytest.mark.parametrize("method", ["sdp", "trajectory"])
def test_identified_system_is_stated_and_the_fit_is_right(f16, method):
    sc, ds = f16
    r = ioc.fit(ds, method, "identify")
    d = r.diagnostics["system"]
    assert d["source"] == "identified" and d["dt"] is None
    assert _off(d, sc.system) < 1e-6  # noise-free: the estimate is the plant to quadrature
    assert r.success
    assert max(relative_error(r.S, sc.cost.S), relative_error(r.R, sc.cost.R)) < 1e-5


def test_identified_system_is_in_the_users_units():
    # the input recorded in units 1000 times larger (u / 1e3: B x 1e3, R x 1e6): the fit rescales it inside,
    # the statement is in the data's units
    sc = random_scenario(3, 1, 0)
    ds = ioc.Dataset([ioc.Trajectory(t.t, t.X, 1e-3 * t.U, None if t.V is None else 1e-3 * t.V, t.xi, t.name)
                      for t in sc.dataset()])
    assert np.sqrt(np.mean(np.concatenate([t.U for t in ds]) ** 2)) < 1e-2  # outside [1e-2, 1e2]: rescaled
    r = ioc.fit(ds, "sdp", "identify")
    assert "scaling" in r.diagnostics  # the fit ran in scaled units
    assert _off(r.diagnostics["system"], ioc.LinearSystem(sc.system.A, 1e3 * sc.system.B)) < 1e-6
    assert relative_error(r.R, 1e6 * sc.cost.R) < 1e-5 and relative_error(r.S, sc.cost.S) < 1e-5


def test_a_wrong_file_is_flagged_with_the_offer_and_identify_is_right():
    # the reproducer: A scaled elementwise by 1 + 0.05 N(0, 1), 0.2 % noise
    sc = ioc.get_scenario("f16-nondiagonal")
    ds = sc.dataset(seed=0, noise=0.002)
    A = sc.system.A * (1 + 0.05 * np.random.default_rng(100).standard_normal(sc.system.A.shape))
    wrong = ioc.fit(ds, "sdp", ioc.LinearSystem(A, sc.system.B))
    assert not wrong.success
    assert any("does not match the data" in w and "identify" in w for w in wrong.warnings), wrong.warnings
    right = ioc.fit(ds, "sdp", "identify")
    assert right.success
    err = max(relative_error(right.S, sc.cost.S), relative_error(right.R, sc.cost.R))
    assert err < max(0.05, 3 * max(right.certificate.precision.values()))


def test_identify_needs_probed_data_and_other_strings_are_errors(f16):
    sc, ds = f16
    expert = ioc.Dataset([t for t in ds if t.V is None])  # the input is -K x on every window: B is not determined
    with pytest.raises(ioc.InputError, match="identify"):
        ioc.fit(expert, "sdp", "identify")
    with pytest.raises(ioc.InputError, match="identify"):
        ioc.fit(ds, "sdp", "identified")
    with pytest.raises(ioc.InputError, match="identify"):
        ioc.fit(None, "sdp", "identify", gain=sc.truth()["K"])


def test_cli_system_identify(tmp_path, f16, capsys):
    from ioc.io import write_csv

    sc, ds = f16
    write_csv(ds, tmp_path / "d.csv")
    code, out, err = run_cli(capsys, "fit", tmp_path / "d.csv", "--method", "sdp", "--system", "identify",
                             "--json", tmp_path / "r.json")
    assert code == 0, err
    d = json.loads((tmp_path / "r.json").read_text())["diagnostics"]["system"]
    assert d["source"] == "identified" and _off(d, sc.system) < 1e-6
    expert = ioc.Dataset([t for t in ds if t.V is None])
    write_csv(expert, tmp_path / "e.csv")
    code, out, err = run_cli(capsys, "fit", tmp_path / "e.csv", "--method", "sdp", "--system", "identify")
    assert code == 2
    assert_one_error_line(err)


def test_identified_system_is_corrected_for_its_errors_in_variables_bias():
    # One-step least squares on noisy states is biased by about the dynamics' own size at 1 % noise: on the
    # 200 Hz servo sdp with system="identify" was 38-56 % off (the true system given: 0.4-0.7 %).
    sc = ioc.get_scenario("dc-servo-200hz")
    truth = sc.truth()
    rng = np.random.default_rng()
    ratios = []
    for seed in rng.integers(0, 10_000, size=4):
        ds = sc.dataset(int(seed), noise=0.01)
        r = ioc.fit(ds, "sdp", system="identify", certify=False)
        assert relative_error(r.S, truth["S"]) < 0.15
        A_id = np.asarray(r.diagnostics["system"]["A"])
        plain = identified_system(compute_statistics(ds, seed=0))
        ratios.append(relative_error(A_id, sc.system.A) / relative_error(plain.A, sc.system.A))
    # the corrected estimate is closer to the truth than the plain least squares: a property of the estimator,
    # not of every draw (the ratio's median is 0.12 over 200 seeds, at most 0.48 there; a fresh clone drew 1.12)
    assert np.median(ratios) < 0.5, ratios
