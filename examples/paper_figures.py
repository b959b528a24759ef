"""Reproduce the paper's F-16 results: the expert's P and K and Fig. 1–2 (a)–(b).

Usage: python examples/paper_figures.py [OUTDIR]   (default: report/)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import ioc
from ioc.plots import plot_states_inputs, pyplot
from ioc.scenarios import PAPER_F16_DIAGONAL, PAPER_F16_NONDIAGONAL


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
    ds = ioc.get_scenario(name).dataset()
    plt = pyplot()
    fig, (ax_x, ax_u) = plt.subplots(1, 2, figsize=(11, 3.6))
    plot_states_inputs(ax_x, ax_u, ds[0])
    fig.suptitle(f"{label}: {name} (pure expert trajectory)")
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
