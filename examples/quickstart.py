"""Quick start: simulate a scenario, fit it with every method, compare the results.

    python examples/quickstart.py [SCENARIO]
"""

from __future__ import annotations

import sys

import numpy as np

import ioc
from ioc.apps.comparison import compare


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    scenario = ioc.get_scenario(argv[0] if argv else "f16-nondiagonal")
    data = scenario.dataset()                  # one pure expert + one probed trajectory, noise-free
    truth = scenario.truth()                   # S, R and the forward oracle's K, P

    print(f"{scenario.name}: {len(data)} trajectories, {data.n_samples} samples, n={data.n}, m={data.m}")
    print("expert gain (eq. 7):", np.round(ioc.estimate_gain(data), 4))

    # Every method on the same data; model-based ones get the system, model-free ones do not need it.
    comparison = compare(data, system=scenario.system, truth=truth)
    print(comparison.table())

    best = min((r for r in comparison.rows if r.status == "ok"), key=lambda r: r.S_error)
    with np.printoptions(precision=4, suppress=True):
        print(f"\nmost accurate: {best.method}\nS =\n{best.result.S}\nR =\n{best.result.R}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
