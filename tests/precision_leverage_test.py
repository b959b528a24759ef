"""The precision's deleted-group replicates carry each group's leverage (issue 28: calibrated trust).

Down-weighting a group of a least squares by a small step moves the estimate by the plain influence
``(X'X)⁻¹X_g'e_g``, whose variance is short by ``1 - h`` for a group of leverage ``h``; the
certificate's refits instead see the group's utility rows down-weighted with their targets moved so that
the utility regression moves by its CR2 influence, ``(X'X)⁻¹X_g'(I - H_g)^-½ e_g`` (docs/design.md §4.5).
"""

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import ioc

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))
import generators as gen  # noqa: E402


def _regression(rng, p=4, targets=1):
    sizes = rng.integers(4, 12, size=9)
    X = rng.standard_normal((sizes.sum(), p)) * np.geomspace(1, 30, p)
    X[:sizes[0]] *= 8.0  # one group of high leverage
    Y = X @ rng.standard_normal((p, targets)) + rng.standard_normal((X.shape[0], targets))
    return X, Y, sizes


def test_weighted_rows_move_the_least_squares_by_minus_step_times_the_cr2_influence():
    # the factor-space rows refitted against Bell and McCaffrey's influence on the raw rows (a different computation)
    from scipy.linalg import sqrtm

    from ioc.assess.jackknife import leverage_weighted_rows
    from ioc.core.qr import qr_factor
    from ioc.statistics.blocks import BlockFactors

    X, Y, sizes = _regression(np.random.default_rng(1), targets=2)
    p = X.shape[1]
    rows = np.hstack([X, Y])
    edges = np.r_[0, np.cumsum(sizes)]
    blocks = [qr_factor(rows[a:b], rows.shape[1]) for a, b in zip(edges[:-1], edges[1:])]
    factor = BlockFactors(blocks, qr_factor(rows, rows.shape[1]), sizes)
    groups = [[0, 1], [2], [3, 4, 5], [6, 7, 8]]
    step = 0.1
    moved = leverage_weighted_rows(factor, groups, p, step)
    G = np.linalg.inv(X.T @ X)
    b = G @ X.T @ Y
    plain_short = []
    for idx, Z in zip(groups, moved):
        sel = np.concatenate([np.arange(edges[i], edges[i + 1]) for i in idx])
        rest = np.setdiff1d(np.arange(X.shape[0]), sel)
        Xg, eg = X[sel], Y[sel] - X[sel] @ b
        H = Xg @ G @ Xg.T
        cr2 = G @ Xg.T @ np.real(sqrtm(np.linalg.inv(np.eye(sel.size) - H))) @ eg
        both = np.vstack([rows[rest], Z])
        refit = np.linalg.lstsq(both[:, :p], both[:, p:], rcond=None)[0]
        np.testing.assert_allclose(refit - b, -step * cr2, rtol=1e-8, atol=1e-12)
        # the down-weighted group's move, for comparison: the plain influence, short by the leverage
        w = np.ones(X.shape[0])
        w[sel] = 1.0 - step
        down = np.linalg.lstsq(X * np.sqrt(w)[:, None], Y * np.sqrt(w)[:, None], rcond=None)[0]
        plain_short.append(np.linalg.norm(Xg @ (down - b)) < np.linalg.norm(Xg @ (refit - b)))
    assert plain_short[0]  # the high-leverage group's own fit moves less when it is down-weighted


