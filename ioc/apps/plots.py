"""Figures (matplotlib, imported lazily with the non-interactive Agg backend)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..data.dataset import as_dataset
from ..errors import InputError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ..core.hints import DataLike, SystemLike
    from ..result import IOCResult

__all__ = ["pyplot", "plot_fit", "plot_trajectories", "plot_states_inputs", "heatmap"]


def pyplot():
    """``matplotlib.pyplot`` with the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_states_inputs(ax_x, ax_u, trajectory, title=""):
    """Draw one trajectory's states on ``ax_x`` and inputs on ``ax_u`` (paper Fig. 1(a)–(b))."""
    for i in range(trajectory.n):
        ax_x.plot(trajectory.t, trajectory.X[:, i], label=f"$x_{i + 1}$")
    for j in range(trajectory.m):
        ax_u.plot(trajectory.t, trajectory.U[:, j], label=f"$u_{j + 1}$")
    ax_x.set(xlabel="t [s]", ylabel="state", title=f"(a) expert states{title}")
    ax_u.set(xlabel="t [s]", ylabel="input", title=f"(b) expert input{title}")
    for ax in (ax_x, ax_u):
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")


def plot_trajectories(dataset, path, title=None):
    """One row per trajectory: states and inputs. Writes a PNG to ``path``."""
    plt = pyplot()
    rows = len(dataset)
    fig, axes = plt.subplots(rows, 2, figsize=(11, 3.2 * rows), squeeze=False)
    for r, tr in enumerate(dataset):
        plot_states_inputs(axes[r, 0], axes[r, 1], tr, title=f" — {tr.name}" if tr.name else "")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def heatmap(ax, M, title, ref=None):
    """Annotated heatmap of ``M``; the colour scale is set by ``ref`` (e.g. the true matrix) if given."""
    M = np.atleast_2d(M)
    scale = np.abs(M if ref is None else np.atleast_2d(ref)).max() or 1.0
    im = ax.imshow(M, cmap="RdBu_r", vmin=-scale, vmax=scale)
    for (i, j), v in np.ndenumerate(M):
        ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=8,
                color="white" if abs(v) > 0.6 * scale else "black")
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    return im


# ---- hippocampal learning (paper Fig. 1–2 (c)–(d)) ------------------------------------------

def plot_hippocampal_convergence(ax_c, ax_d, result, truth=None):
    """Draw the paper's Fig. 1(c)–(d) from a hippocampal ``result.history``.

    (c) on a log scale against the episode: ``‖K_{i+1} − K_i‖``, ``‖P_{i+1} − P_i‖``,
    ``‖S_{i+1} − S_i‖`` and ``‖R_{i+1} − R_i‖`` (spectral norms, as in the paper);
    (d) every element of ``S_i`` (upper triangle) and ``R_i`` against the episode, with the
    true values (``truth["S"]``, ``truth["R"]``) dashed in the same colour. Episode 0 is the
    initial cost (``history["S0"]`` etc.) when the history has it.
    """
    from matplotlib.ticker import MaxNLocator

    hist = result.history
    first = 0 if "S0" in hist else 1

    def series(key):
        M = np.asarray(hist[key])
        return np.concatenate([np.asarray(hist[key + "0"])[None], M]) if first == 0 else M

    episodes = np.arange(first, first + len(hist["S"]) + (1 - first))
    for key, label in (("K", "K"), ("P", "P"), ("S", "S"), ("R", "R")):
        M = series(key)
        if M.shape[0] < 2:
            continue
        d = np.linalg.norm(np.diff(M, axis=0), ord=2, axis=(1, 2))
        d = np.where(d > 0, d, np.nan)  # exact zeros cannot be drawn on a log scale
        ax_c.semilogy(episodes[1:], d, label=rf"$\|{label}_{{i+1}} - {label}_i\|$")
    ax_c.set(xlabel="episode $i$", ylabel="change per episode", title="(c) convergence")
    ax_c.grid(alpha=0.3, which="both")
    ax_c.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax_c.legend(loc="best", fontsize="small")

    colours = iter(pyplot().rcParams["axes.prop_cycle"].by_key()["color"] * 10)
    for key in ("S", "R"):
        M = series(key)
        k = M.shape[-1]
        for i, j in zip(*np.triu_indices(k)):
            c = next(colours)
            ax_d.plot(episodes, M[:, i, j], color=c, label=f"${key}_{{{i + 1}{j + 1}}}$")
            if truth is not None and key in truth:
                ax_d.axhline(np.atleast_2d(truth[key])[i, j], color=c, ls="--", lw=1)
    ax_d.set(xlabel="episode $i$", ylabel="element value",
             title="(d) elements of $S_i$, $R_i$" + (" (true: dashed)" if truth is not None else ""))
    ax_d.grid(alpha=0.3)
    ax_d.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax_d.legend(loc="best", fontsize="x-small", ncol=2)


__all__ += ["plot_hippocampal_convergence"]


def _closed_loop(system, K, trajectory, dt):
    """The fitted expert ``u = -K x + v`` re-simulated from the recorded ``x0`` with the recorded probe ``v``.

    Continuous time: the probe linear between samples (scipy.signal.lsim's interpolation); discrete time: the
    difference equation itself.
    """
    from scipy import signal

    A, B, K = system.A, system.B, np.asarray(K, float)
    t, X0 = trajectory.t, trajectory.X[0]
    V = trajectory.V if trajectory.V is not None else np.zeros((t.size, B.shape[1]))
    Acl = A - B @ K
    if dt is None:
        _, _, X = signal.lsim((Acl, B, np.eye(A.shape[0]), np.zeros_like(B)), V, t, X0=X0)
        X = np.reshape(X, (t.size, -1))
    else:
        X = np.empty((t.size, A.shape[0]))
        X[0] = X0
        for k in range(t.size - 1):
            X[k + 1] = Acl @ X[k] + B @ V[k]
    return X, V - X @ K.T


