"""The Cramér–Rao bound of a data design: how well any unbiased estimator can recover S and R (docs/design.md §3.8).

The data model is that of :mod:`ioc.equations.likelihood`: the exact LQR closed loop from each
trajectory's initial state, the probe modelled by its hold, and white Gaussian noise of one level
per channel and trajectory on the recorded states, inputs and utility. The unknowns are the cost,
the initial states (nuisance), ``A`` and ``B`` (nuisance, when no system is given) and the noise
levels; the latter are orthogonal to the rest in the Fisher information, so the bound on the
cost is the inverse of its information with the other nuisance profiled out (a Schur complement).
"""

from __future__ import annotations

import numpy as np

from ..core.linalg import sym, unvech, utility_features, vech_size
from ..data.dataset import as_dataset
from ..data.model import LinearSystem
from ..equations import likelihood as lk
from ..errors import InputError, NotIdentifiableError

__all__ = ["crlb", "crlb_covariance", "cost_of", "utility_information"]



def cost_of(cost, n: int, m: int, who: str = "crlb"):
    """``(S, R)`` of a :class:`~ioc.QuadraticCost`, an :class:`~ioc.IOCResult`, a dict or an ``(S, R)`` pair."""
    if isinstance(cost, dict):
        if "S" not in cost or "R" not in cost:
            raise InputError(f"{who}: cost must have keys 'S' and 'R', got {sorted(cost)}")
        S, R = cost["S"], cost["R"]
    elif hasattr(cost, "S") and hasattr(cost, "R"):
        S, R = cost.S, cost.R
    elif isinstance(cost, (tuple, list)) and len(cost) == 2:
        S, R = cost
    else:
        raise InputError(f"{who}: cost must be a QuadraticCost, an IOCResult, a dict with 'S' and 'R' or an (S, R) "
                         f"pair, got {type(cost).__name__}")
    try:
        S = np.array(S, dtype=float)
        R = np.array(R, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{who}: the cost's S and R must be numeric matrices") from None
    S = S * np.eye(n) if S.ndim == 0 else S
    R = R.reshape(1, 1) if R.size == 1 and m == 1 else (R * np.eye(m) if R.ndim == 0 else R)
    if S.shape != (n, n) or R.shape != (m, m):
        raise InputError(f"{who}: the cost has S {S.shape} and R {R.shape}; the data need ({n}, {n}) and ({m}, {m})")
    if not (np.isfinite(S).all() and np.isfinite(R).all()):
        raise InputError(f"{who}: the cost has a non-finite entry")
    if np.abs(S - S.T).max() > 1e-8 * max(np.abs(S).max(), 1e-300) or np.abs(R - R.T).max() > 1e-8 * np.abs(R).max():
        raise InputError(f"{who}: the cost's S and R must be symmetric")
    S, R = sym(S), sym(R)
    if np.linalg.eigvalsh(R).min() <= 0:
        raise InputError(f"{who}: the cost's R must be positive definite")
    if np.linalg.eigvalsh(S).min() < -1e-9 * max(np.abs(S).max(), 1e-300):
        raise InputError(f"{who}: the cost's S must be positive semidefinite")
    return S, R


def crlb(data, system=None, cost=None, *, noise=None, hold: str = "auto", step: float | None = None,
         cross: bool = False, offset: bool = False) -> dict:
    """The Cramér–Rao standard deviations of ``S`` and ``R`` for a data design.

    The lower bound on the standard deviation of any unbiased estimate of each entry of ``S`` and
    ``R`` from these data: white Gaussian noise per channel (states, inputs, utility) and
    trajectory around the exact LQR closed loop (continuous time: the matrix exponential between
    samples, the probe modelled by its hold; discrete time: the difference equation), with the
    initial states as nuisance, and ``A`` and ``B`` too when ``system`` is None. The cost's scale
    is fixed as :func:`ioc.fit` fixes it: by the measured utility, or (without utility) by
    ``tr(R)`` at its value, the parametrisation every method reports.

    Parameters
    ----------
    data : Dataset or any form :func:`ioc.fit` takes
        The design: sample times, the probes and the initial states; its noise level per channel
        when ``noise`` is None.
    system : LinearSystem, (A, B), control.StateSpace, optional
        The known system (the model-based bound). None: ``A`` and ``B`` are unknown (the model-free
        bound), evaluated at the data's system when they carry one, else at the one their window
        rows identify.
    cost : QuadraticCost, IOCResult, dict or (S, R), optional
        The cost at which the bound is evaluated. None: the data's fitted cost (``sdp`` with a
        known system, else ``oneshot``).
    noise : None, float or dict, optional
        None: each channel's level estimated from the data (:func:`ioc.statistics.noise.estimate_noise`);
        a number: that fraction of each channel's RMS (the noise of :func:`ioc.simulate_dataset`);
        a dict ``{"x", "u", "xi"}`` of absolute standard deviations.
    hold : {"auto", "smooth", "foh", "zoh"}
        How the probe moved between samples (continuous time; as in :func:`ioc.fit`).
    step : float, optional
        None (default): the Jacobian of the samples is exact (the Riccati condition and the matrix
        exponential differentiated, :func:`ioc.equations.likelihood.jacobian`). A number: central
        differences of that relative step instead (the bound agrees with the exact one to about
        step² over many decades; a check).
    cross : bool
        The model with a cross term ``x'Sx + 2x'Nu + u'Ru`` (:func:`ioc.fit`'s ``cross=True``): ``N``
        joins the unknowns, evaluated at the cost's ``N`` (zero where it has none). With ``N`` free
        the gain fixes fewer directions of ``(S, R)`` (docs/design.md §3.7), so the bound is larger.
    offset : bool
        The model of an expert around an operating point (:func:`ioc.fit`'s ``offset=True``):
        ``x*``, ``u*`` and the utility's constant ``ξ₀`` join the nuisance, evaluated at the cost's
        ``x_ref``, ``u_ref`` where it carries them (a fit with ``offset=True``), else at the data's
        point (:func:`ioc.statistics.offset.operating_point`, with the system where one is given).
        The noise levels are then those of the deviations.

    Returns
    -------
    dict
        ``{"S_std": [[...]], "R_std": [[...]]}``, nested lists shaped like ``S`` and ``R``; with
        ``cross``, also ``"N_std"`` shaped like ``N``.

    Raises
    ------
    InputError
        Bad data, system, cost or noise; a trajectory not uniformly sampled.
    NotIdentifiableError
        The data leave a direction of the cost undetermined (the information is singular): the
        bound is infinite.

    See Also
    --------
    fit : ``ioc fit ... --crlb`` adds this bound to the result JSON.
    compare : Each method's error against the bound, where the truth is known.

    Examples
    --------
    The F-16 at 1 % noise, model-based: S to about 0.3 %, R to a few hundredths of a percent.

    >>> import numpy as np
    >>> import ioc
    >>> sc = ioc.get_scenario("f16-nondiagonal")
    >>> bound = ioc.crlb(sc.dataset(), sc.system, sc.cost, noise=0.01)
    >>> S_rel = np.linalg.norm(bound["S_std"]) / np.linalg.norm(sc.cost.S)
    >>> bool(1e-4 < S_rel < 1e-2)
    True

    The bound is linear in the noise level:

    >>> half = ioc.crlb(sc.dataset(), sc.system, sc.cost, noise=0.005)
    >>> bool(np.allclose(np.array(half["R_std"]) * 2, bound["R_std"], rtol=1e-6))
    True
    """
    C, n, m = _bound(data, system, cost, noise, hold, step, cross, offset)
    sd = np.sqrt(np.clip(np.diag(C), 0.0, None))
    ns, nr = n * (n + 1) // 2, m * (m + 1) // 2
    out = {"S_std": unvech(sd[:ns], n).tolist(), "R_std": unvech(sd[ns:ns + nr], m).tolist()}
    if cross:
        out["N_std"] = sd[ns + nr:].reshape(n, m).tolist()
    return out


def crlb_covariance(data, system=None, cost=None, *, noise=None, hold: str = "auto", step: float | None = None,
                    cross: bool = False, offset: bool = False) -> np.ndarray:
    """The Cramér–Rao covariance of the cost's parameters, of which :func:`crlb` gives the standard deviations.

    The parameters are ``vech S`` and ``vech R`` (the upper triangles, row by row) and, with
    ``cross``, ``vec N`` (row-major). The arguments are :func:`crlb`'s. The covariance says how the
    errors of an efficient estimate are shared between entries (e.g. the median of a norm of the
    error, :mod:`comparisons.offset_cross_noise`), which the standard deviations alone do not.

    Examples
    --------
    >>> import numpy as np
    >>> import ioc
    >>> from ioc.assess.crlb import crlb_covariance
    >>> sc = ioc.get_scenario("f16-nondiagonal")
    >>> C = crlb_covariance(sc.dataset(), sc.system, sc.cost, noise=0.01)
    >>> C.shape
    (7, 7)
    >>> std = ioc.crlb(sc.dataset(), sc.system, sc.cost, noise=0.01)["S_std"]
    >>> bool(np.isclose(np.sqrt(C[0, 0]), std[0][0]))
    True
    """
    return _bound(data, system, cost, noise, hold, step, cross, offset)[0]


def _bound(data, system, cost, noise, hold, step, cross, offset):
    """``(C, n, m)``: the covariance of the cost's parameters (see :func:`crlb`)."""
    if data is None:
        raise InputError("crlb: needs data (the design whose bound is asked for)")
    for name, flag in (("cross", cross), ("offset", offset)):
        if not isinstance(flag, (bool, np.bool_)):
            raise InputError(f"crlb: {name} must be true or false, got {flag!r}")
    dataset = as_dataset(data)
    given = LinearSystem.coerce(system)
    if given is not None:
        dataset = dataset.with_system(given)  # checks sizes and the time domain
    n, m = dataset.n, dataset.m
    if offset:
        dataset = _deviations(dataset, cost, given, hold, cross)
    model_free = given is None
    at = given if given is not None else dataset.system
    if at is None:
        from ..methods import get_method
        from ..methods.problem import prepare

        spec = get_method("oneshot")
        problem, _ = prepare(dataset, spec, spec.validate({}), None, rescale=False, hold=hold)
        at = lk.identified_system(problem.statistics())
        if at is None:
            raise NotIdentifiableError("crlb: no system was given and the data do not identify A and B (no "
                                       "exploratory trajectory excites the inputs); pass system=(A, B)")
    if cost is None:
        from ..pipeline import fit

        cost = fit(dataset, "sdp" if given is not None else "oneshot", given, hold=hold,
                   **({"cross": True} if cross else {}))
    S, R = cost_of(cost, n, m)
    N = _cross_of(cost, n, m) if cross else None
    if step is not None and (isinstance(step, bool) or not isinstance(step, (int, float)) or not 1e-9 <= step <= 1e-2):
        raise InputError(f"crlb: step must be None (exact) or a number in [1e-9, 1e-2], got {step!r}")
    des = lk.design(dataset, hold, who="crlb")
    lay = lk.Layout(n, m, len(des.tracks), model_free, cross=bool(cross), offset=bool(offset))
    # with an operating point the data are its deviations (the point's columns do not depend on its value, and
    # what is left of it is fitted with the initial states)
    theta = lay.pack(S, R, [tr.X[0] for tr in des.tracks], at.A, at.B, N=N)
    sigma = lk.noise_weights(des, dataset, noise)
    theta = lk.initial_states(des, lay, theta, at, sigma)
    J = lk.jacobian(des, lay, theta, at, rel=step)
    w = 1.0 / sigma[lk.channel_index(des)]
    constraint = None if des.has_utility else lk.scale_constraint(lay)
    return lk.information_covariance(J, w, lay, theta, constraint=constraint, who="crlb"), n, m


def _cross_of(cost, n: int, m: int) -> np.ndarray:
    """The cost's cross weight ``N`` (n, m): its ``N`` (attribute or key), zero where it has none."""
    N = cost.get("N") if isinstance(cost, dict) else getattr(cost, "N", None)
    if N is None:
        return np.zeros((n, m))
    try:
        N = np.array(N, dtype=float).reshape(n, m)
    except (TypeError, ValueError):
        raise InputError(f"crlb: the cost's N must be a numeric ({n}, {m}) matrix") from None
    if not np.isfinite(N).all():
        raise InputError("crlb: the cost's N has a non-finite entry")
    return N


def _deviations(dataset, cost, given, hold: str, cross: bool):
    """The data in deviations from their operating point: the cost's ``x_ref``, ``u_ref`` where it carries them,
    else the data's own estimate; the utility less the estimate's constant, but with a cross term (which that
    regression does not model). What is left of the point is fitted with the initial states."""
    import dataclasses

    from ..statistics.offset import operating_point

    point = operating_point(dataset, None, hold, given)
    x, u = (getattr(cost, "x_ref", None), getattr(cost, "u_ref", None)) if cost is not None else (None, None)
    if isinstance(cost, dict):
        x, u = cost.get("x_ref"), cost.get("u_ref")
    if x is not None and u is not None:
        try:
            x = np.array(x, dtype=float).reshape(dataset.n)
            u = np.array(u, dtype=float).reshape(dataset.m)
        except (TypeError, ValueError):
            raise InputError(f"crlb: the cost's x_ref and u_ref must be numeric vectors of {dataset.n} and "
                             f"{dataset.m} entries") from None
        point = dataclasses.replace(point, x=x, u=u)
    if cross:
        point = dataclasses.replace(point, xi_offset=None)
    return point.shift(dataset)


def utility_information(X, U, S, R, sx, su, sxi, *, phi: float = 0.0, scale: float = 1.0) -> np.ndarray:
    """Fisher information of ``(vech S, vech R)`` in one trajectory's utility samples, the true states unknown.

    The data model of the utility regression (``utility-ls``, docs/design.md §3.5), which does not use
    the dynamics: ``x = x⁰ + e_x``, ``u = u⁰ + e_u``, ``ξ = x⁰'Sx⁰ + u⁰'Ru⁰ + e_ξ``, with every
    sample's true ``(x⁰, u⁰)`` a nuisance parameter (errors in variables) and Gaussian noise,
    independent between channels. Eliminating the nuisance (a Schur complement; Woodbury) leaves
    ``Φ' (Σ_ξ + G Σ_z G')⁻¹ Φ``, with ``Φ`` the utility's features (the rows of
    :func:`~ioc.core.linalg.utility_features`) and ``G`` the block diagonal of the rows
    ``g_k = ∂ξ/∂(x⁰, u⁰) = 2 (S x⁰_k, R u⁰_k)``. With white noise each sample contributes
    ``φ_k φ_k' / (σ_ξk² + g_k' Σ_zk g_k)`` (Sherman–Morrison); with AR(1) noise of coefficient
    ``phi`` in every channel (stationary start) the joint information is whitened along time and
    its banded nuisance block solved.

    Parameters
    ----------
    X, U : ndarray, shapes (N, n), (N, m)
        The true states and inputs of the samples (the point at which the bound is evaluated).
    S, R : ndarray
        The true cost.
    sx, su, sxi : array_like
        Noise standard deviations: scalars, per channel (``(n,)``, ``(m,)``), or per sample and
        channel (``(N, n)``, ``(N, m)``, ``(N,)``).
    phi : float
        The AR(1) coefficient of every channel's noise along the samples (0: white).
    scale : float
        A factor on the whole information: the Fisher information of the noise's distribution per
        unit variance (1 for Gaussian noise; ``(ν + 1) / (ν + 3) · ν / (ν − 2)`` for Student t with
        ``ν`` degrees of freedom, independent samples).

    Returns
    -------
    ndarray, shape (p, p)
        ``p = n(n+1)/2 + m(m+1)/2``; summed over trajectories and inverted, the Cramér–Rao
        covariance of any unbiased estimate that reads the utility samples alone.

    Examples
    --------
    One state, one input, white noise: each sample's weight is ``1 / (σ_ξ² + 4 s²x² σ_x² + 4 r²u² σ_u²)``.

    >>> import numpy as np
    >>> from ioc.assess.crlb import utility_information
    >>> X, U = np.array([[1.0], [2.0]]), np.array([[1.0], [0.0]])
    >>> info = utility_information(X, U, np.eye(1), np.eye(1), 0.1, 0.1, 0.1)
    >>> w = 1 / (0.01 + 4 * np.array([1.0, 4.0]) * 0.01 + 4 * np.array([1.0, 0.0]) * 0.01)
    >>> bool(np.allclose(info, [[w[0] + 16 * w[1], w[0]], [w[0], w[0]]]))
    True
    """
    X, U = np.atleast_2d(np.asarray(X, float)), np.atleast_2d(np.asarray(U, float))
    N, n, m = X.shape[0], X.shape[1], U.shape[1]
    pn = vech_size(n)
    F = np.empty((N, pn + vech_size(m)))
    utility_features(X, F[:, :pn])
    utility_features(U, F[:, pn:])
    G = 2 * np.hstack([X @ S, U @ R])  # ∂ξ/∂(x⁰, u⁰), S and R symmetric
    sz = np.hstack([np.broadcast_to(np.asarray(sx, float), (N, n)), np.broadcast_to(np.asarray(su, float), (N, m))])
    sxi = np.broadcast_to(np.asarray(sxi, float), (N,))
    if phi == 0.0:
        w = 1.0 / (sxi ** 2 + np.sum((sz * G) ** 2, axis=1))
        return scale * sym(F.T @ (w[:, None] * F))
    return scale * _ar1_utility_information(F, G, sz, sxi, phi)


def _ar1_utility_information(F, G, sz, sxi, phi):
    """:func:`utility_information` under AR(1) noise: the joint information, its nuisance block eliminated."""
    from scipy import sparse
    from scipy.sparse.linalg import splu

    N, q = G.shape
    # Γ⁻¹ of a stationary unit AR(1) (Prais–Winsten's P'P): tridiagonal, 1/c² inside, 1 at the ends
    c2 = 1 - phi ** 2
    d0 = np.full(N, (1 + phi ** 2) / c2)
    d0[[0, -1]] = 1 / c2
    if N == 1:
        d0[:] = 1.0
    d1 = np.full(N - 1, -phi / c2)
    # the utility channel's weight Wξ = D Γ⁻¹ D, D = diag(1/σ_ξ)
    wxi0, wxi1 = d0 / sxi ** 2, d1 / (sxi[:-1] * sxi[1:])
    Wxi = sparse.diags([wxi1, wxi0, wxi1], [-1, 0, 1], format="csr")
    WF = Wxi @ F
    I_tt = F.T @ WF
    # nuisance z⁰ ordered sample by sample (k q + j): G as the (N, N q) block diagonal of its rows
    rows = np.repeat(np.arange(N), q)
    cols = np.arange(N * q)
    Gm = sparse.csr_matrix((G.ravel(), (rows, cols)), shape=(N, N * q))
    I_zt = Gm.T @ WF
    # the states' and inputs' own channels: each D_j Γ⁻¹ D_j on its samples k q + j
    k = np.arange(N)[:, None] * q + np.arange(q)[None, :]
    diag = d0[:, None] / sz ** 2
    off = d1[:, None] / (sz[:-1] * sz[1:])
    own = sparse.coo_matrix((np.concatenate([diag.ravel(), off.ravel(), off.ravel()]),
                             (np.concatenate([k.ravel(), k[:-1].ravel(), k[1:].ravel()]),
                              np.concatenate([k.ravel(), k[1:].ravel(), k[:-1].ravel()]))), shape=(N * q, N * q))
    I_zz = (Gm.T @ Wxi @ Gm + own).tocsc()
    return sym(I_tt - I_zt.T @ splu(I_zz).solve(np.asarray(I_zt)))
