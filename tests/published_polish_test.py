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
