"""Work shared instead of repeated (issue 32): each shared result equals the one computed on its own.

- the gain and utility factors are read off the policy and specification factors' columns;
- the certificate's operating-point check reads its rows from the statistics;
- the one-shot fixed-point system is kept per gain;
- the certificate's cheaper computations (trajectory fit: the window rows left undeleted, the whitened cluster
  influences; the groups' HC2 influences, the batched factors of unlike widths, the back substitution) give the
  reference computations' numbers.
"""

import numpy as np
import pytest

import ioc
from ioc.data.simulate import simulate_dataset
from ioc.equations import bellman
from ioc.statistics import offset
from ioc.statistics.blocks import compute_statistics


def _noisy(name, seed=3):
    sc = ioc.get_scenario(name)
    return simulate_dataset(sc.system, sc.cost, sc.specs, noise=0.01, seed=seed)


def _same_gram(R1, R2, rtol=1e-12):
    """``R1'R1 == R2'R2`` to ``rtol`` of its size (a factor is unique only up to its rank)."""
    G1, G2 = R1.T @ R1, R2.T @ R2
    assert np.abs(G1 - G2).max() <= rtol * np.abs(G1).max()


@pytest.mark.parametrize("name", ["f16-nondiagonal", "two-mass-100hz"])
def test_gain_and_utility_factors_are_those_of_their_own_rows(name):
    ds = _noisy(name)
    st = compute_statistics(ds)
    # the rows themselves, stacked: [X, U - V] on every sample, [vech-features of x, of u, -xi] where measured
    Z = np.vstack([np.hstack([tr.X, tr.U if tr.V is None else tr.U - tr.V]) for tr in ds])
    _same_gram(st.gain.total, np.linalg.qr(Z, mode="r"))
    assert st.gain.count == Z.shape[0]
    rows = []
    for tr in ds:
        if tr.xi is None:
            continue
        keep = np.isfinite(tr.xi)
        X, U = tr.X[keep], tr.U[keep]
        fx = [X[:, i] * X[:, j] for i in range(ds.n) for j in range(i, ds.n)]
        fu = [U[:, i] * U[:, j] for i in range(ds.m) for j in range(i, ds.m)]
        rows.append(np.column_stack(fx + fu + [-tr.xi[keep]]))
    F = np.vstack(rows)
    # vech features weight the off-diagonal products by 2: compare the Gram in those units
    w = np.concatenate([[1.0 if i == j else 2.0 for i in range(ds.n) for j in range(i, ds.n)],
                        [1.0 if i == j else 2.0 for i in range(ds.m) for j in range(i, ds.m)], [1.0]])
    _same_gram(st.utility.total, np.linalg.qr(F * w, mode="r"))
    assert st.utility.count == F.shape[0]
    # with fresh noise and with it negated: the gain (utility) columns of the policy (specification) rows
    n, m, du = ds.n, ds.m, st.utility.d
    gain_cols = np.r_[0:n, 2 * n + m:2 * (n + m)]
    util_cols = np.r_[0:du - 1, st.specification.d - 1]
    for derived, source, cols in (("gain_noise", "policy_renoised", gain_cols),
                                  ("gain_antithetic", "policy_antithetic", gain_cols),
                                  ("utility_renoised", "specification_renoised", util_cols),
                                  ("utility_antithetic", "specification_antithetic", util_cols)):
        _same_gram(getattr(st, derived), getattr(st, source)[:, cols])
    for kind, cols in (("gain", gain_cols), ("utility", util_cols)):
        own, source = getattr(st, kind), st.policy if kind == "gain" else st.specification
        np.testing.assert_array_equal(own.rows, source.rows)
        for R, S in zip(own.blocks, source.blocks):
            if S.size:
                _same_gram(R, S[:, cols])


@pytest.mark.parametrize("name, hold", [("f16-nondiagonal", "auto"), ("f16-nondiagonal", "zoh"),
                                        ("two-mass-100hz", "auto"), ("aircraft-pitch", "auto")])
