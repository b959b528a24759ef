"""Fit your own CSV: write one (here from a simulated expert), read it, fit, plot.

    python examples/own_data.py [OUTDIR]

Replace the first step with your own file in the data format of the README
(columns t, x1..xn, u1..um, optional v1..vm and xi).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import ioc
from ioc.apps.plots import heatmap, plot_states_inputs, pyplot
from ioc.core.linalg import relative_error
from ioc.io import read_csv, write_csv


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0] if argv else "report/own_data")
    out.mkdir(parents=True, exist_ok=True)

    # 1. A user's CSV: here a two-input system recorded with a 0.5 % sensor noise.
    scenario = ioc.get_scenario("two-mass-mimo")
    csv_path = out / "my_expert.csv"
    write_csv(scenario.dataset(seed=7, noise=0.005), csv_path)

    # 2. Read it back and fit it without the model (the data carry a probe and utility samples).
    data = read_csv(csv_path)
    result = ioc.fit(data, "oneshot")
    print(result.summary())

    # 3. Look at it: the data, and the recovered S and R next to the values used to make the file.
    plt = pyplot()
    fig = plt.figure(figsize=(12, 7))
    ax_x, ax_u = fig.add_subplot(2, 2, 1), fig.add_subplot(2, 2, 2)
    plot_states_inputs(ax_x, ax_u, data[1], title=" (probed trajectory)")
    axes = [fig.add_subplot(2, 4, 5 + k) for k in range(4)]
    heatmap(axes[0], result.S, "S recovered", ref=scenario.cost.S)
    heatmap(axes[1], scenario.cost.S, "S used for the file")
    heatmap(axes[2], result.R, "R recovered", ref=scenario.cost.R)
    heatmap(axes[3], scenario.cost.R, "R used for the file")
    fig.tight_layout()
    fig.savefig(out / "own_data.png", dpi=110)
    plt.close(fig)
    err = relative_error(result.S, scenario.cost.S)
    print(f"relative error of S: {err:.2e}; wrote {csv_path} and {out / 'own_data.png'}")
    return 0 if np.isfinite(err) else 1


if __name__ == "__main__":
    sys.exit(main())
