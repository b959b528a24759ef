"""mle's intervals: the Fisher information as the bread of a cluster sandwich over runs of samples (issue 28, item 3).

The Fisher covariance trusts the noise model: a constant level per channel and, under AR(1) noise, the φ the
noise estimate reads. A misread φ (or a level that follows the signal) leaves it short; the sandwich's meat is the
whitened residuals' own, clustered over consecutive samples, so that it holds whatever is left correlated along
time or unequal between samples.
"""

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import ioc
from ioc.equations import likelihood as lk
from ioc.methods.mle import time_clusters

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))
import generators as gen  # noqa: E402


def _fit(ds, uncertainty):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ioc.fit(ds, "mle", uncertainty=uncertainty, certify=False, seed=0)


def _z(r, p):
    u = r.uncertainty
    iu, ju = np.triu_indices(p.n), np.triu_indices(p.m)
    err = np.r_[(r.S - p.S)[iu], (r.R - p.R)[ju]]
    std = np.r_[np.asarray(u["S_std"])[iu], np.asarray(u["R_std"])[ju]]
    low = np.r_[np.asarray(u["S_lower"])[iu], np.asarray(u["R_lower"])[ju]]
    high = np.r_[np.asarray(u["S_upper"])[iu], np.asarray(u["R_upper"])[ju]]
    truth = np.r_[p.S[iu], p.R[ju]]
    return err / std, (low <= truth) & (truth <= high)


def _redraws(generator, plant, design, seed, kind, draws):
    p = gen.plant(plant, seed)
    trajs, dt = gen.clean_data(generator, p, design, seed)
    for d in range(draws):
        noisy = gen.add_noise(trajs, kind, 0.01, gen.rng_for("mle-sandwich-test", generator, kind, d))
        yield gen.to_dataset(noisy, dt), p


@pytest.mark.parametrize("kind", ["ar1", "proportional"])
@pytest.mark.parametrize("generator", ["ioc-sim", "pc-foh-fine"])
def test_intervals_cover_over_redraws(generator, kind):
    # AR(1) at φ = 0.9, which the noise estimate reads at 0.82-0.91, and a level that follows the signal: the
    # inverse information alone covered 0.87 and 0.82 on the sweep's designs; over redraws of one design the
    # sandwich's errors are about one std in size and its intervals cover
    z, covered = [], []
    for ds, p in _redraws(generator, "two-mass", "three-short", 1, kind, 4):
        zi, ci = _z(_fit(ds, "auto"), p)
        z.append(zi)
        covered.append(ci)
    z, covered = np.concatenate(z), np.concatenate(covered)
    assert 0.4 < np.mean(z ** 2) < 1.8, np.mean(z ** 2)
    assert np.mean(covered) >= 0.85, np.mean(covered)


def test_the_sandwich_agrees_with_the_information_on_white_noise():
    # where the model holds both estimate the same covariance: the sandwich's meat is then the information itself
    ds, _, p = gen.well_specified("ioc-sim", "two-mass", "three-short", "white", 0.01, 1)
    auto, fisher = _fit(ds, "auto"), _fit(ds, "fisher")
    ratio = np.asarray(auto.uncertainty["S_std"]) / np.asarray(fisher.uncertainty["S_std"])
    assert 0.8 < np.median(ratio) < 1.2, ratio
    assert auto.uncertainty["method"] == fisher.uncertainty["method"] == "fisher"
    np.testing.assert_array_equal(auto.S, fisher.S)  # the same answer: only its uncertainty differs