def test_the_point_check_from_the_statistics_rows_is_the_recomputed_one(name, hold):
    ds = _noisy(name)
    st = compute_statistics(ds, hold=hold, point=True)
    assert st.point_rows is not None
    own = offset.point_check(ds, None, hold)
    shared = offset.point_check(ds, None, hold, st.point_rows)
    assert shared.groups == own.groups > 0
    for a, b in ((own.x, shared.x), (own.u, shared.u), (own.x_std, shared.x_std), (own.u_std, shared.u_std),
                 (own.scale, shared.scale)):
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12 * np.abs(a).max())
    assert shared.significance() == pytest.approx(own.significance(), rel=1e-9)
    assert own.xi_offset is None and shared.xi_offset is None  # the check reads no utility constant
    full = offset.operating_point(ds, None, hold)  # the same point as the public estimate's
    np.testing.assert_allclose(shared.x, full.x, rtol=1e-9, atol=1e-12 * np.abs(full.x).max())


def test_point_rows_are_left_out_where_the_checks_windows_differ():
    ds = _noisy("two-mass-100hz")
    assert compute_statistics(ds, 2, point=True).point_rows is None  # discrete: the check steps one sample
    assert compute_statistics(ds, point=False).point_rows is None
    f16 = _noisy("f16-nondiagonal")
    assert compute_statistics(f16, 8, rule="boole", point=True).point_rows is None  # the check's rule is auto
    with_rows = compute_statistics(f16, 8, point=True).point_rows
    assert with_rows is not None and with_rows.window == 8


def test_a_certified_fit_reads_the_check_from_its_statistics(monkeypatch):
    ds = _noisy("f16-nondiagonal")
    calls = []
    work = offset._operating_point

    def spy(*args, **kw):
        calls.append(args[4] if len(args) > 4 else kw.get("rows"))
        return work(*args, **kw)

    monkeypatch.setattr(offset, "_operating_point", spy)
    result = ioc.fit(ds, "oneshot")
    assert "operating-point" in result.certificate.checks
    assert calls and all(rows is not None for rows in calls)


@pytest.mark.parametrize("discrete, cross", [(False, False), (True, False), (False, True)])
def test_the_kept_fixed_point_system_is_the_computed_one(discrete, cross, rng):
    K = rng.standard_normal((2, 3))
    first = bellman.fixed_point_system(K, discrete, cross)
    again = bellman.fixed_point_system(K.copy(), discrete, cross)
    fresh = bellman._fixed_point_system.__wrapped__(K.tobytes(), K.shape, discrete, cross)
    np.testing.assert_array_equal(first, fresh)
    np.testing.assert_array_equal(again, fresh)
    assert not first.flags.writeable  # shared between callers: nobody may change it in place
    other = bellman.fixed_point_system(K + 1e-3, discrete, cross)
    assert np.abs(other - first).max() > 0
    # a non-contiguous gain (a transposed view) gives the system of its values
    Kt = np.ascontiguousarray(K.T).T
    np.testing.assert_array_equal(bellman.fixed_point_system(Kt, discrete, cross), fresh)


def test_the_certificates_gain_is_lqrs(rng):
    from ioc.core.riccati import lqr, stable_gain
    from ioc.errors import SolverError

    for _ in range(20):
        n, m = int(rng.integers(2, 6)), int(rng.integers(1, 3))
        A, B = rng.standard_normal((n, n)), rng.standard_normal((n, m))
        L = rng.standard_normal((n, n))
        S, R = L @ L.T + 0.1 * np.eye(n), np.diag(rng.uniform(0.5, 2.0, m))
        K = lqr((A, B), S, R)[0]
        np.testing.assert_allclose(stable_gain((A, B), S, R), K, rtol=0, atol=1e-9 * np.abs(K).max())
        Kd = lqr((0.1 * A, B, 0.1), S, R)[0]  # discrete time: lqr's own DARE
        np.testing.assert_array_equal(stable_gain((0.1 * A, B, 0.1), S, R), Kd)
    # no stabilising solution (an uncontrollable unstable mode): lqr's refusal
    A, B = np.diag([1.0, -1.0]), np.array([[0.0], [1.0]])
    with pytest.raises(SolverError):
        stable_gain((A, B), np.eye(2), np.eye(1))


