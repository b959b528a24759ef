"""From checked columns to trajectories: grouping by id, the time check, several files as one dataset."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ...errors import InputError
from ..model import Trajectory
from .layout import Layout

__all__ = ["Columns", "trajectories"]


@dataclass
class Columns:
    """The numeric cells of one file, checked, with the trajectory of each row.

    Attributes
    ----------
    name : str
        The file, for messages.
    layout : Layout
        Where our columns are; ``data``'s columns follow ``layout.numeric``.
    data : ndarray, shape (k, len(layout.numeric))
        Finite values; NaN only in ``xi`` where the cell is empty (not measured).
    codes : ndarray of int, shape (k,), or None
        Row ``r`` belongs to trajectory ``ids[codes[r]]``; ``None``: no trajectory column.
    ids : list of str
        Trajectory ids in order of first appearance.
    where : callable
        ``where(r)`` locates data row ``r`` in messages (``"line 12"``, ``"row 11"``).
    """

    name: str
    layout: Layout
    data: np.ndarray
    codes: np.ndarray | None
    ids: list
    where: Callable[[int], str]


def trajectories(cols: Columns, default_id: str) -> list:
    """The trajectories of one file (rows grouped by id, in order of first appearance).

    ``default_id`` names the single trajectory of a file without a trajectory column.
    """
    data, lay, name = cols.data, cols.layout, cols.name
    n, m = lay.n, lay.m
    if cols.codes is None:
        codes, ids = np.zeros(data.shape[0], dtype=np.intp), [default_id]
    else:
        codes, ids = cols.codes, cols.ids
    # Rows of one trajectory are usually contiguous: then slices, no gather.
    order = None if np.all(codes[1:] >= codes[:-1]) else np.argsort(codes, kind="stable")
    cs = codes if order is None else codes[order]
    bounds = np.searchsorted(cs, np.arange(len(ids) + 1))
    t = data[:, 0] if order is None else data[order, 0]
    bad = np.flatnonzero((np.diff(t) <= 0) & (cs[1:] == cs[:-1])) + 1
    if bad.size:
        r = int(bad.min() if order is None else order[bad].min())
        raise InputError(f"{name}: {cols.where(r)}: t is not strictly increasing within trajectory "
                         f"{ids[codes[r]]!r}")
    c_u, c_v = 1 + n, 1 + n + m
    out = []
    for g, tid in enumerate(ids):
        sel = slice(bounds[g], bounds[g + 1]) if order is None else order[bounds[g]:bounds[g + 1]]
        d = data[sel]
        V = d[:, c_v:c_v + m] if lay.has_v else None
        if V is not None and not V.any():
            V = None  # an all-zero probe is a pure expert trajectory
        xi = d[:, -1] if lay.has_xi else None
        try:
            # checked here and by the reader: kept as views of its buffer, not copied
            out.append(Trajectory._checked(d[:, 0], d[:, 1:c_u], d[:, c_u:c_v], V, xi, name=tid))
        except InputError as exc:
            raise InputError(f"{name}: trajectory {tid!r}: {exc}") from None
    return out