def test_influences_are_a_least_squares_sandwich():
    # a linear least squares through the same function: its influences' sandwich is HC0 / CR2's, known in closed
    # form; with one row per cluster and no leverage correction it is White's estimator exactly
    rng = np.random.default_rng(5)
    rows, p = 400, 3
    X = rng.standard_normal((rows, p))
    e = rng.standard_normal(rows) * (1 + np.abs(X[:, 0]))
    lay = lk.Layout(1, 1, 0, False)  # vech S, vech R: two cost parameters; a third column as nuisance
    J = X[:, :lay.cost.stop + 1]
    beta = np.linalg.lstsq(J, e, rcond=None)[0]
    r = e - J @ beta
    theta = np.ones(J.shape[1])
    rows_if = lk.information_influences(J, np.ones(rows), lay, theta, r, np.arange(rows), leverage=0.0)
    bread = np.linalg.inv(J.T @ J)
    white = bread @ (J.T * r ** 2) @ J @ bread
    np.testing.assert_allclose(rows_if.T @ rows_if, white[:lay.cost.stop, :lay.cost.stop], rtol=1e-9)
    # and CR2 at ½ over single rows is HC2: each residual over √(1 - h)
    h = np.einsum("ij,jk,ik->i", J, bread, J)
    rows2 = lk.information_influences(J, np.ones(rows), lay, theta, r, np.arange(rows), leverage=0.5)
    hc2 = bread @ (J.T * (r ** 2 / (1 - h))) @ J @ bread
    np.testing.assert_allclose(rows2.T @ rows2, hc2[:lay.cost.stop, :lay.cost.stop], rtol=1e-9)


def test_clusters_are_runs_of_samples_with_every_channel():
    ds, _, _ = gen.well_specified("ioc-sim", "two-mass", "three-short", "white", 0.01, 1)
    des = lk.design(ds)
    g = time_clusters(des, 10)
    assert g.size == lk.observations(des).size
    # every row of a cluster is one of 10 consecutive samples of one trajectory, every channel of them together
    time = np.concatenate([np.r_[np.tile(np.arange(tr.X.shape[0]), des.n + des.m), tr.rows] for tr in des.tracks])
    track = np.concatenate([np.full(tr.X.shape[0] * (des.n + des.m) + tr.rows.size, i)
                            for i, tr in enumerate(des.tracks)])
    for c in np.unique(g):
        sel = g == c
        assert np.ptp(time[sel]) < 10 and np.ptp(track[sel]) == 0
        assert sel.sum() >= (des.n + des.m) * np.unique(time[sel]).size



def test_the_sandwich_is_built_only_where_it_is_asked_for_and_the_same_when_asked_later():
    # uncertainty="auto" alone reads it: a fit without it leaves it out (1.1-1.4 times the certified fit's CPU), and
    # asking for it after the fit builds the sandwich the fit would have built, to the bit
    from dataclasses import replace

    from ioc.assess.uncertainty import estimate_uncertainty
    from ioc.data.scaling import Scaling
    from ioc.data.simulate import TrajectorySpec
    from ioc.methods.problem import Problem

    system = ioc.LinearSystem([[0.0, 1.0], [-1.0, -0.3]], [[0.0], [1.0]])
    probe = ioc.SinusoidProbe((0.7, 1.9, 4.3), (1.0, 0.7, 0.4), seed=1)
    specs = (TrajectorySpec((1.0, -0.5), 2.0, 0.02), TrajectorySpec((-0.5, 0.5), 2.0, 0.02, probe))
    ds = ioc.simulate_dataset(system, ioc.QuadraticCost([[2.0, 0.3], [0.3, 1.0]], [[0.5]]), specs, noise=0.01, seed=4)
    spec = ioc.get_method("mle")
    start = {"S0": [[1.0, 0.0], [0.0, 1.0]], "R0": [[1.0]]}  # no convex start: the solve alone
    plain = Problem("mle", ds, system, spec.validate(start), Scaling.identity(ds.n, ds.m), seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        left = spec.solve(plain)
        asked = spec.solve(replace(plain, uncertainty="auto"))
    assert "sandwich" not in left.extras
    assert asked.extras["sandwich"]["clusters"] > 1
    np.testing.assert_array_equal(left.S, asked.S)
    late = estimate_uncertainty(plain, left, spec, "auto")
    now = estimate_uncertainty(plain, asked, spec, "auto")
    for key in ("S_std", "R_std", "K_std", "P_std"):
        np.testing.assert_array_equal(late[key], now[key])
    # and the sandwich is what "auto" states: not the inverse information's errors
    assert not np.array_equal(now["S_std"], estimate_uncertainty(plain, left, spec, "fisher")["S_std"])
