"""The Cramér–Rao bound of the utility regression's data (errors in variables), and false_alarms.py's use of it."""

import sys
from pathlib import Path

import numpy as np
import pytest

from ioc.assess.crlb import utility_information
from ioc.core.linalg import unvech, vech, vech_size

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))
import false_alarms as fa  # noqa: E402


def _full_information(Z0, S, R, sz, sxi, phi):
    """Fisher information of (vech S, vech R, every sample's (x⁰, u⁰)) from a central-difference Jacobian.

    The observations are each channel's samples and ξ; each channel's noise covariance is
    ``diag(s) Γ diag(s)``, ``Γ`` the AR(1) correlation (the identity at φ = 0), inverted densely.
    """
    N, q = Z0.shape
    n, m = S.shape[0], R.shape[0]
    pn, p = vech_size(n), vech_size(n) + vech_size(m)

    def mean(par):
        Z = par[p:].reshape(N, q)
        Sm, Rm = unvech(par[:pn], n), unvech(par[pn:p], m)
        xi = np.einsum("ki,ij,kj->k", Z[:, :n], Sm, Z[:, :n]) + np.einsum("ki,ij,kj->k", Z[:, n:], Rm, Z[:, n:])
        return np.concatenate([Z.T.ravel(), xi])  # channel by channel, then ξ

    par = np.concatenate([vech(S), vech(R), Z0.ravel()])
    h = 1e-5
    J = np.column_stack([(mean(par + h * e) - mean(par - h * e)) / (2 * h) for e in np.eye(par.size)])
    gamma = phi ** np.abs(np.subtract.outer(np.arange(N), np.arange(N)))
    cov = np.zeros((J.shape[0],) * 2)
    for j, s in enumerate(list(sz.T) + [sxi]):
        cov[j * N:(j + 1) * N, j * N:(j + 1) * N] = np.outer(s, s) * gamma
    return J.T @ np.linalg.solve(cov, J), p


@pytest.mark.parametrize("phi", [0.0, 0.9])
@pytest.mark.parametrize("n,m", [(2, 1), (1, 2)])
def test_the_bound_is_the_inverse_information_of_the_whole_errors_in_variables_model(phi, n, m):
    # eliminating each sample's unknown (x⁰, u⁰) must give the cost's block of the full inverse, with every
    # sample's noise of its own size (proportional noise) and AR(1) correlation along time
    rng = np.random.default_rng()
    N = 10
    A = rng.standard_normal((n, n))
    S, R = A @ A.T + 0.5 * np.eye(n), np.diag(rng.uniform(0.5, 2.0, m))
    Z0 = rng.standard_normal((N, n + m))
    sz, sxi = 0.1 * rng.uniform(0.5, 2.0, (N, n + m)), 0.2 * rng.uniform(0.5, 2.0, N)
    full, p = _full_information(Z0, S, R, sz, sxi, phi)
    expected = np.linalg.inv(full)[:p, :p]
    got = np.linalg.inv(utility_information(Z0[:, :n], Z0[:, n:], S, R, sz[:, :n], sz[:, n:], sxi, phi=phi))
    scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
    assert np.abs(got - expected).max() <= 1e-6 * scale.max()
    assert np.all(np.abs(got - expected) <= 1e-5 * scale)


def test_white_noise_weighs_each_sample_by_its_utilitys_error_variance():
    # the closed form: each sample's information φφ' / (σ_ξ² + g' Σ_z g), g = 2 (S x⁰, R u⁰); doubling every
    # noise level quarters the information
    rng = np.random.default_rng()
    X, U = rng.standard_normal((30, 3)), rng.standard_normal((30, 1))
    S, R = np.diag([1.0, 2.0, 3.0]), np.array([[0.5]])
    one = utility_information(X, U, S, R, 0.01, 0.02, 0.05)
    assert np.allclose(utility_information(X, U, S, R, 0.02, 0.04, 0.1), one / 4, rtol=1e-12)
    # noise-free states and inputs: the plain regression's information, Φ'Φ / σ_ξ²
    F = np.column_stack([X[:, 0] ** 2, 2 * X[:, 0] * X[:, 1], 2 * X[:, 0] * X[:, 2], X[:, 1] ** 2,
                         2 * X[:, 1] * X[:, 2], X[:, 2] ** 2, U[:, 0] ** 2])
    assert np.allclose(utility_information(X, U, S, R, 0.0, 0.0, 0.05), F.T @ F / 0.05 ** 2, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(F.T @ F / 0.05 ** 2 - one) > -1e-9 * np.abs(one).max())


CASE = {"block": "clean", "gen": "ioc-sim", "plant": "random", "design": "three-short", "level": 0.01, "seed": 4,
        "method": "utility-ls"}


@pytest.mark.parametrize("kind", ["white", "ar1"])
def test_the_utility_alone_carries_less_information_than_the_full_likelihood(kind):
    # the full likelihood's samples are the errors-in-variables model with (x⁰, u⁰) on the closed loop: a
    # restriction of the nuisance, so its bound (with A, B unknown) can only be smaller; a refused
    # utility-ls record gets both, and the rule reads the method's own
    rec = fa._add_bounds({"outcome": "refused", "case": dict(CASE, kind=kind)}, dict(CASE, kind=kind), given=False)
    assert 0 < rec["crb_own"] < rec["crb_method"] < np.inf
    assert fa._justified(rec) == (rec["crb_method"] >= fa.JUSTIFIED)
    # backfilling leaves recorded bounds as they are
    assert fa._add_bounds(dict(rec, crb_method=0.0), rec["case"], given=False, backfill=True)["crb_method"] == 0.0


def _refused(method, **bounds):
    return dict({"outcome": "refused", "case": dict(CASE, method=method, kind="ar1")}, **bounds)


def test_utility_ls_refusals_are_judged_by_the_bound_of_the_data_it_reads():
    J = fa.JUSTIFIED
    # utility-ls: its own data's bound decides, whatever the full likelihood's says
    assert fa._justified(_refused("utility-ls", crb_own=J / 5, crb_method=2 * J))
    assert not fa._justified(_refused("utility-ls", crb_own=2 * J, crb_method=J / 2))
    # no method bound recorded (older records): the full likelihood's
    assert fa._justified(_refused("utility-ls", crb_own=2 * J))
    assert fa._justified(_refused("utility-ls", crb_own=J / 5, crb_method=float("inf")))
    # the other methods read the dynamics too: the full likelihood's bound, a utility-only one ignored
    assert not fa._justified(_refused("oneshot", crb_own=J / 5, crb_method=2 * J))
    assert fa._justified(_refused("oneshot", crb_own=2 * J))
    # an answer is never a justified refusal, nor a refusal without any bound
    assert not fa._justified(dict(_refused("utility-ls", crb_method=2 * J), outcome="ok"))
    assert not fa._justified(_refused("utility-ls"))
