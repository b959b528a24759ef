"""The dataset, and every form of data that becomes one (docs/design.md §2).

:class:`Dataset` holds trajectories of one ``(n, m)`` in one time domain; :func:`as_dataset` and
the ``Dataset`` constructor take the other forms too: a pandas DataFrame, a path of data files,
or arrays ``(t, X, U[, V, xi])``. :func:`read_csv` reads files (:mod:`ioc.data.formats`).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.linalg import zero_order_hold_matrices
from ..errors import DataWarning, InputError, warn_at_caller
from .formats import expand, read_one, stem
from .formats.frames import frame_layout, is_frame, trajectories_from_frame
from .formats.layout import ignored_note
from .formats.tables import trajectories
from .model import LinearSystem, Trajectory, TrajectorySet, check_dt

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from ..core.hints import Columns, PathLike, SystemLike

__all__ = ["Dataset", "as_dataset", "read_csv", "describe"]


@dataclass(frozen=True)
class Dataset(TrajectorySet):
    """A set of trajectories of the same (n, m), optionally with the system they came from.

    Parameters
    ----------
    trajectories : sequence of Trajectory, or any data form :func:`as_dataset` takes
        A Trajectory, a pandas DataFrame with the data CSV's columns (``trajectory``, ``t``,
        ``x1..``, ``u1..``, ``v1..``, ``xi``) or python-control's ``to_pandas()`` names
        (:mod:`ioc.data.formats.frames`), a path of a data file, or arrays ``(t, X, U[, V, xi])``.
    system : LinearSystem, optional
    meta : dict, optional
    dt : float, optional
        Sampling period of discrete-time (digital controller) data; every trajectory's ``t``
        must then be uniform with this step. ``None``: continuous time, or the system's ``dt``.

    Raises
    ------
    InputError
        No trajectory, trajectories of different ``(n, m)``, a system of another size, or
        time domains that disagree.

    See Also
    --------
    read_csv : A dataset from data files.
    simulate_dataset : A dataset simulated from a system and a cost.
    get_scenario : Built-in datasets (``ioc.get_scenario(name).dataset()``).
    fit : Takes a dataset, or any form its constructor takes.

    Examples
    --------
    A dataset from arrays ``(t, X, U)`` of one trajectory:

    >>> import numpy as np
    >>> import ioc
    >>> t = np.linspace(0.0, 1.0, 11)
    >>> X = np.column_stack([np.cos(t), np.sin(t)])
    >>> ioc.Dataset((t, X, -X[:, :1]))
    Dataset(1 trajectory (0 probed), 11 samples, n=2, m=1, continuous time, 0 utility samples)

    A scenario's dataset carries its system:

    >>> data = ioc.get_scenario("f16-nondiagonal").dataset()
    >>> data
    Dataset(2 trajectories (1 probed), 2002 samples, n=3, m=1, continuous time, 2002 utility samples, with system)
    >>> [tr.name for tr in data], data.system.n
    (['expert', 'exploratory'], 3)
    """

    #: The trajectories (a tuple once built; also a Trajectory, or any form :func:`as_dataset` reads).
    trajectories: Sequence[Trajectory]
    system: LinearSystem | None = None
    meta: dict = field(default_factory=dict, compare=False)
    dt: float | None = None

    def __post_init__(self):
        trajs = self.trajectories
        if isinstance(trajs, Trajectory):
            trajs = (trajs,)
        if not (isinstance(trajs, (list, tuple)) and all(isinstance(t, Trajectory) for t in trajs)):
            # a DataFrame, a path, arrays (t, X, U[, V, xi]) or another Dataset: the forms ioc.fit takes
            other = as_dataset(trajs)
            trajs = other.trajectories
            for key, value in other.meta.items():
                self.meta.setdefault(key, value)
            if self.dt is None and other.dt is not None:
                object.__setattr__(self, "dt", other.dt)
            if self.system is None and other.system is not None:
                object.__setattr__(self, "system", other.system)
        trajs = tuple(trajs)
        if not trajs:
            raise InputError("a dataset needs at least one trajectory")
        for i, tr in enumerate(trajs):
            if not isinstance(tr, Trajectory):
                raise InputError(f"trajectory {i} is a {type(tr).__name__}, not an ioc.Trajectory")
        n, m = trajs[0].n, trajs[0].m
        for i, tr in enumerate(trajs):
            if (tr.n, tr.m) != (n, m):
                raise InputError(
                    f"trajectory {tr.name or i} has (n, m) = ({tr.n}, {tr.m}); the first has ({n}, {m})")
        system = LinearSystem.coerce(self.system)
        if system is not None and (system.n, system.m) != (n, m):
            raise InputError(f"the system has (n, m) = ({system.n}, {system.m}) but the data have ({n}, {m})")
        dt = check_dt(self.dt)
        if system is not None and system.dt is not None:
            if dt is not None and not np.isclose(dt, system.dt, rtol=1e-9, atol=0):
                raise InputError(f"the data's sampling period dt={dt:g} s disagrees with the system's "
                                 f"dt={system.dt:g} s")
            if dt is None:
                _check_discrete_reading(trajs, system)
            dt = system.dt
        elif system is not None and dt is not None:
            raise InputError(f"the data are discrete-time (dt={dt:g} s) but the system is continuous-time; "
                             "give the system file a \"dt\" (or drop dt for continuous-time data)")
        if dt is not None:
            for i, tr in enumerate(trajs):
                steps = np.diff(tr.t)
                bad = np.flatnonzero(np.abs(steps - dt) > 1e-6 * dt)
                if bad.size:
                    k = int(bad[0])
                    raise InputError(f"discrete-time data need t uniform with step dt={dt:g} s; trajectory "
                                     f"{tr.name or i} has t[{k + 1}] - t[{k}] = {steps[k]:.9g}")
        object.__setattr__(self, "trajectories", trajs)
        object.__setattr__(self, "system", system)
        object.__setattr__(self, "dt", dt)

    @classmethod
    def of(cls, trajectories: Iterable[Trajectory] | Trajectory, system: SystemLike | None = None,
           dt: float | None = None, **meta: Any) -> Dataset:
        return cls(tuple([trajectories] if isinstance(trajectories, Trajectory) else trajectories), system, meta, dt)

    @classmethod
    def from_response(cls, responses: Any, U: Any = None, V: Any = None, xi: Any = None, *,
                      gain: ArrayLike | None = None, system: SystemLike | None = None,
                      dt: float | None = None) -> Dataset:
        """A dataset of every trace of one or several python-control ``TimeResponseData``.

        The roles of the signals are those of :meth:`Trajectory.from_response` (states ``X``;
        the inputs as ``U`` unless told otherwise; ``gain=K`` for a closed loop driven by its
        probe). Trajectories are named by trace label or by position.

        Parameters
        ----------
        responses : TimeResponseData or list of them
        U, V, xi, gain
            As :meth:`Trajectory.from_response`, for every trace.
        system : LinearSystem or control.StateSpace, optional
        dt : float, optional
            The sampling period of discrete-time responses (python-control's responses do not
            carry it; ``system``'s ``dt`` otherwise).

        See Also
        --------
        Trajectory.from_response : One trace.
        fit : Takes a response as data too (the default roles).

        Examples
        --------
        >>> import numpy as np
        >>> import control
        >>> import ioc
        >>> A, B = np.array([[0.0, 1.0], [-2.0, -0.5]]), np.array([[0.0], [1.0]])
        >>> K, _, _ = control.lqr(A, B, np.eye(2), 1.0)
        >>> loop = control.ss(A - B @ K, B, np.eye(2), 0)
        >>> t = np.linspace(0.0, 5.0, 501)
        >>> runs = [control.forced_response(loop, t, np.sin(w * t), X0=[1.0, 0.0]) for w in (2.0, 3.0)]
        >>> ioc.Dataset.from_response(runs, gain=K)
        Dataset(2 trajectories (2 probed), 1002 samples, n=2, m=1, continuous time, 0 utility samples)
        """
        items = list(responses) if isinstance(responses, (list, tuple)) else [responses]
        if not items:
            raise InputError("no response given")
        trajs, several = [], len(items) > 1
        for resp in items:
            count = int(getattr(resp, "ntraces", 0) or 0)
            for j in range(max(count, 1)):
                tr = Trajectory.from_response(resp, U, V, xi, gain=gain, trace=j if count else None)
                if several or any(other.name == tr.name for other in trajs):
                    tr = replace(tr, name=str(len(trajs)))  # ids by position: distinct across the responses
                trajs.append(tr)
        return cls(tuple(trajs), system, {"source": "python-control responses" if several else "the response"}, dt)

    @property
    def is_discrete(self) -> bool:
        return self.dt is not None

    def __repr__(self) -> str:
        util = sum(int(tr.utility_mask.sum()) for tr in self.trajectories)
        probed = sum(tr.is_exploratory for tr in self.trajectories)
        time = "continuous time" if self.dt is None else f"dt={self.dt:g} s"
        system = ", with system" if self.system is not None else ""
        k = len(self.trajectories)
        return (f"Dataset({k} trajector{'y' if k == 1 else 'ies'} ({probed} probed), {self.n_samples} samples, "
                f"n={self.n}, m={self.m}, {time}, {util} utility samples{system})")

    def with_system(self, system: SystemLike | None) -> Dataset:
        return Dataset(self.trajectories, system, dict(self.meta), self.dt)

    def __getitem__(self, i: int) -> Trajectory:
        return self.trajectories[i]

    @property
    def n(self) -> int:
        return self.trajectories[0].n

    @property
    def m(self) -> int:
        return self.trajectories[0].m

    @property
    def has_utility(self) -> bool:
        return any(tr.xi is not None for tr in self.trajectories)

    def stacked(self, *fields: str) -> Sequence[np.ndarray]:
        """Row-stack a field over trajectories (``V`` as zeros where absent, ``xi`` as NaN)."""
        out = []
        for f in fields:
            parts = []
            for tr in self.trajectories:
                val = getattr(tr, f)
                if val is None:
                    val = np.zeros_like(tr.U) if f == "V" else np.full(tr.k, np.nan)
                parts.append(val)
            out.append(np.concatenate(parts, axis=0))
        return out


def _check_discrete_reading(trajs, system) -> None:
    """Refuse a discrete-time system for data without ``dt`` whose samples follow its ``(A, B)`` read as continuous.

    Data without a ``dt`` take the system's, so a continuous-time ``(A, B)`` given a ``dt`` by mistake would
    turn continuous-time samples into a wrong discrete model, and only the certificate would notice. Where
    the zero-order-hold discretisation of ``(A, B)`` predicts the next sample ten times better than
    ``(A, B)`` itself, and ``(A, B)`` misses more than a tenth of it, the mistake is named instead.
    """
    E = np.hstack(zero_order_hold_matrices(system.A, system.B, system.dt))
    pairs = [(tr.X[1:], np.hstack([tr.X[:-1], tr.U[:-1]])) for tr in trajs if tr.k > 1]
    if not pairs:
        return
    nxt = np.concatenate([p[0] for p in pairs])
    now = np.concatenate([p[1] for p in pairs])
    size = np.linalg.norm(nxt)
    if not (np.isfinite(size) and size > 0):
        return
    as_given = np.linalg.norm(nxt - now @ np.hstack([system.A, system.B]).T) / size
    as_continuous = np.linalg.norm(nxt - now @ E.T) / size
    if as_given > 0.1 and as_continuous < 0.1 * as_given:
        raise InputError(
            f"the system is discrete-time (dt={system.dt:g} s) and the data carry no dt, so they would be read "
            f"as its samples; but its (A, B) predict the next sample with {as_given:.0%} error, and the same "
            f"(A, B) read as continuous-time with {as_continuous:.2%}: give the continuous-time system (no dt), "
            "or the discretised one (e.g. control.c2d)")


def as_dataset(data, *, dt=None, columns=None) -> Dataset:
    """A :class:`Dataset` from any of the accepted data forms.

    Parameters
    ----------
    data
        A Dataset; a Trajectory or a list/tuple of them; a pandas DataFrame with the data CSV's
        columns or python-control's ``to_pandas()`` names (:mod:`ioc.data.formats.frames`); a
        path (``str`` or ``Path``) of a data file, a directory or a glob; a python-control
        ``TimeResponseData`` or a list of them (:meth:`Dataset.from_response`, its default roles);
        or arrays ``(t, X, U)``, ``(t, X, U, V)`` or ``(t, X, U, V, xi)`` of one trajectory (rows are
        samples).
    dt : float, optional
        The sampling period of discrete-time data, for every form (``--dt``).
    columns : str or dict, optional
        Renames a DataFrame's or a data file's columns to ours (``{ours: theirs}`` or
        ``"t=time,x1=theta"``, as ``--columns``); the other forms have no column names.

    Returns
    -------
    Dataset
        Columns that name no role are ignored, with a :class:`~ioc.DataWarning` and a note in
        ``meta["notes"]``.

    Raises
    ------
    InputError
        Anything else, naming its type; ``columns=`` for a form without column names.

    Examples
    --------
    >>> import numpy as np
    >>> import pandas as pd
    >>> from ioc.data.dataset import as_dataset
    >>> t = np.arange(5) * 0.1
    >>> frame = pd.DataFrame({"time": t, "theta": np.cos(t), "u[0]": -np.cos(t)})
    >>> as_dataset(frame, columns={"x1": "theta"}, dt=0.1)
    Dataset(1 trajectory (0 probed), 5 samples, n=1, m=1, dt=0.1 s, 0 utility samples)
    """
    if columns is not None and not (is_frame(data) or isinstance(data, (str, os.PathLike))):
        raise InputError(f"columns= renames the columns of a DataFrame or a data file; {describe(data)} has no "
                         "column names")
    out = _as_dataset(data, columns)
    if dt is not None and check_dt(dt) != out.dt:
        out = Dataset(out.trajectories, out.system, dict(out.meta), dt)
    return out


def _as_dataset(data, columns) -> Dataset:
    if isinstance(data, Dataset):
        return data
    if isinstance(data, Trajectory):
        return Dataset((data,))
    if is_frame(data):
        source = "the DataFrame"
        lay = frame_layout(data, columns, source=source)
        meta = {"source": source}
        if lay.ignored:
            note = ignored_note(source, lay.ignored)
            warn_at_caller(note, DataWarning)
            meta["notes"] = [note]
        return Dataset(trajectories_from_frame(data, columns, source=source), meta=meta)
    if isinstance(data, (str, os.PathLike)):
        return read_csv(data, columns=columns)
    if _is_response(data) or (isinstance(data, (list, tuple)) and data and all(map(_is_response, data))):
        return Dataset.from_response(data)
    if isinstance(data, (list, tuple)) and data and all(isinstance(t, Trajectory) for t in data):
        return Dataset(tuple(data))
    if isinstance(data, tuple) and 3 <= len(data) <= 5 and not any(isinstance(a, Trajectory) for a in data):
        return Dataset((Trajectory(*data),), meta={"source": "arrays"})
    raise InputError("data must be an ioc.Dataset, an ioc.Trajectory or a list of them, a pandas DataFrame, a path "
                     "of a data file, a python-control TimeResponseData, or a tuple of arrays (t, X, U[, V, xi]); "
                     f"got {describe(data)}")


def _is_response(obj) -> bool:
    """A python-control ``TimeResponseData`` (without importing python-control)."""
    return type(obj).__name__ == "TimeResponseData" or (
        type(obj).__module__.split(".")[0] == "control" and hasattr(obj, "time") and hasattr(obj, "ntraces"))


def describe(obj) -> str:
    if isinstance(obj, (list, tuple)):
        inner = sorted({type(v).__name__ for v in obj})
        return f"a {type(obj).__name__} of {len(obj)} ({', '.join(inner) or 'empty'})"
    return type(obj).__name__


def read_csv(path: PathLike | Sequence[PathLike], system: SystemLike | None = None,
             columns: Columns | None = None) -> Dataset:
    """Read a data file, or several as one dataset, into a :class:`~ioc.model.Dataset`.

    Parameters
    ----------
    path : str or Path
        A data CSV (``.csv``, or gzip-compressed ``.csv.gz``), a Parquet file, a directory
        (its ``*.csv``, ``*.csv.gz`` and ``*.parquet`` files) or a glob pattern such as
        ``"runs/*.csv"``.
    system : LinearSystem, optional
        Attached to the dataset.
    columns : str or dict, optional
        Renames the file's columns to ours: ``{ours: theirs}`` or ``"t=time,x1=theta"``
        (:func:`ioc.data.formats.columns.parse_columns`); python-control's names (``time``,
        ``x[0]``, ``u[0]``, ``v[0]``, ``trace``) are recognised without it. Columns that name no
        role are ignored, with a :class:`~ioc.DataWarning` (and ``meta["notes"]``).

    Returns
    -------
    Dataset
        One trajectory per id of the ``trajectory`` column, in order of first appearance.
        A file without that column is one trajectory, named ``"0"`` when it is read alone
        and after its file name (without suffixes) when it is one of several files.

    Raises
    ------
    InputError
        For any problem, naming the file, the line (Parquet: the row) and the column.

    See Also
    --------
    write_csv : Writes a dataset in the same format (reading it back is exact).
    read_system : The system file.
    pandas.read_csv : For other layouts: a DataFrame with the data CSV's columns is data too.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import ioc
    >>> data = ioc.get_scenario("f16-nondiagonal").dataset()
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     path = Path(folder) / "expert.csv"
    ...     ioc.write_csv(data, path)
    ...     back = ioc.read_csv(path)
    >>> [tr.name for tr in back], back.n_samples, back.n, back.m
    (['expert', 'exploratory'], 2002, 3, 1)
    >>> bool(all((a.X == b.X).all() for a, b in zip(data, back)))
    True

    Every problem names the file, the line and the column:

    >>> with tempfile.TemporaryDirectory() as folder:
    ...     path = Path(folder) / "bad.csv"
    ...     _ = path.write_text("t,x1,u1\\n0,1,2\\n0.1,oops,2\\n")
    ...     ioc.read_csv(path)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ioc.errors.InputError: ...bad.csv...line 3...
    """
    files, several = expand(path)
    trajs, owner, shape, notes = [], {}, None, []
    for f in files:
        name = str(f) if several else str(path)
        cols = read_one(f, name, columns)
        lay = cols.layout
        if lay.ignored:
            notes.append(ignored_note(name, lay.ignored))
        if shape is None:
            shape = (lay.n, lay.m, name)
        elif (lay.n, lay.m) != shape[:2]:
            raise InputError(f"{name}: n={lay.n}, m={lay.m}, but {shape[2]} has n={shape[0]}, m={shape[1]} "
                             "(the files of one dataset need the same columns x1..xn, u1..um)")
        for tr in trajectories(cols, stem(f) if several else "0"):
            if tr.name in owner:
                raise InputError(f"{name}: trajectory {tr.name!r} is also in {owner[tr.name]} (trajectory ids "
                                 "must be distinct across the files of one dataset)")
            owner[tr.name] = name
            trajs.append(tr)
    meta = {"source": str(path)}
    if several:
        meta["files"] = [str(f) for f in files]
    if notes:
        if len(notes) > 3:  # one note per file would flood a directory's read
            notes = notes[:2] + [f"... and {len(notes) - 2} more files with columns ignored"]
        meta["notes"] = notes
        for note in notes:
            warn_at_caller(note, DataWarning)
    return Dataset(tuple(trajs), system, meta)