def plot_fit(result: IOCResult, data: DataLike, *, system: SystemLike | None = None,
             trajectories: int = 3) -> Figure:
    """The fit beside its data: re-simulated closed loop, utility residuals and the certificate.

    One row per trajectory (the first ``trajectories`` of them): the recorded states and inputs
    (solid) beside the fitted expert's closed loop ``u = -K x + v`` re-simulated from the recorded
    initial state with the recorded probe (dashed), and the utility residuals
    ``xi - (x'Sx + u'Ru)``; a last row shows each certificate figure against its tolerance.

    Parameters
    ----------
    result : IOCResult
        The fit, from :func:`ioc.fit`.
    data
        The data it was fitted to, in any form :func:`ioc.fit` takes.
    system : LinearSystem, optional
        The plant for the re-simulation (default: the data's own). Without one the states and inputs
        panels show the recorded data alone.
    trajectories : int
        At most this many trajectories are drawn (default 3).

    Returns
    -------
    matplotlib.figure.Figure
        A figure not attached to any pyplot state (works under any backend, Agg included): show it in
        a notebook, or ``fig.savefig(path)``. It has ``3 * rows + 1`` axes.

    See Also
    --------
    fit : The fit to draw.
    IOCResult.summary : The same fit as a table.

    Examples
    --------
    >>> import ioc
    >>> data = ioc.get_scenario("f16-nondiagonal").dataset()
    >>> fig = ioc.plot_fit(ioc.fit(data, "oneshot"), data)
    >>> len(fig.axes)  # 2 trajectories x (states, inputs, utility residuals) + the certificate
    7
    """
    from matplotlib.figure import Figure

    if not isinstance(trajectories, int | np.integer) or isinstance(trajectories, bool) or trajectories < 1:
        raise InputError(f"trajectories must be a positive integer, got {trajectories!r}")
    dataset = as_dataset(data)
    system = system if system is not None else dataset.system
    S, R = np.asarray(result.S, float), np.asarray(result.R, float)
    if S.shape != (dataset.n, dataset.n) or R.shape != (dataset.m, dataset.m):
        raise InputError(f"the result is for n={S.shape[0]}, m={R.shape[0]} but the data have "
                         f"n={dataset.n}, m={dataset.m}")
    shown = list(dataset)[:trajectories]
    fig = Figure(figsize=(14, 3.0 * (len(shown) + 1)), layout="constrained")
    grid = fig.add_gridspec(len(shown) + 1, 3)
    for r, tr in enumerate(shown):
        row = [fig.add_subplot(grid[r, c]) for c in range(3)]
        ax_x, ax_u, ax_r = row
        label = f" — {tr.name}" if tr.name else ""
        fitted = _closed_loop(system, result.K, tr, result.dt) if system is not None else None
        for signal, ax, sim, what in ((tr.X, ax_x, None if fitted is None else fitted[0], "x"),
                                      (tr.U, ax_u, None if fitted is None else fitted[1], "u")):
            for i in range(signal.shape[1]):
                (line,) = ax.plot(tr.t, signal[:, i], label=f"${what}_{i + 1}$")
                if sim is not None:
                    ax.plot(tr.t, sim[:, i], "--", color=line.get_color())
        ax_x.set(xlabel="t [s]", ylabel="state", title=f"states{label} (dashed: fitted expert)")
        ax_u.set(xlabel="t [s]", ylabel="input", title=f"inputs{label} (dashed: fitted expert)")
        if tr.xi is not None:
            model = np.einsum("ti,ij,tj->t", tr.X, S, tr.X) + np.einsum("ti,ij,tj->t", tr.U, R, tr.U)
            ax_r.plot(tr.t, tr.xi - model, ".", markersize=2)
            ax_r.axhline(0.0, color="k", linewidth=0.8)
        else:
            ax_r.text(0.5, 0.5, "no measured utility", ha="center", va="center", transform=ax_r.transAxes)
        ax_r.set(xlabel="t [s]", ylabel="ξ − (x'Sx + u'Ru)", title=f"utility residuals{label}")
        for ax in row:
            ax.grid(alpha=0.3)
        for ax in (ax_x, ax_u):
            ax.legend(loc="best", fontsize="small")
    _plot_certificate(fig.add_subplot(grid[-1, :]), result)
    return fig


def _plot_certificate(ax, result):
    """Each certificate figure and its tolerance (log scale), the failed ones in red."""
    checks = ((result.diagnostics or {}).get("certificate") or {}).get("checks") or {}
    figures = {k: c for k, c in checks.items() if c.get("value") is not None and c.get("tolerance") is not None}
    if not figures:
        ax.text(0.5, 0.5, "no certificate", ha="center", va="center", transform=ax.transAxes)
        ax.set(title="certificate")
        return
    names = list(figures)
    tiny = np.finfo(float).tiny  # a zero figure still shows on the log axis
    value = np.maximum([float(figures[k]["value"]) for k in names], tiny)
    tol = np.maximum([float(figures[k]["tolerance"]) for k in names], tiny)
    y = np.arange(len(names))
    colors = ["tab:green" if figures[k].get("passed") else "tab:red" for k in names]
    ax.barh(y, value, color=colors, label="figure")
    ax.scatter(tol, y, marker="|", s=400, color="k", label="tolerance", zorder=3)
    ax.set_xscale("log")
    ax.set_yticks(y, names)
    ax.set(title=f"certificate: {result.status}", xlabel="figure (bar) against its tolerance (|)")
    ax.grid(alpha=0.3, axis="x")
