"""A system known only as well as the data check it: the stated precision holds its error (issue 34).

The data's own least-squares ``[A B]`` (the window rows, one step at a time in discrete time) is
biased by their noise; the system check corrects for that bias and allows for what is left, so a
file off by about that much passes it. The stated precision then holds what such a file does to the
answer, and with ``system="identify"`` it holds the identified system's own spread and bias. Every
expected value is the simulated truth (the scenario's own system and cost).
"""

import dataclasses

import numpy as np
import pytest
from conftest import run_cli

import ioc
from ioc.core.linalg import relative_error
from ioc.data.simulate import zero_order_hold


@pytest.fixture(scope="module")
def digital_f16():
    """The F-16 under a 100 Hz digital controller (dlqr on the zero-order-hold plant), 10 s trajectories."""
    base = ioc.get_scenario("f16-nondiagonal")
    return dataclasses.replace(base, system=zero_order_hold(base.system, 0.01),
                               specs=tuple(dataclasses.replace(s, duration=10.0) for s in base.specs))


def _error(r, cost):
    return max(relative_error(r.S, cost.S), relative_error(r.R, cost.R))


def test_a_file_the_system_check_cannot_tell_from_the_plant_is_within_the_stated_precision(digital_f16):
    # A_d - I (the dynamics of one step) off entrywise by 3 %: about the bias of the data's one-step estimate at
    # 1 % noise. Whatever the check decides, an unflagged answer is within three times its stated precision
    # (comparisons/silent_wrong.py's rule); before, two of these files came back certified 11-12 % off with a
    # precision of 3 %.
    sc = digital_f16
    ds = sc.dataset(seed=0, noise=0.01)
    A, eye = sc.system.A, np.eye(sc.system.n)
    for k in (2, 3):
        wrong = eye + (A - eye) * (1 + 0.03 * np.random.default_rng(k).standard_normal(A.shape))
        r = ioc.fit(ds, "sdp", ioc.LinearSystem(wrong, sc.system.B, sc.system.dt))
        stated = max(r.certificate.precision.values())
        assert not r.success or _error(r, sc.cost) <= 3 * stated, (k, _error(r, sc.cost), stated)


def test_the_precision_says_how_much_of_it_is_the_systems(digital_f16):
    sc = digital_f16
    r = ioc.fit(sc.dataset(seed=1, noise=0.01), "sdp", sc.system)
    exact = r.diagnostics["certificate"]["precision_system_exact"]
    assert set(exact) == {"S", "R"}
    assert all(r.certificate.precision[k] >= exact[k] for k in exact)
    assert _error(r, sc.cost) <= 3 * max(r.certificate.precision.values())
    # noise-free, the system is checked to rounding: nothing to add
    clean = ioc.fit(sc.dataset(seed=1), "sdp", sc.system)
    assert max(clean.certificate.precision.values()) < 1e-6
    assert _error(clean, sc.cost) < 1e-6


def test_identified_systems_spread_is_in_the_precision(digital_f16):
    # system="identify" at 1 % noise: the answer's error against the precision it states, over seeds. With the
    # system held exact the precision was a third to a half of the error (median error / precision 2.6).
    sc = digital_f16
    ratios = []
    for seed in range(3):
        r = ioc.fit(sc.dataset(seed=seed, noise=0.01), "sdp", "identify")
        ratios.append(relative_error(r.S, sc.cost.S) / r.certificate.precision["S"])
        exact = r.diagnostics["certificate"].get("precision_system_exact")
        assert exact is None or exact["S"] <= r.certificate.precision["S"]
    assert np.median(ratios) <= 1.5, ratios


def test_compare_takes_system_identify(capsys):
    sc = ioc.get_scenario("f16-nondiagonal")
    comp = ioc.compare(sc.dataset(), ["sdp", "oneshot"], system="identify", truth=sc.truth(), uncertainty=None)
    assert [row.status for row in comp.rows] == ["ok", "ok"]
    assert relative_error(np.hstack([comp.system.A, comp.system.B]), np.hstack([sc.system.A, sc.system.B])) < 1e-6
    assert all(row.gain_error is not None and row.gain_error < 1e-5 for row in comp.rows)
    assert all(row.result.diagnostics["system"]["source"] == "identified" for row in comp.rows)
    with pytest.raises(ioc.InputError, match="identify"):
        ioc.compare(sc.dataset(), ["sdp"], system="identified")
    code, out, err = run_cli(capsys, "compare", "f16-nondiagonal", "--methods", "sdp", "--system", "identify",
                             "--quiet")
    assert code == 0, err
    assert "sdp" in out


def test_identified_systems_spread_is_in_the_intervals(digital_f16):
    # the linearized uncertainty (sdp: the block jackknife) identifies the system again in every refit; with it
    # held fixed, 4 of 12 entries of S were inside their 95 % intervals on these two seeds
    sc = digital_f16
    inside = []
    for seed in (0, 2):
        r = ioc.fit(sc.dataset(seed=seed, noise=0.01), "sdp", "identify", uncertainty="linearized")
        z = np.abs(r.S - sc.cost.S) / np.asarray(r.uncertainty["S_std"])
        inside.extend(z[np.triu_indices(3)] < 1.96)
    assert np.mean(inside) >= 0.75, inside
