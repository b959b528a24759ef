"""Quantiles and tail probabilities of the normal, Student t and F distributions.

These are the ``scipy.special`` functions that ``scipy.stats``' distributions call themselves
(``norm.ppf`` is ``ndtri``, ``t.ppf`` is ``stdtrit``, ``f.sf`` is ``fdtrc``, ``f.isf`` is
``fdtri`` at ``1 - q``), without importing ``scipy.stats``: that import parses every
distribution's docstring and took about a second of CPU on the 2-core test machine, as much as
reading a 10⁶-row CSV (issue 32). Arguments broadcast; out-of-range ones give NaN, as in
``scipy.stats``.
"""

from __future__ import annotations

__all__ = ["normal_quantile", "student_quantile", "fisher_sf", "fisher_isf"]


def normal_quantile(p):
    """The standard normal's ``p`` quantile (``scipy.stats.norm.ppf``).

    Examples
    --------
    >>> round(float(normal_quantile(0.975)), 6)
    1.959964
    """
    from scipy.special import ndtri

    return ndtri(p)


def student_quantile(p, df):
    """Student's t quantile at ``p`` with ``df`` degrees of freedom (``scipy.stats.t.ppf``; ``df`` may be inf).

    Examples
    --------
    >>> round(float(student_quantile(0.975, 3)), 6)
    3.182446
    """
    from scipy.special import stdtrit

    return stdtrit(df, p)


def fisher_sf(x, dfn, dfd):
    """The F distribution's survival function ``P(F > x)`` (``scipy.stats.f.sf``; real degrees of freedom).

    Examples
    --------
    >>> round(float(fisher_sf(3.0, 2.5, 7.3)), 6)
    0.106269
    """
    from scipy.special import fdtrc

    return fdtrc(dfn, dfd, x)


def fisher_isf(q, dfn, dfd):
    """The F distribution's upper ``q`` quantile (``scipy.stats.f.isf``).

    Examples
    --------
    >>> round(float(fisher_isf(0.01, 2.5, 7.3)), 6)
    8.605796
    """
    from scipy.special import fdtri

    return fdtri(dfn, dfd, 1.0 - q)
