"""Expert gain estimation from states and inputs (paper eq. 7 and 8).

The expert's own input is ``U - V`` (the known probe removed). Least squares fits
``U - V = -X K'`` over all samples; the total-least-squares variant reads ``K`` off the
``m`` smallest right singular directions of ``[X, U - V]`` with each column scaled by its
estimated noise level, which is consistent when states *and* inputs carry noise. The noise
level of a channel is read off its second differences (a smooth signal sampled finely has
almost none, white noise of variance σ² gives 6σ²).
"""

from __future__ import annotations

import numpy as np

from .errors import InputError, NotIdentifiableError
from .linalg import qr_reduce
from .model import Dataset

__all__ = ["estimate_gain", "noise_level", "GAIN_ESTIMATORS"]

GAIN_ESTIMATORS = ("ls", "tls")


def estimate_gain(dataset: Dataset, method: str = "ls") -> np.ndarray:
    """Estimate the expert gain ``K̂_e`` (m, n) with ``u_expert = -K̂_e x``.

    Parameters
    ----------
    dataset : Dataset
    method : {"ls", "tls"}
        ``"ls"``: eq. 7, ``K̂' = -(X'X)⁻¹ X'(U - V)``. ``"tls"``: eq. 8's SVD variant
        (total least squares on ``[X, U - V]`` with each column scaled to unit RMS).

    Raises
    ------
    NotIdentifiableError
        When the states do not span all directions (``X'X`` singular).
    """
    if method not in GAIN_ESTIMATORS:
        raise InputError(f"gain estimator must be one of {GAIN_ESTIMATORS}, got {method!r}")
    n = dataset.n
    # One tall-skinny QR of [X, U - V]: both estimators are exact on its triangular factor
    # (Z = Q Rz), so the samples are read once and no SVD of a million-row matrix is formed.
    Rz = qr_reduce(np.hstack([tr.X, tr.expert_input]) for tr in dataset)
    sv = np.linalg.svd(Rz[:, :n], compute_uv=False)
    k = dataset.n_samples
    rank = int(np.sum(sv > k * np.finfo(float).eps * sv.max())) if sv.size and sv.max() > 0 else 0
    if rank < n:
        raise NotIdentifiableError(
            f"the states span only {rank} of {n} directions, so the expert gain cannot be estimated; "
            "record trajectories from more initial states")
    if method == "ls":
        Kt, *_ = np.linalg.lstsq(Rz[:, :n], -Rz[:, n:], rcond=None)
        return Kt.T
    scale = noise_level(dataset)
    rms = np.linalg.norm(Rz, axis=0) / np.sqrt(k)  # column RMS of Z
    scale = np.where(scale > 1e-9 * rms, scale, np.where(rms > 0, rms, 1.0))
    _, _, Vt = np.linalg.svd(Rz / scale, full_matrices=False)
    N = Vt[n:].T / scale[:, None]  # null directions in original units, (n+m, m)
    top, bot = N[:n], N[n:]
    # columns of [K'; I] span the null space: K' = top · bot⁻¹
    Kt = np.linalg.solve(bot.T, top.T).T
    return Kt.T


def noise_level(dataset: Dataset) -> np.ndarray:
    """Estimated white-noise standard deviation of each column of ``[X, U - V]`` (n + m,).

    Pooled over trajectories from second differences: ``var(y[k+1] - 2y[k] + y[k-1]) = 6σ²``
    for white noise, while a smooth signal contributes only O(h⁴).
    """
    num, den = 0.0, 0
    for tr in dataset:
        Z = np.hstack([tr.X, tr.expert_input])
        d2 = Z[2:] - 2 * Z[1:-1] + Z[:-2]
        num = num + np.sum(d2 ** 2, axis=0) / 6.0
        den += d2.shape[0]
    return np.sqrt(num / max(den, 1))