@pytest.mark.parametrize("dt", [None, 0.1])
def test_the_kept_model_based_map_is_the_computed_one(dt, rng):
    from ioc.data.model import LinearSystem
    from ioc.data.scaling import Scaling
    from ioc.equations.optimality import model_based_map, optimality_map

    A, B = rng.standard_normal((3, 3)) * [1.0, 10.0, 100.0], rng.standard_normal((3, 2))
    K = rng.standard_normal((2, 3))
    for _ in range(2):  # computed, then kept
        got = model_based_map(LinearSystem(A, B, dt), K)
        bal = Scaling.balancing(A, B)
        Ab, Bb = bal.matrices(A, B)
        np.testing.assert_array_equal(got.M, optimality_map(Ab, Bb, bal.gain(K), dt))
        np.testing.assert_array_equal(got.scaling.dx, bal.dx)
        np.testing.assert_array_equal(got.scaling.du, bal.du)
        got.M[0, 0] = np.nan  # the returned rows are the caller's own
    other = model_based_map(LinearSystem(A, B, dt), K + 1.0)
    assert np.all(np.isfinite(other.M)) and np.abs(other.M - optimality_map(Ab, Bb, bal.gain(K), dt)).max() > 0


def _deleted_refits(ds, method, options, groups=5, system=None):
    """The fit, and ``(shared, own)`` refits on deleted-group statistics: with the fit's rank decisions, and
    deciding them."""
    from ioc.assess import certificate
    from ioc.assess.jackknife import DELETED_KINDS, STEP, Deletions, group_blocks
    from ioc.methods import get_method
    from ioc.methods.problem import prepare

    spec = get_method(method)
    problem, _ = prepare(ds, spec, spec.validate(options), system)
    fit = spec.solve(problem)
    st = problem.statistics()
    index, _ = group_blocks(st)
    deletions = Deletions(st, DELETED_KINDS, groups=index)
    pairs = []
    for idx in index[::max(len(index) // groups, 1)]:
        deleted = deletions.statistics(idx, 1.0 - STEP)
        pairs.append(tuple(certificate._refit(problem, spec, problem.options, deleted, ranks=ranks, full=True)
                           for ranks in (fit.extras["ranks"], None)))
    return fit, pairs


@pytest.mark.parametrize("method, name, utility", [("oneshot", "f16-nondiagonal", True),
                                                   ("oneshot", "two-mass-100hz", True),
                                                   ("oneshot", "f16-nondiagonal", False),
                                                   ("sdp", "f16-nondiagonal", True), ("sdp", "two-mass-100hz", False)])
def test_refits_with_the_fits_rank_decisions_are_the_refits_that_decide_them(method, name, utility):
    ds = _noisy(name)
    if not utility:  # the window equations alone: a family of one direction (the scale), fixed by the rule
        from ioc.data.dataset import Dataset
        from ioc.data.model import Trajectory

        ds = Dataset(tuple(Trajectory(tr.t, tr.X, tr.U, tr.V, None, name=tr.name) for tr in ds.trajectories),
                     ds.system, dict(ds.meta), ds.dt)
    system = ioc.get_scenario(name).system if method == "sdp" else None
    fit, pairs = _deleted_refits(ds, method, {} if utility else {"normalize": "trace"}, system=system)
    assert pairs
    rank = "combined_rank" if method == "oneshot" else "linear_rank"
    for shared, own in pairs:
        assert shared is not None and own is not None
        assert shared.diagnostics[rank] == own.diagnostics[rank]
        for X, Y in ((shared.S, own.S), (shared.R, own.R)):
            assert np.abs(X - Y).max() <= 1e-10 * np.abs(Y).max()
        # a refit of statistics near the fit's: the same ranks as the fit's own
        kept = [k for k in fit.extras["ranks"] if k != "condition"]
        assert {k: own.extras["ranks"][k] for k in kept} == {k: fit.extras["ranks"][k] for k in kept}


@pytest.mark.parametrize("name", ["f16-nondiagonal", "two-mass-100hz"])
def test_the_batched_deleted_group_factors_are_those_of_their_own_rows(name):
    from ioc.assess.jackknife import DELETED_KINDS, Deletions, group_blocks

    st = compute_statistics(_noisy(name))
    index, _ = group_blocks(st)
    w = 0.9
    batched = Deletions(st, DELETED_KINDS, groups=index).every(index, w)
    alone = Deletions(st, DELETED_KINDS)  # no precomputed prefixes: each run reduced on its own
    assert len(batched) == len(index)
    for idx, got in list(zip(index, batched))[::8]:
        one = alone.statistics(idx, w)
        for kind in DELETED_KINDS:
            f = getattr(st, kind)
            # the rows themselves: every other block, and this run's at √w
            rows = np.vstack([np.sqrt(w) * B if i in set(idx) else B for i, B in enumerate(f.blocks)])
            _same_gram(getattr(got, kind).total, np.linalg.qr(rows, mode="r"))
            R = getattr(got, kind).total
            assert np.all(np.diagonal(R) >= 0) and np.allclose(R, np.triu(R), rtol=0, atol=0)
            np.testing.assert_allclose(R, getattr(one, kind).total, rtol=0, atol=1e-12 * np.abs(R).max())
        np.testing.assert_array_equal(got.linear, got.linear_factors.total)


def test_the_stacked_influences_are_the_block_by_block_ones(rng):
    from ioc.equations.influence import (
        BLOCK_LEVERAGE,
        gain_influence,
        least_squares_influence,
        leverage_corrected,
        pinv_gram,
    )
    from ioc.statistics.gain import gain_from_factor

    st = compute_statistics(_noisy("f16-nondiagonal"))
    n = st.n
    K = gain_from_factor(st.gain.total, n, st.samples, "ls")
    Rz = st.gain.total
    G = Rz[:, :n].T @ Rz[:, :n]
    coef = np.vstack([K.T, np.eye(K.shape[0])])
    # block by block: X_b'(I - H_bb)^-a (Z_b [K'; I]), through (X'X)⁻¹
    want = np.array([np.zeros(K.size) if not Rb.shape[0] else -np.linalg.solve(G, Rb[:, :n].T @ leverage_corrected(
        Rb[:, :n], Rb @ coef, lambda v: np.linalg.solve(G, v), BLOCK_LEVERAGE)).T.ravel() for Rb in st.gain.blocks])
    got = gain_influence(st, K, leverage=BLOCK_LEVERAGE)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())
    # a least squares whose blocks differ in shape (one empty, one taller than wide)
    p = 5
    blocks = [(rng.standard_normal((k, p)), rng.standard_normal(k)) for k in (3, 3, 0, 4, 3, 8, 4)]
    M = np.vstack([Mb for Mb, _ in blocks])
    b = np.concatenate([bb for _, bb in blocks])
    theta = np.linalg.lstsq(M, b, rcond=None)[0]
    solve = pinv_gram(M)
    for power in (0.0, 0.5, 1.0):
        want = np.array([np.zeros(p) if not Mb.shape[0] else solve(Mb.T @ (
            leverage_corrected(Mb, bb - Mb @ theta, solve, power) if power else bb - Mb @ theta)) for Mb, bb in blocks])
        got = least_squares_influence(M, theta, blocks, leverage=power)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())
        if power:  # a stack of blocks at once, through the least squares' own (M'M)⁺
            same = [0, 1, 4]
            stack = leverage_corrected(np.stack([blocks[i][0] for i in same]),
                                       np.stack([blocks[i][1] - blocks[i][0] @ theta for i in same]), solve, power)
            for i, r in zip(same, stack):
                one = leverage_corrected(blocks[i][0], blocks[i][1] - blocks[i][0] @ theta, solve, power)
                np.testing.assert_allclose(r, one, rtol=0, atol=1e-12 * np.abs(one).max())


