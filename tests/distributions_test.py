"""ioc.core.distributions: the quantiles and tail probabilities agree with scipy.stats' distributions."""

import numpy as np
import pytest
from scipy import stats

from ioc.core.distributions import fisher_isf, fisher_sf, normal_quantile, student_quantile


@pytest.mark.parametrize("p", [1e-6, 0.005, 0.5, 0.975, 0.999])
def test_normal_quantile(p):
    assert normal_quantile(p) == pytest.approx(stats.norm.ppf(p), rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("df", [1.0, 2.5, 30.0, np.inf])
def test_student_quantile_broadcasts_over_dof(df):
    p = np.array([0.9, 0.995])
    np.testing.assert_allclose(student_quantile(p, df), stats.t.ppf(p, df), rtol=1e-10)
    assert np.isnan(student_quantile(0.975, 0.0)) == np.isnan(stats.t.ppf(0.975, 0.0))


@pytest.mark.parametrize("dfn, dfd", [(1.0, 5.0), (2.7, 11.3), (6.0, 1e4)])
def test_fisher_tail_and_quantile(dfn, dfd):
    for q in (1e-4, 0.01, 0.3):
        x = fisher_isf(q, dfn, dfd)
        assert x == pytest.approx(stats.f.isf(q, dfn, dfd), rel=1e-9)
        assert fisher_sf(x, dfn, dfd) == pytest.approx(q, rel=1e-8)
    assert fisher_sf(0.0, dfn, dfd) == pytest.approx(1.0)
