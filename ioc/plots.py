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
        ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=7)
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    return im
