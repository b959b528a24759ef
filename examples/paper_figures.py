"""Reproduce the paper's F-16 results: the expert's P and K, and Fig. 1 and Fig. 2.

Each figure has the paper's four panels: (a) the expert states, (b) the input, (c) the
per-episode changes of K, P, S and R of the hippocampal learning algorithm on a log scale,
(d) every element of S_i and R_i with the true values dashed. The algorithm runs with the
paper's settings (S0 = I, R0 = 0.8, alpha = 0.5) on the scenario data.

Usage: python examples/paper_figures.py [OUTDIR]   (default: report/)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import ioc
from ioc.apps.plots import plot_hippocampal_convergence, plot_states_inputs, pyplot
from ioc.core.linalg import relative_error
from ioc.data.scenarios import PAPER_F16_DIAGONAL, PAPER_F16_NONDIAGONAL


def compare_with_paper(name, paper):
    truth = ioc.get_scenario(name).truth()
    with np.printoptions(precision=4, suppress=True):
        print(f"== {name}")
        for key in ("P", "K"):
            ours, theirs = np.round(truth[key], 4), paper[key]
            print(f"{key} (ours, rounded to 4 decimals):\n{ours}\n{key} (paper):\n{theirs}")
            print(f"max |difference| = {np.abs(ours - theirs).max():.1e}")
    if "K_printed" in paper:
        print("note: the paper prints K_e[0] = -0.5919; P_e (and K_e = B'P_e/R) give -0.5819 (a typo)")
    return truth


def figure(name, path, label):
    """Run the hippocampal algorithm on ``name`` and write the four-panel figure to ``path``."""
    sc = ioc.get_scenario(name)
    ds = sc.dataset()
    truth = sc.truth()
    res = ioc.fit(ds, "hippocampal", S0=np.eye(ds.n), R0=0.8 * np.eye(ds.m), alpha=0.5)
    print(f"hippocampal on {name}: converged={res.converged} after {res.iterations} episodes "
          f"({res.seconds:.2f} s); relative error S {relative_error(res.S, truth['S']):.1e}, "
          f"R {relative_error(res.R, truth['R']):.1e}, K {relative_error(res.K, truth['K']):.1e}")
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.2))
    plot_states_inputs(axes[0, 0], axes[0, 1], ds[0])
    plot_hippocampal_convergence(axes[1, 0], axes[1, 1], res, truth)
    fig.suptitle(f"{label}: {name} — expert trajectory and hippocampal learning "
                 f"(S0 = I, R0 = 0.8, α = 0.5; {res.iterations} episodes)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0] if argv else "report")
    out.mkdir(parents=True, exist_ok=True)
    for name, paper, label in (("f16-diagonal", PAPER_F16_DIAGONAL, "Fig. 1"),
                               ("f16-nondiagonal", PAPER_F16_NONDIAGONAL, "Fig. 2")):
        compare_with_paper(name, paper)
        figure(name, out / f"{label.replace('. ', '')}_{name}.png".lower(), label)
    return 0


if __name__ == "__main__":
    sys.exit(main())
