"""What the data can and cannot determine (DESIGN §4).

- :func:`policy_iteration_rank` — rank of the off-policy PI regressor against the
  ``n(n+1)/2 + nm`` it needs (persistent excitation); :func:`check_persistent_excitation`
  raises :class:`NotPersistentlyExcitingError` when it falls short.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .equations import policy_evaluation_system
from .errors import NotPersistentlyExcitingError
from .linalg import vech_size

__all__ = ["RankReport", "numerical_rank", "feature_block_scales", "policy_iteration_rank",
           "check_persistent_excitation"]

#: Relative singular-value threshold for numerical rank (after column normalisation).
RANK_RTOL = 1e-8


@dataclass(frozen=True)
class RankReport:
    """Rank of a regressor against the rank it needs."""

    name: str
    rank: int
    needed: int
    singular_values: np.ndarray
    condition: float

    @property
    def ok(self) -> bool:
        return self.rank >= self.needed

    def as_dict(self) -> dict:
        return {"rank": self.rank, "needed": self.needed, "condition": self.condition}


def numerical_rank(M: np.ndarray, rtol: float = RANK_RTOL, scales=None):
    """Rank of ``M`` after dividing each column by its scale: ``(rank, singular values, condition)``.

    Column scaling makes the tolerance independent of the units of each unknown. ``scales``
    defaults to the column norms; pass the size a column *would* have without cancellation
    (see :func:`feature_block_scales`) so that a column that cancels to rounding level counts
    as missing rather than being blown up to unit norm.
    """
    M = np.asarray(M, float)
    norms = np.linalg.norm(M, axis=0) if scales is None else np.asarray(scales, float).copy()
    norms[norms == 0] = 1.0
    sv = np.linalg.svd(M / norms, compute_uv=False)
    if sv.size == 0 or sv[0] == 0:
        return 0, sv, float("inf")
    rank = int(np.sum(sv > rtol * sv[0]))
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    return rank, sv, cond


def feature_block_scales(reduced_moments: np.ndarray, C: np.ndarray, n: int) -> np.ndarray:
    """Per column of ``C``, the sum over the δxx/Ixx/Ixu feature blocks of each block's norm.

    On pure expert data ``Ixu + Ixx K'`` cancels: the column is tiny although each block is
    not. Measuring columns against this scale exposes the cancellation.
    """
    p = vech_size(n)
    blocks = (slice(0, p), slice(p, 2 * p), slice(2 * p, C.shape[0]))
    return sum(np.linalg.norm(reduced_moments[:, b] @ C[b], axis=0) for b in blocks)


def policy_iteration_rank(reduced_moments: np.ndarray, K: np.ndarray, R=None) -> RankReport:
    """Rank of the PI regressor (eq. 12) at gain ``K`` from the QR-reduced window moments.

    The rank does not depend on ``R`` (an invertible column transform); ``R = I`` by default.
    """
    K = np.atleast_2d(np.asarray(K, float))
    m, n = K.shape
    R = np.eye(m) if R is None else R
    C, _ = policy_evaluation_system(K, R, np.zeros((n, n)))
    rank, sv, cond = numerical_rank(reduced_moments @ C, scales=feature_block_scales(reduced_moments, C, n))
    return RankReport("policy-iteration regressor", rank, vech_size(n) + n * m, sv, cond)


def check_persistent_excitation(dataset, reduced_moments, K, method: str) -> RankReport:
    """Raise :class:`NotPersistentlyExcitingError` unless the PI regressor has full rank.

    Data without any known probe are refused even when noise lifts the numerical rank: the
    extra directions then come from noise alone.
    """
    report = policy_iteration_rank(reduced_moments, K)
    remedy = ("record exploratory trajectories with a known probing signal (v columns), "
              "e.g. a sum of sinusoids added to the expert input")
    if not report.ok:
        raise NotPersistentlyExcitingError(
            f"{method}: not persistently exciting: the policy-iteration regressor has rank {report.rank} "
            f"of {report.needed} needed; {remedy}", rank=report.rank, needed=report.needed)
    if not dataset.has_probe:
        raise NotPersistentlyExcitingError(
            f"{method}: not persistently exciting: no trajectory carries a known probe, so the rank "
            f"{report.rank} of {report.needed} comes from noise alone; {remedy}",
            rank=report.rank, needed=report.needed)
    return report