def test_sdp_precision_covers_its_error_where_a_few_groups_carry_the_excitation():
    # three short trajectories with noise proportional to the signal: each trajectory's start carries most of
    # its excitation and of its noise, so a few groups have a high leverage. The stated precision is a standard
    # error: over draws, the RMS of error / precision is 1 when calibrated (3.1 here with the plain down-weighted
    # groups, whose spread is short by the leverage)
    z = []
    for seed in range(6):
        ds, system, p = gen.well_specified("ioc-sim", "f16", "three-short", "proportional", 0.01, seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = ioc.fit(ds, "sdp", system=system, seed=seed)
        assert r.certificate.passed
        z.append(np.linalg.norm(r.S - p.S) / np.linalg.norm(p.S) / r.certificate.precision["S"])
    assert np.sqrt(np.mean(np.square(z))) < 2.0, z


@pytest.mark.parametrize("generator,plant,design,kind,seed", [("ioc-sim", "two-mass", "three-short", "white", 0),
                                                             ("scipy-ivp", "two-mass", "own", "proportional", 2)])
def test_sdp_replicates_give_the_cr2_sandwich_of_its_own_weighted_least_squares(generator, plant, design, kind, seed):
    # with the gain given, sdp is a weighted least squares of the gain condition (1) and the utility rows, with S
    # eliminated through (2): its replicates' spread must be that least squares' CR2 cluster sandwich over the
    # certificate's groups, each group's leverage taken in the whole weighted design (computed here from the block
    # rows with Bell and McCaffrey's formula). The utility regression's leverage alone is larger (the gain
    # condition determines part of the cost): 0.93-1.08 of this sandwich instead of 1
    from scipy.linalg import sqrtm

    from ioc.assess.certificate import certify
    from ioc.assess.jackknife import group_blocks, influence_covariance
    from ioc.core.linalg import equilibrate, unvech, vech, vech_size
    from ioc.data.scaling import Scaling
    from ioc.equations.optimality import model_based_map, reduced_map
    from ioc.methods import get_method
    from ioc.methods.problem import Problem

    ds, system, p = gen.well_specified(generator, plant, design, kind, 0.01, seed)
    K = ioc.lqr(system, p.S, p.R)[0]
    spec = get_method("sdp")
    opts = dict(spec.validate({"gain": K}), window=None, gain_estimator="ls")
    problem = Problem("sdp", ds, system, opts, Scaling.identity(p.n, p.m))
    result = spec.solve(problem)
    cert = certify(problem, result, spec)
    assert result.diagnostics["mode"] == "exact"
    # the precision is stated against the cost beneath the answer (precision_size); the spread is the answer's
    spread = np.sqrt((cert.precision["S"] / cert.precision_size.get("S", 1.0)) ** 2 - cert.precision_bias["S"] ** 2)

    st, n, m = problem.statistics(), p.n, p.m
    pn = vech_size(n)
    mbm = model_based_map(system, K, st.utility.total)
    Mr, _, T = reduced_map(mbm, n, m)  # the rows (1) and (3) on φ = [vech P, vech R]
    util = slice(mbm.groups[0].start - pn, mbm.groups[0].stop - pn)
    w = equilibrate(Mr, groups=[util], capped=[slice(0, m * n)])[0]  # sdp's row weights (its exact mode)
    A = Mr * w[:, None]
    N = np.linalg.inv(A.T @ A)
    L = mbm.scaling.theta_factor()[pn:, None] * T[pn:]  # [vech S, vech R] = L φ
    theta = np.r_[vech(result.S), vech(result.R)]
    index, stratum = group_blocks(st)
    moves = []
    for idx in index:
        Z = np.vstack([st.utility.blocks[i] for i in idx])  # [Fx, Fu, -ξ] of the group (an orthogonal transform)
        X, e = w[util.start] * Z[:, :-1] @ L, w[util.start] * (-Z[:, -1] - Z[:, :-1] @ theta)
        H = X @ N @ X.T
        assert np.linalg.eigvalsh(H).max() < 0.99  # below the clipping of the certificate's leverage
        cr2 = L @ (N @ X.T @ np.real(sqrtm(np.linalg.inv(np.eye(len(e)) - H))) @ e)
        moves.append(unvech(cr2[:pn], n).ravel())
    cov, _ = influence_covariance(np.array(moves), stratum)
    np.testing.assert_allclose(spread, np.sqrt(np.trace(cov)) / np.linalg.norm(result.S), rtol=1e-6)
