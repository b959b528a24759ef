"""Numerical robustness: other units, near-singular regressors, very short and long data."""

import dataclasses

import numpy as np
import pytest

import ioc
from ioc.core.linalg import relative_error
from ioc.data.simulate import SinusoidProbe
from ioc.methods import method_names

OPTIONS = {"hippocampal": {"alpha": "auto"}}  # the paper's fixed α = 0.5 is not unit-free (see README)


def _in_units(ds, system, cx):
    """The same experiment with the states measured in other units: x_new = cx · x."""
    trajs = [ioc.Trajectory(tr.t, tr.X * cx, tr.U, tr.V, tr.xi, name=tr.name) for tr in ds]
    return ioc.Dataset(tuple(trajs)), ioc.LinearSystem(system.A, system.B * cx)


@pytest.mark.parametrize("cx", [1e-6, 1e6])
@pytest.mark.parametrize("method", method_names())
def test_other_units_give_the_correspondingly_scaled_cost(method, cx):
    sc = ioc.get_scenario("f16-nondiagonal")
    ds, system = _in_units(sc.dataset(), sc.system, cx)
    res = ioc.fit(ds, method, system, **OPTIONS.get(method, {}))
    assert relative_error(res.S, sc.cost.S / cx ** 2) <= 1e-6
    assert relative_error(res.R, sc.cost.R) <= 1e-6
    assert ioc.gain_error(res.K, sc.truth()["K"] / cx) <= 1e-6


def _weak_probe(amplitude, noise=0.0):
    sc = ioc.get_scenario("f16-nondiagonal-expert-utility")
    specs = list(sc.specs)
    p = specs[1].probe
    specs[1] = dataclasses.replace(specs[1], probe=SinusoidProbe(p.frequencies, np.asarray(p.amplitudes) * amplitude,
                                                                 p.seed))
    return dataclasses.replace(sc, specs=tuple(specs)).dataset(noise=noise)


def test_weak_probe_warns_only_when_the_data_error_makes_it_matter():
    # noise-free: a 1e-4 probe gives a condition above 1e6, but the data's own error (quadrature,
    # ~1e-10 relative) times it is far below 1 %: the answer is accurate, and no warning is given
    sc = ioc.get_scenario("f16-nondiagonal")
    res = ioc.fit(_weak_probe(1e-4), "oneshot")
    assert res.diagnostics["persistent_excitation"]["condition"] > 1e6
    assert relative_error(res.S, sc.cost.S) < 1e-5 and not any("near-singular" in w for w in res.warnings)
    # with 1 % noise the same weak probe cannot support the answer: refused, or returned with a warning
    noisy = _weak_probe(1e-2, noise=0.01)
    try:
        res = ioc.fit(noisy, "oneshot")
    except ioc.NotIdentifiableError:
        return
    assert res.warnings and (not res.success or any("(condition number " in w or "roughly" in w for w in res.warnings))


def test_vanishing_probe_is_refused_not_answered():
    for method in ("oneshot", "hippocampal"):
        with pytest.raises(ioc.NotPersistentlyExcitingError, match="rank 8 of 9"):
            ioc.fit(_weak_probe(1e-6), method)


def test_very_short_dataset_is_refused_cleanly():
    sc = ioc.get_scenario("f16-nondiagonal")
    short = ioc.Dataset(tuple(ioc.Trajectory(tr.t[:21], tr.X[:21], tr.U[:21], None if tr.V is None else tr.V[:21],
                                             tr.xi[:21], name=tr.name) for tr in sc.dataset()))
    for method in ("oneshot", "hippocampal", "utility-ls"):
        try:
            res = ioc.fit(short, method)
        except ioc.NotIdentifiableError as exc:  # the refusal names what is missing
            assert "rank" in str(exc) or "family" in str(exc) or "unknowns" in str(exc)
        else:  # or the few samples do determine it: then the answer must be right
            assert relative_error(res.S, sc.cost.S) <= 1e-5, method


def test_long_dataset():
    sc = ioc.get_scenario("f16-nondiagonal-expert-utility")
    specs = tuple(dataclasses.replace(s, duration=1000.0) for s in sc.specs)  # 2 × 10⁵ samples
    ds = dataclasses.replace(sc, specs=specs).dataset()
    assert ds.n_samples == 200_002
    res = ioc.fit(ds, "oneshot")
    assert relative_error(res.S, sc.cost.S) <= 1e-6
