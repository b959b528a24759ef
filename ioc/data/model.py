"""The one data model every method shares (docs/design.md §2).

- :class:`LinearSystem` — ``dx/dt = A x + B u``, or ``x[k+1] = A x[k] + B u[k]`` with a sampling
  period ``dt``; accepts ``control.StateSpace`` too.
- :class:`QuadraticCost` — the stage cost ``x'S x + u'R u``. Our ``S`` is the *state weight*
  of the paper; python-control calls that ``Q`` and uses ``S`` for the Riccati solution,
  which we call ``P``.
- :class:`Trajectory` — samples ``t`` (k,), states ``X`` (k, n), applied inputs ``U`` (k, m),
  optional known probe ``V`` (k, m) with ``U = U_expert + V`` and optional utility ``xi`` (k,)
  with NaN where not measured. Rows are samples.
- :class:`Dataset` — one or more trajectories of the same (n, m), in one time domain
  (``dt`` None: continuous time; a number: samples of a digital controller every ``dt`` seconds).

Everything is validated on construction and raises :class:`ioc.errors.InputError` naming
the field and the problem.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.linalg import symmetrize_checked
from ..core.numbers import real_array
from ..core.riccati import lqr
from ..errors import InputError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["LinearSystem", "QuadraticCost", "Trajectory", "TrajectorySet", "as_matrix", "matrix_option", "check_dt",
           "MIN_WINDOW"]

#: Fewest sample intervals a window may span (one Simpson panel).
MIN_WINDOW = 2


def as_matrix(value, name: str, *, shape=None, ndim=2, allow_nan=False) -> np.ndarray:
    """Convert ``value`` to a float array and check dimensions, shape and finiteness.

    Complex values are refused (a cast would drop their imaginary parts without a word).
    """
    try:
        arr = real_array(value, name)  # the one number grammar: no complex, no '1_0' (issue 35)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"{name} must be numeric: {exc}") from None
    if ndim == 2 and arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != ndim:
        raise InputError(f"{name} must be {ndim}-dimensional, got shape {arr.shape}")
    if shape is not None:
        for axis, (got, want) in enumerate(zip(arr.shape, shape)):
            if want is not None and got != want:
                raise InputError(f"{name} has shape {arr.shape}; expected {shape_text(shape)} (axis {axis} is "
                                 f"{got}, needs {want})")
    bad = ~np.isfinite(arr) if not allow_nan else np.isinf(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(f"{name} has a non-finite value at index {idx}")
    return arr


def shape_text(shape) -> str:
    """A shape in messages, ``None`` as ``*`` (any size): ``(2001, *)``."""
    cells = ["*" if s is None else str(s) for s in shape]
    return "(" + ", ".join(cells) + ("," if len(cells) == 1 else "") + ")"


def _rows(value, name: str, k: int):
    """``value`` as an array whose rows are the ``k`` samples; python-control's (signals, samples) layout is
    refused with a hint to transpose."""
    arr = np.asarray(value) if not isinstance(value, np.ndarray) else value
    if arr.ndim == 1:
        return arr.reshape(-1, 1)
    if arr.ndim == 2 and arr.shape[0] != k and arr.shape[1] == k:
        raise InputError(f"{name} has shape {arr.shape} but t has {k} samples: rows are samples here, one column "
                         f"per signal ({k}, {arr.shape[0]}); python-control's arrays are (signals, samples): "
                         f"transpose it ({name}.T)?")
    return arr


def matrix_option(value, name: str, size: int) -> np.ndarray:
    """A square matrix option (``S0``, ``R0``, ``R_fixed``): scalar (times I), vector (diagonal) or matrix."""
    arr = np.asarray(value, dtype=float) if not isinstance(value, np.ndarray) else value.astype(float)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(size)
    elif arr.ndim == 1:
        arr = np.diag(arr)
    return as_matrix(arr, name, shape=(size, size))


def check_dt(dt, name: str = "dt"):
    """``None`` (continuous time) or a positive finite sampling period; 0 means continuous time."""
    if dt is None or dt is False:
        return None
    if isinstance(dt, bool):
        raise InputError(f"{name}={dt!r} does not give a sampling period; pass the period in seconds")
    try:
        v = float(dt)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a sampling period in seconds (a number), got {dt!r}") from None
    if v == 0:
        return None
    if not (np.isfinite(v) and v > 0):
        raise InputError(f"{name} must be a positive finite sampling period in seconds, got {dt!r}")
    return v


@dataclass(frozen=True)
class LinearSystem:
    """Linear system ``dx/dt = A x + B u`` (``dt`` None) or ``x[k+1] = A x[k] + B u[k]`` (``dt`` seconds).

    Parameters
    ----------
    A : array_like, shape (n, n), or control.StateSpace, or control.TransferFunction
        The state matrix; or a python-control system, whose ``A``, ``B`` and ``dt`` are taken
        (``C`` and ``D`` are ignored: the data are states). A transfer function goes through
        its state-space realisation ``control.ss(tf)``, so the data's states must be that
        realisation's.
    B : array_like, shape (n, m)
        Omitted with a python-control system.
    dt : float, optional
        Sampling period of a discrete-time system; ``None`` or 0 for continuous time (with a
        python-control system: its own ``dt``).

    Raises
    ------
    InputError
        A non-square or empty ``A``, a ``B`` whose rows do not match, non-finite or complex
        entries, or a bad ``dt``.

    See Also
    --------
    QuadraticCost : The cost whose optimal controller runs on the system.
    lqr : The optimal gain on the system.
    control.StateSpace, control.ss : python-control's systems, accepted here and wherever a system is
        (:meth:`coerce`).

    Examples
    --------
    >>> import ioc
    >>> plant = ioc.LinearSystem([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0])  # a vector B is one input
    >>> plant.n, plant.m, plant.is_discrete, plant.is_stabilizable()
    (2, 1, False, True)
    >>> plant.B.shape
    (2, 1)
    >>> ioc.LinearSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], dt=0.1).dt
    0.1

    From python-control:

    >>> import control
    >>> ioc.LinearSystem(control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[1.0, 0.0]], 0)).n
    2
    >>> ioc.LinearSystem(control.tf([1.0], [1.0, 2.0, 1.0])).A  # through control.ss(tf)
    array([[-2., -1.],
           [ 1.,  0.]])
    """

    A: np.ndarray
    B: np.ndarray | None = None
    dt: float | None = None

    def __post_init__(self):
        if _is_pycontrol_system(self.A):
            if self.B is not None:
                raise InputError(f"LinearSystem: give either a python-control {type(self.A).__name__} or A and B, "
                                 "not both")
            other = LinearSystem.from_statespace(self.A)
            if self.dt is not None and check_dt(self.dt) != other.dt:
                raise InputError(f"LinearSystem: dt={self.dt!r} disagrees with the system's own dt={other.dt!r} "
                                 "(python-control systems carry their time domain; omit dt)")
            for key in ("A", "B", "dt"):
                object.__setattr__(self, key, getattr(other, key))
            return
        if self.B is None:
            raise InputError("LinearSystem needs B (or one python-control StateSpace or TransferFunction)")
        A = as_matrix(self.A, "A")
        if A.shape[0] != A.shape[1] or A.shape[0] == 0:
            raise InputError(f"A must be square and non-empty, got shape {A.shape}")
        B = real_array(self.B, "B", copy=False) if not np.isscalar(self.B) else real_array([[self.B]], "B")
        if B.ndim == 1:
            B = B.reshape(-1, 1)
        B = as_matrix(B, "B", shape=(A.shape[0], None))
        if B.shape[1] == 0:
            raise InputError("B must have at least one column (input)")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "dt", check_dt(self.dt))

    @property
    def is_discrete(self) -> bool:
        return self.dt is not None

    @classmethod
    def from_statespace(cls, sys) -> LinearSystem:
        """Build from a ``control.StateSpace`` (C and D are ignored; ``sys.dt`` gives the time domain).

        A ``control.TransferFunction`` is converted with ``control.ss`` first (its states are
        then that realisation's).
        """
        dt = getattr(sys, "dt", 0)
        if dt is True:
            raise InputError(f"the {type(sys).__name__} is discrete-time with an unspecified sampling period "
                             "(dt=True); give it a period in seconds")
        if not (hasattr(sys, "A") and hasattr(sys, "B")):
            if not (hasattr(sys, "num") and hasattr(sys, "den")):
                raise InputError(f"a {type(sys).__name__} is no state-space system (it has no A and B)")
            import control

            try:
                sys = control.ss(sys)
            except Exception as exc:  # MIMO realisations need slycot; say what to do instead
                raise InputError(f"the TransferFunction has no state-space realisation here ({exc}); convert it "
                                 "with control.ss(...) yourself, or give A and B") from None
        return cls(np.asarray(sys.A), np.asarray(sys.B), check_dt(dt, f"the {type(sys).__name__}'s dt"))

    @classmethod
    def coerce(cls, system) -> LinearSystem | None:
        """Accept ``None``, a :class:`LinearSystem`, a ``control.StateSpace`` or ``TransferFunction``, ``(A, B)``
        or ``(A, B, dt)``."""
        if system is None or isinstance(system, cls):
            return system
        if _is_pycontrol_system(system):
            return cls.from_statespace(system)
        if isinstance(system, (tuple, list)) and len(system) in (2, 3):
            return cls(*system)
        raise InputError("system must be a LinearSystem, a control.StateSpace, an (A, B) pair or an (A, B, dt) "
                         f"triple, got {type(system).__name__}")

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    def is_stabilizable(self, tol=1e-9) -> bool:
        """PBH test on the unstable eigenvalues of ``A`` (closed right half-plane, or ``|λ| ≥ 1``)."""
        for lam in np.linalg.eigvals(self.A):
            unstable = abs(lam) >= 1 - tol if self.is_discrete else lam.real >= -tol
            if unstable:
                M = np.hstack([lam * np.eye(self.n) - self.A, self.B])
                if np.linalg.matrix_rank(M, tol=tol * max(1.0, np.linalg.norm(M))) < self.n:
                    return False
        return True


@dataclass(frozen=True, init=False)
class QuadraticCost:
    """Stage cost ``x'S x + u'R u`` with ``S`` symmetric PSD and ``R`` symmetric PD.

    Inputs that are symmetric within a relative tolerance of 1e-8 are symmetrised; larger
    asymmetry, an indefinite ``S`` or a singular/indefinite ``R`` raise :class:`InputError`.

    Parameters
    ----------
    S : array_like, shape (n, n)
        State weight (python-control's ``Q``), symmetric positive semidefinite.
    R : array_like, shape (m, m)
        Input weight, symmetric positive definite; a scalar for ``m = 1``.
    Q : array_like, shape (n, n), optional
        python-control's name of the state weight, accepted for ``S`` (keyword only; ``cost.Q``
        reads it back). ioc's names follow the paper: ``S`` is the state weight and ``P`` the
        Riccati solution, which python-control calls ``S``.

    Raises
    ------
    InputError
        A weight that is not symmetric, ``S`` not semidefinite, ``R`` not definite, or ``S`` and
        ``Q`` both given.

    See Also
    --------
    lqr : The optimal gain and Riccati solution of the cost.
    fit : Recovers ``(S, R)`` from data.
    control.lqr : python-control's ``lqr(A, B, Q, R)`` takes the same weights as ``Q`` and ``R``.

    Examples
    --------
    >>> import numpy as np
    >>> import ioc
    >>> cost = ioc.QuadraticCost(np.eye(2), 1.0)
    >>> K, P = cost.lqr(ioc.LinearSystem([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0]))
    >>> np.round(K, 4)
    array([[1.    , 1.7321]])
    >>> cost.stage_cost(np.array([[1.0, 2.0]]), np.array([[3.0]]))
    array([14.])
    >>> ioc.QuadraticCost([[1.0, 0.0], [0.0, -1.0]], 1.0)
    Traceback (most recent call last):
    ...
    ioc.errors.InputError: S must be positive semidefinite; its smallest eigenvalue is -1

    In python-control's names:

    >>> ioc.QuadraticCost(Q=np.eye(2), R=1.0).S
    array([[1., 0.],
           [0., 1.]])
    """

    S: np.ndarray
    R: np.ndarray

    def __init__(self, S: ArrayLike | None = None, R: ArrayLike | None = None, *, Q: ArrayLike | None = None):
        if Q is not None:
            if S is not None:
                raise InputError("give the state weight once: as S (ours) or as Q (python-control's name)")
            S = Q
        if S is None or R is None:
            raise InputError("QuadraticCost needs the state weight S (python-control's Q) and the input weight R")
        object.__setattr__(self, "S", S)
        object.__setattr__(self, "R", R)
        self.__post_init__()

    @property
    def Q(self) -> np.ndarray:
        """The state weight ``S`` under python-control's name."""
        return self.S

    def __post_init__(self):
        S = symmetrize_checked(as_matrix(self.S, "S"), "S")
        R = symmetrize_checked(as_matrix(self.R, "R"), "R")
        eS = np.linalg.eigvalsh(S)
        if eS.min() < -1e-10 * max(1.0, np.abs(eS).max()):
            raise InputError(f"S must be positive semidefinite; its smallest eigenvalue is {eS.min():.3g}")
        eR = np.linalg.eigvalsh(R)
        if eR.min() <= 1e-12 * max(1.0, np.abs(eR).max()):
            raise InputError(f"R must be positive definite; its smallest eigenvalue is {eR.min():.3g}")
        object.__setattr__(self, "S", S)
        object.__setattr__(self, "R", R)

    @property
    def n(self) -> int:
        return self.S.shape[0]

    @property
    def m(self) -> int:
        return self.R.shape[0]

    def lqr(self, system: LinearSystem) -> tuple[np.ndarray, np.ndarray]:
        """Forward oracle: ``(K, P)`` from python-control's ``lqr`` (its ``S`` is our ``P``)."""

        return lqr(system, self.S, self.R)

    def stage_cost(self, X, U):
        """``x'S x + u'R u`` for every row of ``X`` (k, n) and ``U`` (k, m)."""
        return np.einsum("ki,ij,kj->k", X, self.S, X) + np.einsum("ki,ij,kj->k", U, self.R, U)


@dataclass(frozen=True)
class Trajectory:
    """One recorded trajectory (rows are samples).

    Parameters
    ----------
    t : array_like, shape (k,)
        Sample times in seconds, strictly increasing.
    X : array_like, shape (k, n)
        States.
    U : array_like, shape (k, m)
        Applied inputs (expert input plus probe).
    V : array_like, shape (k, m), optional
        Known probing signal; ``None`` means a pure expert trajectory (``V = 0``).
    xi : array_like, shape (k,), optional
        Measured stage cost, NaN where not measured.
    name : str, optional
        The trajectory's id (the data CSV's ``trajectory`` column).

    The arrays are copied and held read-only.

    Raises
    ------
    InputError
        Shapes that disagree, non-finite values, or sample times that do not increase.

    See Also
    --------
    Dataset : Several trajectories of one system.
    simulate_trajectory : An expert trajectory from a system and a cost.
    control.TimeResponseData : python-control's simulation output; its ``to_pandas()`` frame is
        accepted as data (:func:`ioc.data.dataset.as_dataset`).

    Examples
    --------
    >>> import numpy as np
    >>> import ioc
    >>> t = np.linspace(0.0, 1.0, 11)
    >>> X = np.column_stack([np.cos(t), np.sin(t)])
    >>> U = -X[:, :1]
    >>> tr = ioc.Trajectory(t, X, U, name="expert")
    >>> tr.k, tr.n, tr.m, tr.is_exploratory
    (11, 2, 1, False)
    >>> tr.X.flags.writeable
    False
    """

    t: np.ndarray
    X: np.ndarray
    U: np.ndarray
    V: np.ndarray | None = None
    xi: np.ndarray | None = None
    name: str = ""

    def __post_init__(self):
        t = as_matrix(self.t, "t", ndim=1)
        k = t.shape[0]
        if k < MIN_WINDOW + 1:
            raise InputError(
                f"trajectory {self.name!r} has {k} sample(s); at least {MIN_WINDOW + 1} are needed for one window")
        dt = np.diff(t)
        if (dt <= 0).any():
            i = int(np.argmax(dt <= 0))
            raise InputError(f"t must be strictly increasing; t[{i + 1}]={t[i + 1]!r} follows t[{i}]={t[i]!r}")
        # as_matrix copies (once)
        X = as_matrix(_rows(real_array(self.X, "X", copy=False), "X", k), "X", shape=(k, None))
        U = as_matrix(_rows(real_array(self.U, "U", copy=False), "U", k), "U", shape=(k, None))
        if X.shape[1] == 0 or U.shape[1] == 0:
            raise InputError("X and U need at least one column each")
        V = self.V
        if V is not None:
            V = as_matrix(_rows(real_array(V, "V", copy=False), "V", k), "V", shape=(k, U.shape[1]))
        xi = self.xi
        if xi is not None:
            xi = as_matrix(xi, "xi", shape=(k,), ndim=1, allow_nan=True)
            if np.isnan(xi).all():
                xi = None
        for name, value in (("t", t), ("X", X), ("U", U), ("V", V), ("xi", xi)):
            # as_matrix copied the caller's arrays: read-only, so a trajectory cannot change once made
            object.__setattr__(self, name, None if value is None else _read_only(value))

    @property
    def n(self) -> int:
        return self.X.shape[1]

    @property
    def m(self) -> int:
        return self.U.shape[1]

    @property
    def k(self) -> int:
        return self.t.shape[0]

    @classmethod
    def _checked(cls, t, X, U, V, xi, name: str = "") -> Trajectory:
        """A trajectory of float arrays its reader has already checked, kept as they are (no copy).

        For the file readers, whose one buffer of the file's numbers would otherwise be copied
        once more; they have checked what ``__init__`` checks (finite values, ``t`` strictly
        increasing, matching lengths). The arrays are made read-only.
        """
        if t.shape[0] < MIN_WINDOW + 1:
            return cls(t, X, U, V, xi, name=name)  # the constructor's message
        self = object.__new__(cls)
        if xi is not None and np.isnan(xi).all():
            xi = None
        for key, value in (("t", t), ("X", X), ("U", U), ("V", V), ("xi", xi), ("name", name)):
            object.__setattr__(self, key, _read_only(value.view()) if isinstance(value, np.ndarray) else value)
        return self

    @classmethod
    def from_response(cls, response: Any, U: Any = None, V: Any = None, xi: ArrayLike | None = None, *,
                      gain: ArrayLike | None = None, trace: Any = None, name: str | None = None) -> Trajectory:
        """One trajectory from a python-control ``TimeResponseData``.

        The roles of its signals: the **states** ``X`` are the response's states (all of them);
        the **applied input** ``U`` is, by default, the response's inputs (a plant simulated with
        the input it was given); the **probe** ``V`` and the **utility** ``xi`` are absent unless
        named. A closed loop whose inputs are the probe, ``u = v - K x``, is read with ``gain=K``.

        Parameters
        ----------
        response : control.TimeResponseData
            From ``forced_response``, ``initial_response``, ``input_output_response``, ...
        U, V : str, list of str or array_like, optional
            ``"inputs"``, ``"outputs"`` or ``"states"`` (a whole group), a signal's label or a list
            of labels (e.g. ``U="u[0]", V="ud[0]"`` for ``create_statefbk_iosystem``'s closed loop,
            whose outputs hold the controller's ``u`` and whose inputs the added ``ud``), or an
            array in python-control's layout ``(signals, samples)``.
        xi : str or array_like, optional
            The measured stage cost: a signal's label or an array ``(samples,)``.
        gain : array_like, shape (m, n), optional
            The response is of the closed loop ``u = v - K x`` driven by its inputs ``v``: then
            ``V`` defaults to the inputs and ``U = V - K X``.
        trace : int, optional
            Which trace of a response with several (default: the only one).
        name : str, optional
            The trajectory's id (default: the trace's label, or ``"0"``).

        Raises
        ------
        InputError
            A response without inputs where ``U`` is needed, an unknown label, or shapes that disagree.

        See Also
        --------
        Dataset.from_response : Every trace of one or several responses.

        Examples
        --------
        >>> import numpy as np
        >>> import control
        >>> import ioc
        >>> A, B = np.array([[0.0, 1.0], [-2.0, -0.5]]), np.array([[0.0], [1.0]])
        >>> K, _, _ = control.lqr(A, B, np.eye(2), 1.0)
        >>> loop = control.ss(A - B @ K, B, np.eye(2), 0)            # u = v - K x, driven by the probe v
        >>> t = np.linspace(0.0, 5.0, 501)
        >>> response = control.forced_response(loop, t, np.sin(3 * t), X0=[1.0, 0.0])
        >>> tr = ioc.Trajectory.from_response(response, gain=K)
        >>> tr.n, tr.m, tr.is_exploratory
        (2, 1, True)
        >>> bool(np.allclose(tr.U, tr.V - tr.X @ K.T))
        True
        """
        signals = _ResponseSignals(response, trace)
        k = signals.t.shape[0]
        X = signals.block("states")
        if gain is not None:
            if V is None and signals.has("inputs"):
                V = "inputs"
            Vb = None if V is None else signals.block(V, "V")
            Kg = as_matrix(gain, "gain", shape=(None, X.shape[0]))
            Ub = -Kg @ X + (0.0 if Vb is None else Vb)
            if U is not None:
                raise InputError("give U= or gain=, not both (with gain=K the input is U = V - K X)")
        else:
            if U is None:
                if not signals.has("inputs"):
                    raise InputError("the response has no inputs (an initial_response?): name the applied input with "
                                     "U= (a label or an array), or pass gain=K for the closed loop u = -K x")
                U = "inputs"
            Ub = signals.block(U, "U")
            Vb = None if V is None else signals.block(V, "V")
        xib = None
        if xi is not None:
            xib = signals.block(xi, "xi")
            if xib.shape[0] != 1:
                raise InputError(f"xi names {xib.shape[0]} signals; the stage cost is one signal")
            xib = xib[0]
        if name is None:
            name = signals.label
        for key, block in (("U", Ub), ("V", Vb)):
            if block is not None and block.shape[-1] != k:
                raise InputError(f"{key} has {block.shape[-1]} samples, the response {k}")
        return cls(signals.t, X.T, Ub.T, None if Vb is None else Vb.T, xib, name=str(name))

    def __getstate__(self):  # pickles (sweeps, Dask) carry the data, not the cached derived arrays
        return {k: v for k, v in self.__dict__.items() if k not in _TRAJECTORY_CACHED}

    # Cached (read-only): the statistics, the noise estimate and the scaling each ask for these,
    # and recomputing them made full-length temporaries a dozen times per fit.
    @cached_property
    def is_exploratory(self) -> bool:
        """True when the trajectory carries a non-zero known probe."""
        return self.V is not None and bool(np.any(self.V != 0))

    @cached_property
    def expert_input(self) -> np.ndarray:
        """``U - V`` (the expert's own input; read-only)."""
        return self.U if self.V is None else _read_only(self.U - self.V)

    @cached_property
    def utility_mask(self) -> np.ndarray:
        """Boolean mask of the samples with a measured utility (read-only)."""
        return _read_only(np.zeros(self.k, bool) if self.xi is None else np.isfinite(self.xi))

    @property
    def is_uniform(self) -> bool:
        dt = np.diff(self.t)
        return bool(np.ptp(dt) <= 1e-9 * np.abs(dt).max())


_TRAJECTORY_CACHED = ("is_exploratory", "expert_input", "utility_mask")


class _ResponseSignals:
    """The signals of one trace of a ``TimeResponseData``, by group or label, as ``(signals, samples)`` arrays."""

    _GROUPS = {"inputs": ("u", "input_labels"), "outputs": ("y", "output_labels"), "states": ("x", "state_labels")}

    def __init__(self, response, trace):
        if not (hasattr(response, "time") and hasattr(response, "x") and hasattr(response, "ntraces")):
            raise InputError(f"expected a control.TimeResponseData, got {type(response).__name__}")
        self.t = np.asarray(response.time, dtype=float).reshape(-1)
        self.ntraces = int(response.ntraces or 0)
        if trace is None and self.ntraces > 1:
            raise InputError(f"the response has {self.ntraces} traces: pick one with trace=, or read them all with "
                             "ioc.Dataset.from_response")
        self.trace = 0 if trace is None else int(trace)
        if self.ntraces and not 0 <= self.trace < self.ntraces:
            raise InputError(f"trace={trace!r} is out of range: the response has {self.ntraces} traces")
        labels = list(getattr(response, "trace_labels", None) or [])
        self.label = (labels[self.trace] if self.trace < len(labels) and labels[self.trace] else str(self.trace)
                      ) if self.ntraces else "0"
        self.groups = {}
        for group, (attr, label_attr) in self._GROUPS.items():
            values = getattr(response, attr, None)
            if values is None:
                continue
            values = np.asarray(values)
            if values.ndim == 3:
                values = values[:, self.trace, :]
            values = values.reshape(-1, self.t.shape[0]) if values.size else values.reshape(0, self.t.shape[0])
            names = list(getattr(response, label_attr, None) or [f"{attr}[{i}]" for i in range(values.shape[0])])
            self.groups[group] = (values, names)
        if "states" not in self.groups or self.groups["states"][0].shape[0] == 0:
            raise InputError("the response carries no states; simulate with return_x=True (or a system with states)")

    def has(self, group) -> bool:
        return group in self.groups and self.groups[group][0].shape[0] > 0

    def block(self, spec, role: str = "X") -> np.ndarray:
        if isinstance(spec, str) and spec in self.groups:
            return self.groups[spec][0]
        labels = isinstance(spec, (list, tuple)) and spec and all(isinstance(v, str) for v in spec)
        if isinstance(spec, str) or labels:
            rows = []
            for label in [spec] if isinstance(spec, str) else spec:
                found = [(g, names.index(label)) for g, (_, names) in self.groups.items() if label in names]
                if not found:
                    known = ", ".join(n for _, names in self.groups.values() for n in names)
                    raise InputError(f"{role}={label!r} names no signal of the response (its signals: {known}; or "
                                     "'inputs', 'outputs', 'states')")
                if len(found) > 1:
                    raise InputError(f"{role}={label!r} is the label of both {found[0][0]} and {found[1][0]}; pass "
                                     "the array instead")
                g, i = found[0]
                rows.append(self.groups[g][0][i])
            return np.vstack(rows)
        arr = np.asarray(spec)
        k = self.t.shape[0]
        if arr.ndim == 1:
            return arr.reshape(1, -1)
        if arr.ndim == 2 and arr.shape[1] != k and arr.shape[0] == k:
            raise InputError(f"{role} has shape {arr.shape}: from a response, arrays are in python-control's layout "
                             f"(signals, samples) = ({arr.shape[1]}, {k}); transpose it ({role}.T)?")
        return arr


def _is_pycontrol_system(obj) -> bool:
    """A python-control (or look-alike) system: a StateSpace (``A``, ``B``) or a TransferFunction (``num``, ``den``)."""
    if isinstance(obj, (np.ndarray, list, tuple, LinearSystem)) or np.isscalar(obj):
        return False
    return (hasattr(obj, "A") and hasattr(obj, "B")) or (hasattr(obj, "num") and hasattr(obj, "den"))


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class TrajectorySet:
    """What a set of trajectories says about itself (shared by :class:`Dataset` and the streamed data)."""

    trajectories: Sequence[Trajectory]

    def __len__(self) -> int:
        return len(self.trajectories)

    def __iter__(self) -> Iterator[Trajectory]:
        return iter(self.trajectories)

    @property
    def n_samples(self) -> int:
        return sum(tr.k for tr in self.trajectories)

    @property
    def has_probe(self) -> bool:
        return any(tr.is_exploratory for tr in self.trajectories)
