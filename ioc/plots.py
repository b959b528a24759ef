"""Figures (matplotlib, imported lazily with the non-interactive Agg backend)."""

from __future__ import annotations

import numpy as np

__all__ = ["pyplot", "plot_trajectories", "plot_states_inputs", "heatmap_pair"]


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


def heatmap_pair(ax_est, ax_true, estimate, truth, label):
    """Side-by-side heatmaps of an estimated and a true matrix with a shared colour scale."""
    estimate, truth = np.atleast_2d(estimate), np.atleast_2d(truth)
    vmax = max(np.abs(estimate).max(), np.abs(truth).max(), 1e-12)
    for ax, M, what in ((ax_est, estimate, "recovered"), (ax_true, truth, "true")):
        im = ax.imshow(M, cmap="RdBu_r", vmin=-vmax, vmax=vmax)
        for (i, j), v in np.ndenumerate(M):
            ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=8)
        ax.set_title(f"{label} {what}")
        ax.set_xticks([])
        ax.set_yticks([])
    return im
