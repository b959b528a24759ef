"""Published cases, second part (issue 30, items 5, 7, 9, 11): costs outside the model, the deadbeat
plant, Priess et al.'s LMI, and what the messages claim.

The data come from :mod:`published_cases_test` (python-control's ``lqr``/``dlqr`` and
``forced_response``, independent of ``ioc.simulate``). python-control's ``test_dare``
(``mateqn_test.py``) solves the DARE for an indefinite ``Q = [[2, 1], [1, 0]]``: its gain is
stabilising, but no cost with ``S ⪰ 0`` gives it.
"""

import numpy as np
import pytest
from published_cases_test import DEADBEAT, arrays, data, expert

import ioc

DARE_INDEFINITE = dict(A=[[-0.6, 0.0], [-0.1, -0.4]], B=[[2.0, 1.0], [0.0, 1.0]], Q=[[2.0, 1.0], [1.0, 0.0]],
                       R=np.eye(2), dt=1.0)


@pytest.fixture(scope="module")
def dare_indefinite():
    assert np.linalg.eigvalsh(np.asarray(DARE_INDEFINITE["Q"])).min() < 0  # the published Q is indefinite
    return data(DARE_INDEFINITE, "all")


@pytest.mark.parametrize("method", ["hippocampal", "oneshot", "sdp", "utility-ls"])
def test_indefinite_published_cost_is_reported_not_a_valid_cost_by_every_method(dare_indefinite, method):
    r = ioc.fit(dare_indefinite, method)
    assert not r.success  # never certified as if it were a cost of the model
    assert np.linalg.eigvalsh(r.S).min() >= -1e-9 * np.abs(r.S).max()  # what is returned lies inside S ⪰ 0
    assert np.linalg.eigvalsh(r.R).min() > 0
    assert any("not a valid cost" in w for w in r.warnings)  # the shared sentence (ioc.methods.cone)


# ---- the deadbeat plant (python-control's dlqr test: A = 0, B = 1, so K = 0 for every cost) ----------

@pytest.fixture(scope="module")
def deadbeat_all():
    np.testing.assert_array_equal(expert(DEADBEAT)[0], [[0.0]])
    return data(DEADBEAT, "all")


def test_hippocampal_recovers_the_deadbeat_cost(deadbeat_all):
    # a zero expert gain: the gain error is measured against the data's scale, not against ‖K̂‖ = 0
    r = ioc.fit(deadbeat_all, "hippocampal")
    _, _, Q, R, _ = arrays(DEADBEAT)
    assert r.success
    np.testing.assert_allclose(r.S, Q, rtol=1e-9)
    np.testing.assert_allclose(r.R, R, rtol=1e-9)
    assert np.abs(r.K).max() < 1e-12


@pytest.mark.parametrize("utility", ["none", "expert"])
def test_sdp_residual_mode_on_the_deadbeat_plant_returns_a_member(utility):
    # B'P(A - BK) = RK holds for every cost here (both sides vanish): the residual weights must not divide by it
    ds = data(DEADBEAT, utility)
    r = ioc.fit(ds, "sdp", normalize="trace", mode="residual")
    assert np.linalg.eigvalsh(r.S).min() >= 0 and np.linalg.eigvalsh(r.R).min() > 0
    assert np.abs(r.K).max() < 1e-12  # every cost gives the deadbeat gain
    if utility == "expert":  # u = 0 there, so the utility x'Sx fixes S
        np.testing.assert_allclose(r.S, arrays(DEADBEAT)[2], rtol=1e-8)
    else:
        assert np.trace(r.R) == pytest.approx(1.0)
