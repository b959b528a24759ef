"""Figures (matplotlib, imported lazily with the non-interactive Agg backend)."""

from __future__ import annotations

import numpy as np

__all__ = ["pyplot", "plot_trajectories", "plot_states_inputs", "heatmap"]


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
