"""Expert gain estimation from states and inputs (paper eq. 7 and 8).

The expert's own input is ``U - V`` (the known probe removed). Least squares fits
``U - V = -X K'`` over all samples; the total-least-squares variant reads ``K`` off the
``m`` smallest right singular directions of ``[X, U - V]`` with each column scaled by its
estimated noise level (:mod:`ioc.noise`), which is consistent when states *and* inputs carry
noise. Both work on the triangular factor of ``[X, U - V]`` (``Z = Q Rz``), so the samples are
read once and no SVD of a million-row matrix is formed.
"""

from __future__ import annotations

import numpy as np

from ..core.linalg import qr_reduce
from ..data.dataset import Dataset
from ..errors import InputError, NotIdentifiableError
from .noise import estimate_noise

__all__ = ["estimate_gain", "gain_from_factor", "GAIN_ESTIMATORS"]

GAIN_ESTIMATORS = ("ls", "tls")


def gain_from_factor(Rz: np.ndarray, n: int, samples: int, method: str = "ls", noise=None) -> np.ndarray:
    """``K̂`` (m, n) from the triangular factor ``Rz`` of ``[X, U - V]``.

    ``noise`` (n + m,): the white-noise level of each column, for ``"tls"``.
    """
    if method not in GAIN_ESTIMATORS:
        raise InputError(f"gain estimator must be one of {GAIN_ESTIMATORS}, got {method!r}")
    sv = np.linalg.svd(Rz[:, :n], compute_uv=False)
    rank = int(np.sum(sv > samples * np.finfo(float).eps * sv.max())) if sv.size and sv.max() > 0 else 0
    if rank < n:
        raise NotIdentifiableError(
            f"the states span only {rank} of {n} directions, so the expert gain cannot be estimated; "
            "record trajectories from more initial states")
    if method == "ls":
        Kt, *_ = np.linalg.lstsq(Rz[:, :n], -Rz[:, n:], rcond=None)
        return Kt.T
    rms = np.linalg.norm(Rz, axis=0) / np.sqrt(samples)  # column RMS of Z
    # Noise levels below rounding (sqrt(eps) of the column's size) count as that: an exact column is
    # weighted as nearly exact without an unbounded dynamic range in the scaling.
    scale = np.zeros(Rz.shape[1]) if noise is None else np.asarray(noise, float)
    scale = np.maximum(scale, np.sqrt(np.finfo(float).eps) * np.where(rms > 0, rms, 1.0))
    _, _, Vt = np.linalg.svd(Rz / scale, full_matrices=False)
    N = Vt[n:].T / scale[:, None]  # null directions in original units, (n+m, m)
    top, bot = N[:n], N[n:]
    # columns of [K'; I] span the null space: K' = top · bot⁻¹
    Kt = np.linalg.solve(bot.T, top.T).T
    return Kt.T


def pooled_noise(noise, dataset) -> np.ndarray:
    """Per-column noise level of ``[X, U - V]`` pooled over trajectories (RMS weighted by samples)."""
    k = np.array([tr.k for tr in dataset], float)
    Z = np.hstack([noise.x, noise.u])
    return np.sqrt((k[:, None] * Z ** 2).sum(axis=0) / k.sum())


def estimate_gain(dataset: Dataset, method: str = "ls") -> np.ndarray:
    """Estimate the expert gain ``K̂_e`` (m, n) with ``u_expert = -K̂_e x``.

    Parameters
    ----------
    dataset : Dataset
    method : {"ls", "tls"}
        ``"ls"``: eq. 7, ``K̂' = -(X'X)⁻¹ X'(U - V)``. ``"tls"``: eq. 8's SVD variant
        (total least squares on ``[X, U - V]`` with each column scaled by its noise level).

    Returns
    -------
    ndarray, shape (m, n)
        The gain of ``u_expert = -K̂_e x`` (python-control's sign convention, as :func:`lqr`'s ``K``).

    Raises
    ------
    NotIdentifiableError
        When the states do not span all directions (``X'X`` singular).
    InputError
        An unknown ``method``.

    See Also
    --------
    gain_error : Compares the estimate with another gain.
    lqr : The gain a cost implies, to compare with this one.
    numpy.linalg.lstsq : The least-squares solve of eq. 7.

    Examples
    --------
    Noise-free data give the expert's gain to rounding:

    >>> import numpy as np
    >>> import ioc
    >>> scenario = ioc.get_scenario("f16-nondiagonal")
    >>> K = ioc.estimate_gain(scenario.dataset())
    >>> np.round(K, 4)
    array([[-0.05  ,  0.0852,  0.7235]])
    >>> ioc.gain_error(K, scenario.truth()["K"]) < 1e-10
    True
    >>> K.shape == ioc.estimate_gain(scenario.dataset(), "tls").shape
    True
    """
    if method not in GAIN_ESTIMATORS:
        raise InputError(f"gain estimator must be one of {GAIN_ESTIMATORS}, got {method!r}")
    Rz = qr_reduce(np.hstack([tr.X, tr.expert_input]) for tr in dataset)
    noise = None
    if method == "tls":

        noise = pooled_noise(estimate_noise(dataset), dataset)
    return gain_from_factor(Rz, dataset.n, dataset.n_samples, method, noise)
