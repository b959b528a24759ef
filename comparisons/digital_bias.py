"""The bias of treating a digital controller as continuous, against the discrete-time equations.

A DC-motor servo (the plant of the ``dc-servo-200hz`` scenario) runs a ``dlqr`` expert behind a
zero-order hold at 50, 200 and 1000 Hz. Each method is fitted twice on the same samples:

- **discrete**: the data and the system carry ``dt`` (docs/design.md §3.6);
- **as continuous**: the samples are given without ``dt`` (and, to the model-based methods, the
  continuous plant ``(A_c, B_c)``), which is what a continuous-time toolkit would do.

The table gives the relative error in S and R (scale fixed by ``tr R``) and the seconds.
Usage: ``python comparisons/digital_bias.py [--rates 50,200,1000] [--methods LIST] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import ioc
from ioc.data.dataset import Dataset
from ioc.data.model import LinearSystem, QuadraticCost, Trajectory
from ioc.data.scenarios import _DC_SERVO
from ioc.data.simulate import SinusoidProbe, TrajectorySpec, simulate_dataset, zero_order_hold

METHODS = ("oneshot", "sdp", "utility-ls", "trajectory", "hippocampal")
COST = QuadraticCost(np.diag([100.0, 1.0, 0.0]), [[0.1]])


def data_at(rate: float):
    dt = 1.0 / rate
    plant = zero_order_hold(_DC_SERVO, dt)
    specs = (TrajectorySpec((1.0, 0.0, 0.0), 5.0, dt, name="expert"),
             TrajectorySpec((-0.5, 2.0, 0.1), 5.0, dt,
                            SinusoidProbe((1.3, 3.7, 8.9, 17.3, 29.1), (2.0, 1.5, 1.0, 0.7, 0.5), seed=4),
                            name="exploratory"))
    ds = simulate_dataset(plant, COST, specs)
    as_continuous = Dataset([Trajectory(t.t, t.X, t.U, t.V, t.xi, t.name) for t in ds], None)
    return ds, plant, as_continuous


def error(r):
    c = np.trace(COST.R) / np.trace(r.R)
    return max(np.linalg.norm(c * r.S - COST.S) / np.linalg.norm(COST.S),
               np.linalg.norm(c * r.R - COST.R) / np.linalg.norm(COST.R))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="50,200,1000")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--out", default="results/digital_bias")
    args = ap.parse_args(argv)
    rows = ["| rate (Hz) | method | error, discrete | error, as continuous | seconds (discrete / continuous) |",
            "|---|---|---|---|---|"]
    for rate in (float(r) for r in args.rates.split(",")):
        ds, plant, cont = data_at(rate)
        for m in args.methods.split(","):
            cells = []
            for data, system in ((ds, plant), (cont, LinearSystem(_DC_SERVO.A, _DC_SERVO.B))):
                t0 = time.perf_counter()
                try:
                    r = ioc.fit(data, m, system=system)
                    cells.append((f"{error(r):.2e}" + ("" if r.converged else " (flagged)"), time.perf_counter() - t0))
                except ioc.IOCError as exc:
                    cells.append((f"refused (exit {exc.exit_code})", time.perf_counter() - t0))
            rows.append(f"| {rate:g} | {m} | {cells[0][0]} | {cells[1][0]} | {cells[0][1]:.2f} / {cells[1][1]:.2f} |")
            print(rows[-1], flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text("\n".join(rows) + "\n")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
