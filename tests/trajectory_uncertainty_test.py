"""The trajectory fit's own Gauss–Newton uncertainty on cases with a known answer (docs/design.md §8)."""

import numpy as np
import pytest

import ioc
from ioc.core.linalg import unvech, vech, vech_size
from ioc.equations.influence import Influence, least_squares_influence
from ioc.methods.trajectory import uncertainty as tu


def _problem(name, dataset, **options):
    from ioc.data.scaling import Scaling
    from ioc.pipeline import Problem

    spec = ioc.get_method(name)
    p = Problem(name, dataset, dataset.system, spec.validate(options), Scaling.identity(dataset.n, dataset.m))
    return spec, p, spec.solve(p)


def _sample_blocks(p):
    """The statistics' block of every sample (as ioc.statistics cuts them)."""
    from ioc.statistics.blocks import TARGET_BLOCKS, block_bounds

    L = p.window
    counts = np.array([(tr.k - 1) // L for tr in p.dataset])
    out, first = [], 0
    for tr, edges in zip(p.dataset, block_bounds(counts, TARGET_BLOCKS)):
        starts = np.where(edges < (tr.k - 1) // L, edges * L, tr.k)
        out.append(first + np.searchsorted(starts, np.arange(tr.k), side="right") - 1)
        first += len(edges) - 1
    return np.concatenate(out)


def test_hc0_sandwich_and_cr2_of_a_linear_regression():
    # per-sample clusters without the leverage correction: Σ IF IF' is exactly the textbook
    # (X'X)⁻¹ X' diag(r²) X (X'X)⁻¹; the batched CR2 equals ioc.equations.influence's block-by-block CR2
    rng = np.random.default_rng(0)
    X = rng.standard_normal((60, 3))
    y = X @ np.array([1.0, -2.0, 0.5]) + 0.1 * rng.standard_normal(60)
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    r = X @ beta - y  # the residual of min ‖Xα + r‖ at α = 0 after shifting to β̂
    IF = tu.cluster_influence(X[:, None, :], r[:, None], np.arange(60), leverage=False)
    Ginv = np.linalg.inv(X.T @ X)
    np.testing.assert_allclose(IF.T @ IF, Ginv @ (X.T * r ** 2) @ X @ Ginv, rtol=1e-10)
    cluster = np.arange(60) // 3
    IF2 = tu.cluster_influence(X[:, None, :], r[:, None], cluster, leverage=True)
    ref = least_squares_influence(X, beta, [(X[i:i + 3], y[i:i + 3]) for i in range(0, 60, 3)], leverage=True)
    # -(X'X)⁻¹ X_b'(X_b β̂ - y_b) = (X'X)⁻¹ X_b'(y_b - X_b β̂): the same influence, sign included
    np.testing.assert_allclose(IF2, ref, rtol=1e-9, atol=1e-14)


def test_cr2_sandwich_is_unbiased_for_sigma2_inverse_gram_under_homoscedastic_noise():
    # known answer: with independent errors of variance σ², E[CR2 sandwich] = σ²(X'X)⁻¹ exactly
    # (HC2 is unbiased under homoscedasticity); the mean over 400 draws has a sampling error of
    # about 1.5 % on the diagonal here, the bound is 6 %
    rng = np.random.default_rng(1)
    X = rng.standard_normal((50, 2)) * np.array([1.0, 3.0])
    X[:5] *= 4.0  # a few high-leverage samples, as at the start of a decaying trajectory
    sigma = 0.2
    exact = sigma ** 2 * np.linalg.inv(X.T @ X)
    covs = []
    for _ in range(400):
        y = X @ np.array([0.5, 1.0]) + sigma * rng.standard_normal(50)
        r = X @ np.linalg.lstsq(X, y, rcond=None)[0] - y
        IF = tu.cluster_influence(X[:, None, :], r[:, None], np.arange(50), leverage=True)
        covs.append(IF.T @ IF)
    mean = np.mean(covs, axis=0)
    np.testing.assert_allclose(np.diag(mean), np.diag(exact), rtol=0.06)


def test_utility_only_fit_is_the_utility_regression_and_its_sandwich():
    # the trajectory objective with only its utility term is the linear least squares of utility-ls in
    # disguise (P and K enter only through the Riccati constraint): the Gauss-Newton Jacobian is the
    # utility rows, σ̂²(J'J)⁻¹ is the regression's textbook covariance, and over the statistics' blocks
    # its CR2 sandwich is the utility regression's CR2 one (utility-ls's own sandwich is CR3)
    sc = ioc.get_scenario("two-mass-mimo")
    ds = sc.dataset(seed=3, noise=1e-2)
    _, p, r = _problem("trajectory", ds, weights={"input": 0.0})
    assert r.diagnostics["terms"] == ["utility"]
    gn = tu.gauss_newton(p, r)
    rows = p.statistics().utility.total  # [Fx, Fu, -ξ]
    F, xi = rows[:, :-1], -rows[:, -1]
    theta = np.linalg.lstsq(F, xi, rcond=None)[0]
    np.testing.assert_allclose(np.concatenate([vech(r.S), vech(r.R)]), theta, rtol=1e-7, atol=1e-9)
    N, q = int(np.sum(np.isfinite(ds.stacked("xi")[0]))), theta.size
    s2 = float(np.sum((F @ theta - xi) ** 2)) / (N - q)
    s2_w = float(np.sum(gn.r ** 2)) / (N - q)  # the same in the fit's weighted units
    np.testing.assert_allclose(gn.covariance() * s2_w, s2 * np.linalg.inv(F.T @ F), rtol=1e-6)

    _, ul_p, ul = _problem("utility-ls", ds)
    Ru = ul_p.reduced_utility()
    cr2 = least_squares_influence(Ru[:, :-1], np.concatenate([vech(ul.S), vech(ul.R)]),
                                  [(Rb[:, :-1], -Rb[:, -1]) for Rb in ul_p.statistics().utility.blocks], leverage=True)
    ref = Influence.covariance_of(cr2, 0)
    IF = tu.cluster_influence(gn.M, gn.r, _sample_blocks(p), leverage=True) @ gn.T.T
    np.testing.assert_allclose(Influence.covariance_of(IF, 0), ref, rtol=1e-6, atol=1e-12 * np.abs(ref).max())


def _residuals(p, r, terms, S, R):
    """The fit's weighted residual rows at (S, R), independently: python-control's lqr/dlqr as the forward oracle."""
    import control

    sys_ = p.system
    K = (control.lqr(sys_.A, sys_.B, S, R) if sys_.dt is None else control.dlqr(sys_.A, sys_.B, S, R))[0]
    X, U, V, xi = p.dataset.stacked("X", "U", "V", "xi")
    du = np.sqrt(np.mean(U ** 2, axis=0))
    W = U - V
    out = []
    if "input" in terms:
        E = (W + X @ K.T) / du
        out.append(E / np.sqrt(np.sum((W / du) ** 2)))
    if "utility" in terms:
        from ioc.core.linalg import utility_features

        Fx, Fu = np.empty((len(X), vech_size(len(S)))), np.empty((len(X), vech_size(len(R))))
        utility_features(X, Fx)
        utility_features(U, Fu)
        e = np.where(np.isfinite(xi), Fx @ vech(S) + Fu @ vech(R) - np.nan_to_num(xi), 0.0)
        out.append((e / np.sqrt(np.nansum(xi ** 2)))[:, None])
    return np.hstack(out)


@pytest.mark.parametrize("plant", ["two-mass-mimo", "dc-servo-200hz"])
def test_jacobian_equals_central_differences_through_lqr(plant):
    # CasADi's Jacobian (P eliminated through the Riccati linearisation) against central differences of
    # the residuals recomputed with python-control's lqr (continuous) / dlqr (discrete) at S ± εdS, R ± εdR
    sc = ioc.get_scenario(plant)
    _, p, r = _problem("trajectory", sc.dataset(seed=1, noise=1e-2))
    terms = r.diagnostics["terms"]
    gn = tu.gauss_newton(p, r)
    np.testing.assert_allclose(gn.r, _residuals(p, r, terms, r.S, r.R), rtol=1e-7, atol=1e-12)
    n, m = p.n, p.m
    rng = np.random.default_rng(2)
    for _ in range(3):
        d = rng.standard_normal(vech_size(n) + vech_size(m))
        dS, dR = unvech(d[:vech_size(n)], n), unvech(d[vech_size(n):], m)
        eps = 1e-5 * min(np.linalg.norm(r.S), np.linalg.norm(r.R)) / np.linalg.norm(d)  # small against both
        fd = (_residuals(p, r, terms, r.S + eps * dS, r.R + eps * dR)
              - _residuals(p, r, terms, r.S - eps * dS, r.R - eps * dR)) / (2 * eps)
        lin = gn.J @ d
        assert np.abs(lin).max() > 0
        np.testing.assert_allclose(lin, fd, rtol=0, atol=1e-6 * np.abs(fd).max())


def test_trace_scale_and_psd_face_tangent_spaces():
    # without utility tr(R) is fixed: every direction keeps the trace; on a face of the PSD cone the
    # face's directions keep Q⊥' dS Q⊥ = 0
    from ioc.result import IOCResult

    n, m = 3, 2
    Q = np.linalg.qr(np.random.default_rng(4).standard_normal((3, 3)))[0]
    S = Q[:, 1:] @ np.diag([2.0, 5.0]) @ Q[:, 1:].T  # rank 2, null vector Q[:, 0]
    res = IOCResult("trajectory", S=S, R=np.eye(m), P=np.eye(n), K=np.zeros((m, n)),
                    diagnostics={"S_parametrisation": "face"})
    q = vech_size(n) + vech_size(m)
    T = tu.tangent(res, n, m, q, scale_by_trace=True, face=True)
    assert T.shape == (q, q - 2)
    np.testing.assert_allclose(T.T @ T, np.eye(q - 2), atol=1e-12)
    for t in T.T:
        dS, dR = unvech(t[:vech_size(n)], n), unvech(t[vech_size(n):], m)
        assert abs(np.trace(dR)) < 1e-12 and abs(Q[:, 0] @ dS @ Q[:, 0]) < 1e-12
    assert tu.tangent(res, n, m, q, scale_by_trace=False).shape == (q, q)  # the free linearisation


def test_cluster_length_follows_the_scores_serial_correlation():
    rng = np.random.default_rng(5)
    traj = np.repeat([0, 1], 1500)
    white = rng.standard_normal((3000, 2)) * np.linspace(3, 0.1, 3000)[:, None]  # heteroscedastic
    assert tu.cluster_length(white, traj) == 1
    e = rng.standard_normal((3004, 2))
    moving = (e[:-4] + e[1:-3] + e[2:-2] + e[3:-1] + e[4:])  # correlated over 4 lags
    assert tu.cluster_length(moving, traj) == 5
    c = tu._clusters(np.array([0, 0, 0, 0, 0, 1, 1, 1]), 2)
    np.testing.assert_array_equal(c, [0, 0, 1, 1, 2, 3, 3, 4])


def test_seeded_coverage_of_the_trajectory_fit():
    # a small seeded calibration check (comparisons/calibration.py has the real numbers): 10 noise seeds on
    # one design at 1 %, 13 distinct entries of S and R each. Nominal 95 %: with 130 correlated entries the
    # empirical coverage has a standard error of about 3 %, so 0.85 is an honest floor; median |z| would
    # be 0.67 for a standard normal, and [0.4, 1.0] rules out both uselessly wide and badly narrow intervals
    sc = ioc.get_scenario("two-mass-mimo")
    iu, ju = np.triu_indices(4), np.triu_indices(2)
    z = []
    for seed in range(10):
        r = ioc.fit(sc.dataset(seed=seed, noise=1e-2), "trajectory", certify=False, uncertainty="auto")
        u = r.uncertainty
        assert u["method"] == "linearized" and "Gauss–Newton" in r.diagnostics["uncertainty"]["note"]
        z.append(np.concatenate([((r.S - sc.cost.S) / u["S_std"])[iu], ((r.R - sc.cost.R) / u["R_std"])[ju]]))
    z = np.abs(np.concatenate(z))
    assert np.mean(z <= 1.96) >= 0.85
    assert 0.4 <= np.median(z) <= 1.0


def test_state_term_falls_back_to_the_delta_method_and_says_so():
    sc = ioc.get_scenario("f16-nondiagonal")
    r = ioc.fit(sc.dataset(seed=0, noise=1e-2), "trajectory", objective="both", shooting_interval=200,
                certify=False, uncertainty="linearized")
    note = r.diagnostics["uncertainty"]["note"]
    assert "reference method 'sdp'" in note and "Gauss–Newton sandwich failed" in note and "state term" in note
    assert np.all(r.uncertainty["S_std"] > 0)


@pytest.mark.parametrize("rows", [3, 12])
def test_leverage_correction_is_the_inverse_square_root_of_i_minus_h(rows):
    # CR2: r ← (I - H_bb)^{-1/2} r with H_bb = M_b (M'M)⁻¹ M_b', computed here from the full rows × rows matrix
    # (scipy's fractional power), for clusters with fewer and with more rows than parameters (4)
    from scipy.linalg import fractional_matrix_power

    from ioc.equations.influence import leverage_corrected

    rng = np.random.default_rng(3)
    Mb = rng.standard_normal((6, rows, 4))
    r = rng.standard_normal((6, rows))
    A = np.linalg.inv(np.einsum("bki,bkj->ij", Mb, Mb))
    got = leverage_corrected(Mb, r, lambda v: A @ v)
    for b in range(6):
        H = Mb[b] @ A @ Mb[b].T
        assert np.linalg.eigvalsh(H).max() < 0.99  # no clipping here
        want = np.real(fractional_matrix_power(np.eye(rows) - H, -0.5)) @ r[b]
        np.testing.assert_allclose(got[b], want, rtol=1e-9, atol=1e-12)
        one = leverage_corrected(Mb[b], np.column_stack([r[b], 2 * r[b]]), lambda v: A @ v)  # a matrix of residuals
        np.testing.assert_allclose(one, np.column_stack([want, 2 * want]), rtol=1e-9, atol=1e-12)


def test_leverage_correction_is_capped_where_a_cluster_alone_determines_a_direction():
    # a cluster that alone carries a direction has leverage 1 there: its residual along it is scaled by
    # 1/sqrt(0.01) = 10 (the cap), and left alone off the range of its rows
    from ioc.equations.influence import leverage_corrected

    rng = np.random.default_rng(4)
    Mb = rng.standard_normal((3, 8, 2))
    Mb[0, :, 1] = 0.0
    Mb[1:, :, 1] = 0.0
    Mb[0, 0, 1] = 1.0  # only sample 0 of cluster 0 sees parameter 1
    A = np.linalg.pinv(np.einsum("bki,bkj->ij", Mb, Mb))
    r = np.zeros((3, 8))
    r[0, 1:] = rng.standard_normal(7)
    r[0, 1:] -= Mb[0, 1:, 0] * (Mb[0, 1:, 0] @ r[0, 1:]) / (Mb[0, 1:, 0] @ Mb[0, 1:, 0])  # off range(M_b)
    np.testing.assert_allclose(leverage_corrected(Mb, r, lambda v: A @ v)[0], r[0], atol=1e-12)
    e0 = np.zeros((3, 8))
    e0[0, 0] = 1.0
    H = Mb[0] @ A @ Mb[0].T
    assert abs(H[0, 0] - 1.0) < 1e-9
    out = leverage_corrected(Mb, e0, lambda v: A @ v)[0]
    assert abs(out[0] - 10.0) < 1e-8


def test_cr3_cluster_influence_is_the_change_of_the_answer_without_the_cluster():
    # known answer: with leverage 1 the influence of a cluster is θ̂ - θ̂_(-b), refitted here without it, for
    # clusters with fewer and with more rows than unknowns; the trajectory fit's default is this correction
    rng = np.random.default_rng(12)
    for c in (1, 8):
        X = rng.standard_normal((40 * c, 3)) * np.repeat(np.geomspace(6.0, 0.5, 40 * c), 1)[:, None]
        y = X @ np.array([1.0, -0.5, 2.0]) + 0.1 * np.abs(X[:, 0]) * rng.standard_normal(X.shape[0])
        beta = np.linalg.lstsq(X, y, rcond=None)[0]
        cluster = np.arange(X.shape[0]) // c
        IF = tu.cluster_influence(X[:, None, :], (X @ beta - y)[:, None], cluster, leverage=1.0)
        deleted = np.array([beta - np.linalg.lstsq(X[cluster != b], y[cluster != b], rcond=None)[0]
                            for b in range(40)])
        np.testing.assert_allclose(IF, deleted, rtol=1e-8, atol=1e-10 * np.abs(deleted).max())
    assert tu.influence.__defaults__[0] == tu.BLOCK_LEVERAGE == 1.0


def test_cluster_sandwich_holds_the_variance_of_ar1_correlated_errors():
    # known answer: a least squares whose errors are AR(1) at φ = 0.9 (as coloured measurement noise puts into
    # the scores) over two decaying trajectories; the Monte Carlo variance of the estimate over 300 draws
    # against the mean of the sandwich built on sandwich_clusters' clusters. Clusters as long as the
    # correlation test's lag hold about 60 % of it here; the bound leaves the mean's sampling error
    # (about 5 %) and the cluster jackknife's slight excess
    rng = np.random.default_rng(13)
    N, phi = 600, 0.9
    traj = np.repeat([0, 1], N)
    t = np.tile(np.arange(N) * 0.01, 2)
    X = np.column_stack([np.exp(-0.5 * t) * np.cos(3 * t), np.exp(-0.3 * t) * np.sin(2 * t) + 0.2])
    est, var = [], []
    for _ in range(300):
        w = rng.standard_normal(2 * N)
        e = np.empty(2 * N)
        for k in range(2 * N):  # AR(1) within each trajectory, stationary from its start
            e[k] = w[k] if k % N == 0 else phi * e[k - 1] + np.sqrt(1 - phi ** 2) * w[k]
        y = X @ np.array([1.0, 2.0]) + 0.1 * e
        beta = np.linalg.lstsq(X, y, rcond=None)[0]
        r = X @ beta - y
        cluster, c = tu.sandwich_clusters(X * r[:, None], traj)
        IF = tu.cluster_influence(X[:, None, :], r[:, None], cluster, leverage=tu.BLOCK_LEVERAGE)
        est.append(beta)
        var.append(np.diag(IF.T @ IF))
    ratio = np.mean(var, axis=0) / np.var(est, axis=0)
    assert np.all((0.85 <= ratio) & (ratio <= 1.35)), ratio


def test_block_samples_are_the_statistics_cut_of_the_samples():
    # independent truth: the cut rebuilt from the block bounds (_sample_blocks); every sample in one block
    sc = ioc.get_scenario("f16-nondiagonal")
    _, p, _ = _problem("sdp", sc.dataset(seed=1, noise=1e-2))
    blocks = p.statistics().block_samples([tr.k for tr in p.dataset])
    expected = _sample_blocks(p)
    assert len(blocks) == p.statistics().blocks == expected.max() + 1
    np.testing.assert_array_equal(np.concatenate(blocks), np.arange(expected.size))
    for b, idx in enumerate(blocks):
        np.testing.assert_array_equal(idx, np.flatnonzero(expected == b))


def test_deleted_answers_are_the_leave_out_changes_of_the_linearised_fit():
    # a group left out (weight 0) moves the answer by minus its CR3 influence, the linearised fit's exact
    # leave-out change; a weight of 1 moves nothing
    sc = ioc.get_scenario("two-mass-mimo")
    _, p, r = _problem("trajectory", sc.dataset(seed=2, noise=1e-2))
    gn = tu.gauss_newton(p, r)
    cluster = np.arange(gn.trajectory.size) // 9
    IF = tu.cluster_influence(gn.M, gn.r, cluster, leverage=1.0) @ gn.T.T
    groups = [np.flatnonzero(cluster == b) for b in range(0, cluster.max() + 1, 7)]
    theta = np.concatenate([vech(r.S), vech(r.R)])

    def moved(weight):
        return np.array([np.concatenate([vech(S), vech(R)]) - theta for S, R in
                         tu.deleted_answers(p, r, groups, weight)])

    np.testing.assert_allclose(moved(0.0), -IF[::7], rtol=1e-8, atol=1e-10 * np.abs(IF).max())
    np.testing.assert_allclose(moved(1.0), 0.0, atol=1e-12 * np.abs(theta).max())
    # a partial weight: the weighted least squares min Σ w_i ‖M_i α + r_i‖² solved directly, less the whole fit's
    d = gn.M.shape[-1]
    for g, idx in enumerate(groups[:3]):
        w = np.ones(gn.trajectory.size)
        w[idx] = 0.9
        root = np.sqrt(w)[:, None]
        step = [np.linalg.lstsq((gn.M * s[:, :, None]).reshape(-1, d), -(gn.r * s).ravel(), rcond=None)[0]
                for s in (root, np.ones_like(root))]
        np.testing.assert_allclose(moved(0.9)[g], gn.T @ (step[0] - step[1]), rtol=1e-6,
                                   atol=1e-9 * np.abs(IF).max())


@pytest.mark.parametrize("plant", ["f16-nondiagonal", "two-mass-mimo"])
def test_certificate_tests_a_utility_weighted_fit_against_its_own_estimator(plant):
    # a fit weighted to the utility is another estimator than sdp's, whose implied gain follows the data's
    # gain estimate: tested against sdp's replicates, 11 of 12 such well-specified fits failed the gain
    # figure (1.4-7.0 times its tolerance); against its own linearisation every one passes
    sc = ioc.get_scenario(plant)
    for seed in range(3):
        r = ioc.fit(sc.dataset(seed=seed, noise=1e-2), "trajectory", sc.system, weights={"input": 1e-3, "utility": 1.0})
        c = r.certificate
        assert c.gain_error <= c.gain_tolerance, (seed, c.gain_error / c.gain_tolerance)


@pytest.mark.parametrize("dt", [None, 0.05])
@pytest.mark.parametrize("R_fixed", [False, True])
def test_gain_derivative_equals_central_differences_of_python_control(dt, R_fixed):
    # the implicit-function derivative of K(S, R) through the Riccati equation against python-control's
    # lqr (continuous) / dlqr (discrete) re-solved at S ± εdS, R ± εdR
    import control

    from ioc.data.model import LinearSystem

    rng = np.random.default_rng(7)
    n, m = 3, 2
    A = rng.standard_normal((n, n)) - (2.0 * np.eye(n) if dt is None else 0.0)
    A = A if dt is None else 0.9 * A / max(np.abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((n, m))
    system = LinearSystem(A, B, dt)
    L = rng.standard_normal((n, n))
    S, R = L @ L.T + np.eye(n), np.array([[2.0, 0.3], [0.3, 1.0]])

    def gain(S, R):
        return (control.lqr(A, B, S, R) if dt is None else control.dlqr(A, B, S, R))[0]

    P = (control.lqr(A, B, S, R) if dt is None else control.dlqr(A, B, S, R))[1]
    K, dK = tu.gain_derivative(system, S, R, P, R_fixed=R_fixed)
    np.testing.assert_allclose(K, gain(S, R), rtol=1e-10, atol=1e-12)
    q = vech_size(n) + (0 if R_fixed else vech_size(m))
    assert dK.shape == (m, n, q)
    for _ in range(3):
        d = rng.standard_normal(q)
        dS, dR = unvech(d[:vech_size(n)], n), unvech(d[vech_size(n):], m) if not R_fixed else np.zeros((m, m))
        eps = 1e-5 / np.linalg.norm(d)
        fd = (gain(S + eps * dS, R + eps * dR) - gain(S - eps * dS, R - eps * dR)) / (2 * eps)
        np.testing.assert_allclose(dK @ d, fd, rtol=0, atol=1e-7 * np.abs(fd).max())


def test_restart_step_moves_a_loosely_stopped_fit_onto_its_optimum():
    # the certificate's restart of the trajectory fit is one Gauss-Newton step of its own linearisation: from
    # a solve stopped at IPOPT's tol = 1e-2 it lands on the fully converged answer (to well within the distance
    # it started from); from a converged answer it moves by round-off alone
    sc = ioc.get_scenario("two-mass-mimo")
    ds = sc.dataset(seed=3, noise=1e-3)
    spec, p, loose = _problem("trajectory", ds, tol=1e-2)
    _, pc, tight = _problem("trajectory", ds)

    def far(S, R, to):
        return max(np.linalg.norm(S - to.S) / np.linalg.norm(to.S), np.linalg.norm(R - to.R) / np.linalg.norm(to.R))

    before = far(loose.S, loose.R, tight)
    assert before > 1e-6  # stopped short: the case is a real one
    assert far(*spec.restart(p, loose), tight) <= 1e-3 * before
    assert far(*spec.restart(pc, tight), tight) <= 1e-10


def test_precision_of_a_loosely_stopped_fit_holds_its_stopping_error():
    # the precision is the noise's and the solve's: a fit stopped at tol = 1e-2 states at least the converged
    # fit's precision and (in quadrature) a good part of the distance it stopped short by
    from ioc.assess.certificate import certify

    sc = ioc.get_scenario("two-mass-mimo")
    ds = sc.dataset(seed=3, noise=1e-4)
    spec, p, loose = _problem("trajectory", ds, tol=1e-2)
    _, pc, tight = _problem("trajectory", ds)
    short = np.linalg.norm(loose.S - tight.S) / np.linalg.norm(tight.S)
    assert short > 1e-6
    noise = certify(pc, tight, spec).precision["S"]
    assert certify(p, loose, spec).precision["S"] >= np.hypot(noise, 0.5 * short)