def test_the_batched_factors_of_row_sets_of_unlike_widths_are_their_own_factors(rng):
    # widths as the certificate's kinds at n = 12 and n = 3 (some batched together, some apart): each factor is
    # the QR factor of its own rows (the same Gram, triangular, a non-negative diagonal)
    from ioc.assess.jackknife import _batched_factors

    for widths in ((85, 30, 27, 15), (8, 4, 7, 8), (40, 39, 3)):
        stacks = [rng.standard_normal((int(rng.integers(w // 2, 3 * w)), w)) * np.geomspace(1, 1e3, w)
                  for w in widths]
        for S, R in zip(stacks, _batched_factors(stacks, list(widths))):
            assert R.shape == (min(S.shape), S.shape[1])
            _same_gram(R, np.linalg.qr(S, mode="r"))
            assert np.all(np.diagonal(R) >= 0) and np.array_equal(R, np.triu(R))


@pytest.mark.parametrize("name, system", [("two-mass-100hz", "given"), ("f16-nondiagonal", "given"),
                                          ("f16-nondiagonal", "identify")])
def test_the_trajectory_certificate_is_the_one_whose_replicates_delete_the_window_rows(name, system, monkeypatch):
    # the fit's own deleted answers stand in for refits, so the certificate leaves the window rows of its
    # deleted-group statistics undeleted (no figure reads them); deleting them too is the reference computation
    from ioc.assess import certificate

    ds = _noisy(name)
    given = ioc.get_scenario(name).system if system == "given" else "identify"
    kinds_seen = []

    class Recording(certificate.Deletions):
        def __init__(self, stats, kinds, groups=None):
            kinds_seen.append(tuple(kinds))
            super().__init__(stats, kinds, groups)

    class WithWindows(Recording):
        def __init__(self, stats, kinds, groups=None):
            super().__init__(stats, tuple(dict.fromkeys(("windows", *kinds))), groups)

    results = []
    for deletions in (Recording, WithWindows):
        monkeypatch.setattr(certificate, "Deletions", deletions)
        results.append(ioc.fit(ds, "trajectory", given).certificate)
    # the two computations differ (the window rows deleted or not) where the system is given, and give one
    # certificate: the same verdict, figures, tolerances and stated precision to rounding
    assert ("windows" in kinds_seen[0]) == (system == "identify") and "windows" in kinds_seen[-1]
    got, ref = results
    assert got.passed == ref.passed and got.checks.keys() == ref.checks.keys()
    for a, b in [(got.gain_error, ref.gain_error), (got.gain_tolerance, ref.gain_tolerance),
                 (got.residual, ref.residual), (got.residual_tolerance, ref.residual_tolerance),
                 *((got.precision[k], ref.precision[k]) for k in ref.precision),
                 *((got.p_values[k], ref.p_values[k]) for k in ref.p_values)]:
        assert a == pytest.approx(b, rel=1e-9, abs=1e-15)


def test_the_whitened_cluster_influences_are_those_of_the_rows_leverage(rng):
    # clusters longer than the unknowns (and a ragged last one): -(M'M)⁻¹ M_b'(I - H_bb)^-a r_b with the rows ×
    # rows leverage H_bb = M_b (M'M)⁻¹ M_b' decomposed directly, the factor (1 - h)^-a capped at 10
    from ioc.methods.trajectory import uncertainty as tu

    N, p, d = 75, 2, 5
    M = rng.standard_normal((N, p, d)) * np.geomspace(1, 20, d)
    M[:7] *= 30.0  # a first cluster of high leverage (the start of a decaying trajectory): the cap binds
    r = rng.standard_normal((N, p))
    cluster = np.arange(N) // 7
    A = np.linalg.inv(np.einsum("npi,npj->ij", M, M))
    capped = False
    for power in (0.5, 1.0):
        got = tu.cluster_influence(M, r, cluster, leverage=power)
        for b in range(cluster.max() + 1):
            Mb, rb = M[cluster == b].reshape(-1, d), r[cluster == b].reshape(-1)
            lam, U = np.linalg.eigh(np.eye(Mb.shape[0]) - Mb @ A @ Mb.T)
            capped |= bool(lam.min() < 0.1 ** (1 / power))
            corrected = U @ ((U.T @ rb) / np.clip(lam, 0.1 ** (1 / power), None) ** power)
            np.testing.assert_allclose(got[b], -A @ Mb.T @ corrected, rtol=1e-9, atol=1e-12 * np.abs(got).max())
    assert capped


def test_factor_least_squares_is_numpys(rng):
    # QR factors (square, with zero rows below, several right-hand sides), an ill-conditioned triangle, a wide
    # factor and a full matrix: numpy's minimum-norm least squares in every case
    from ioc.core.linalg import factor_lstsq

    k = 20  # at least TRIANGULAR_MIN columns: the triangle is tried
    R = np.linalg.qr(rng.standard_normal((60, k)) * np.geomspace(1, 1e3, k), mode="r")
    ill = R.copy()
    ill[-1, -1] = 1e-14 * ill[0, 0]
    cases = [(R, rng.standard_normal(k)), (np.vstack([R, np.zeros((3, k))]), rng.standard_normal((k + 3, 2))),
             (R[:, :-1], R[:, -1]), (ill, rng.standard_normal(k)), (R[:6], rng.standard_normal(6)),
             (rng.standard_normal((30, k)), rng.standard_normal(30)), (R[:5, :5], rng.standard_normal(5))]
    for A, y in cases:
        want = np.linalg.lstsq(A, y, rcond=None)[0]
        np.testing.assert_allclose(factor_lstsq(A, y), want, rtol=1e-10, atol=1e-12 * np.abs(want).max())


def test_statistics_without_the_perturbed_totals_are_the_same_elsewhere():
    """``perturbed=False`` leaves out the fresh draw's totals but the re-noised gain's, and every other factor
    is the full statistics' to the bit."""
    from dataclasses import fields

    from ioc.statistics.blocks import PERTURBED_TOTALS

    ds = _noisy("f16-nondiagonal")
    full, bare = compute_statistics(ds), compute_statistics(ds, perturbed=False)
    left_out = {*PERTURBED_TOTALS, "utility_renoised", "gain_antithetic", "utility_antithetic"} - {"policy_renoised"}
    assert all(getattr(full, k) is not None and getattr(bare, k) is None for k in left_out)
    for f in fields(full):
        if f.name in left_out:
            continue
        a, b = getattr(full, f.name), getattr(bare, f.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=f.name)
        elif hasattr(a, "blocks") and hasattr(a, "total"):
            np.testing.assert_array_equal(a.total, b.total, err_msg=f.name)
            assert all(np.array_equal(p, q) for p, q in zip(a.blocks, b.blocks)), f.name


@pytest.mark.parametrize("method", ["oneshot", "sdp"])
def test_a_bare_fit_leaves_the_perturbed_totals_out_with_the_certified_answer(method, monkeypatch):
    """The certificate does not move the answer: a bare fit on statistics without the fresh draw's perturbed
    totals gives the certified fit's S and R, to the bit."""
    from ioc.methods import problem as problem_module

    sc = ioc.get_scenario("f16-nondiagonal")
    ds, system = _noisy("f16-nondiagonal"), sc.system if method == "sdp" else None
    built = []
    work = problem_module.compute_statistics

    def spy(*args, **kw):
        built.append(work(*args, **kw))
        return built[-1]

    monkeypatch.setattr(problem_module, "compute_statistics", spy)
    certified = ioc.fit(ds, method, system)
    assert built and all(st.windows_antithetic is not None for st in built)
    built.clear()
    bare = ioc.fit(ds, method, system, certify=False)
    assert bare.certificate is None and built
    assert all(st.windows_renoised is None and st.windows_antithetic is None and st.gain_noise is not None
               for st in built)
    np.testing.assert_array_equal(bare.S, certified.S)
    np.testing.assert_array_equal(bare.R, certified.R)
    assert bare.converged == certified.converged
