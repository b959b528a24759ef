import numpy as np
import pytest

import ioc
from ioc.data.model import LinearSystem, QuadraticCost, Trajectory


def _traj(k=11, n=2, m=1, **kw):
    t = np.linspace(0, 1, k)
    return Trajectory(t, np.ones((k, n)), np.zeros((k, m)), **kw)


def test_system_accepts_statespace_and_pairs():
    import control

    ss = control.ss(np.diag([-1.0, -2.0]), [[1.0], [0.5]], np.eye(2), 0)
    sys = LinearSystem.coerce(ss)
    assert (sys.n, sys.m) == (2, 1)
    assert LinearSystem.coerce((np.eye(2), [1.0, 0.0])).B.shape == (2, 1)
    dsys = LinearSystem.from_statespace(control.ss(np.eye(2) * 0.5, [[1.0], [0.0]], np.eye(2), 0, dt=0.1))
    assert dsys.dt == 0.1 and dsys.is_discrete and not sys.is_discrete
    with pytest.raises(ioc.InputError, match="unspecified sampling period"):
        LinearSystem.from_statespace(control.ss(np.eye(2) * 0.5, [[1.0], [0.0]], np.eye(2), 0, dt=True))


@pytest.mark.parametrize("A, B, match", [
    (np.ones((2, 3)), np.ones((2, 1)), "square"),
    (np.eye(2), np.ones((3, 1)), "B has shape"),
    ([[1.0, np.nan], [0, 1]], [[1.0], [0.0]], "non-finite"),
    ([["a", 1], [0, 1]], [[1.0], [0.0]], "numeric"),
])
def test_system_validation(A, B, match):
    with pytest.raises(ioc.InputError, match=match):
        LinearSystem(A, B)


def test_cost_symmetrises_within_a_scale_aware_tolerance():
    S = np.array([[1e6, 2e6], [2e6 * (1 + 1e-12), 5e6]])
    cost = QuadraticCost(S, [[1.0]])
    np.testing.assert_array_equal(cost.S, cost.S.T)
    with pytest.raises(ioc.InputError, match="S is not symmetric"):
        QuadraticCost([[1.0, 0.1], [0.0, 1.0]], [[1.0]])
    with pytest.raises(ioc.InputError, match="positive semidefinite"):
        QuadraticCost([[1.0, 0.0], [0.0, -1.0]], [[1.0]])
    with pytest.raises(ioc.InputError, match="positive definite"):
        QuadraticCost(np.eye(2), [[0.0]])
    assert QuadraticCost(np.diag([1.0, 0.0]), np.eye(1)).S[1, 1] == 0.0  # singular S is allowed


def test_cost_lqr_works_where_python_control_symmetry_check_is_absolute():
    sc = ioc.get_scenario("f16-diagonal")
    S = 1e9 * np.array([[1.0, 0.3, 0.0], [0.3, 1.0, 0.0], [0.0, 0.0, 1.0]])
    S[0, 1] *= 1 + 1e-13
    K, P = QuadraticCost(S, [[1.0]]).lqr(sc.system)
    assert np.isfinite(K).all() and np.allclose(P, P.T)


@pytest.mark.parametrize("dt", [None, 0.05])
def test_lqr_is_python_controls_lqr(dt):
    """ioc.core.riccati.lqr makes python-control's own SciPy calls: the same K and P as control.lqr / dlqr."""
    import control

    from ioc.core.riccati import lqr

    rng = np.random.default_rng(3)
    for n, m in ((2, 1), (4, 2), (6, 2)):
        A = rng.standard_normal((n, n)) - (0.0 if dt else 2.0) * np.eye(n)
        A = A / max(1.0, 1.05 * np.abs(np.linalg.eigvals(A)).max()) if dt else A
        B = rng.standard_normal((n, m))
        G = rng.standard_normal((n, n))
        S, R = G @ G.T + np.eye(n), np.diag(rng.uniform(0.5, 2.0, m))
        K, P = lqr(LinearSystem(A, B, dt=dt), S, R)
        Kc, Pc, _ = (control.lqr if dt is None else control.dlqr)(A, B, S, R)
        np.testing.assert_allclose(K, Kc, rtol=1e-13, atol=0)
        np.testing.assert_allclose(P, (Pc + Pc.T) / 2, rtol=1e-13, atol=0)
    with pytest.raises(ioc.SolverError, match="LQR re-solve failed"):
        lqr(LinearSystem(np.eye(2), np.zeros((2, 1)), dt=dt), np.eye(2), np.eye(1))  # not stabilisable


@pytest.mark.parametrize("kwargs, match", [
    (dict(t=np.r_[0.0, 0.1, 0.1, 0.3]), "strictly increasing"),
    (dict(t=[0.0, 0.1]), "at least 3 are needed"),
    (dict(X=np.ones((4, 2)) * np.nan), "X has a non-finite"),
    (dict(U=np.ones((5, 1))), "U has shape"),
    (dict(V=np.ones((4, 2))), "V has shape"),
    (dict(xi=np.array([1.0, np.inf, 1.0, 1.0])), "xi has a non-finite"),
])
def test_trajectory_validation_names_the_field(kwargs, match):
    base = dict(t=np.linspace(0, 0.3, 4), X=np.ones((4, 2)), U=np.zeros((4, 1)))
    base.update(kwargs)
    with pytest.raises(ioc.InputError, match=match):
        Trajectory(**base)


def test_xi_may_hold_nan_and_all_nan_means_unmeasured():
    tr = _traj(xi=np.r_[1.0, np.full(10, np.nan)])
    assert tr.utility_mask.sum() == 1
    assert _traj(xi=np.full(11, np.nan)).xi is None


def test_dataset_checks_consistent_dimensions():
    with pytest.raises(ioc.InputError, match=r"\(n, m\) = \(3, 1\)"):
        ioc.Dataset.of([_traj(), _traj(n=3)])
    with pytest.raises(ioc.InputError, match="at least one trajectory"):
        ioc.Dataset(())
    with pytest.raises(ioc.InputError, match="the system has"):
        ioc.Dataset.of(_traj(), system=(np.eye(3), np.ones((3, 1))))
    ds = ioc.Dataset.of([_traj(), _traj(V=np.ones((11, 1)))])
    assert ds.has_probe and not ds.has_utility and ds.n_samples == 22
