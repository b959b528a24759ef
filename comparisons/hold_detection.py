"""How often ``hold="auto"`` decides the input hold right, by generator and noise.

Every continuous-time generator of ``comparisons/generators.py`` (smooth: ``ioc-sim``, ``scipy-ivp``,
``pc-foh-fine`` — its probe is linear only between points 16 times finer than the samples, smooth at
their scale; first-order hold: ``pc-foh-sample``, ``scipy-foh``; zero-order hold: ``scipy-zoh``) on
each plant and design (seed ``s``: plant ``s % 3``, design ``(s // 3) % 3``), noise-free and with
white or AR(1) noise at 0.1 % and 1 % of each channel's RMS. A decision is *right* when it names the
data's hold, *cannot tell* when it says ``smooth`` for held data, and *wrong* when it names a hold
the data do not have::

    python comparisons/hold_detection.py [--seeds 9] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import generators as gen  # noqa: E402

from ioc.statistics.hold import dataset_hold  # noqa: E402

PLANTS = ("f16", "two-mass", "random")
DESIGNS = ("own", "three-short", "long")
CONDITIONS = ((0.0, "white"), (1e-3, "white"), (1e-3, "ar1"), (1e-2, "white"), (1e-2, "ar1"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=9)
    ap.add_argument("--generators", default="ioc-sim,scipy-ivp,pc-foh-fine,pc-foh-sample,scipy-foh,scipy-zoh")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    records = []
    table = defaultdict(lambda: defaultdict(int))
    for generator in args.generators.split(","):
        truth = gen.HOLD[generator]
        for seed in range(args.seeds):
            plant, design = PLANTS[seed % 3], DESIGNS[(seed // 3) % 3]
            p = gen.plant(plant, seed)
            clean, _ = gen.clean_data(generator, p, design, seed)
            for level, kind in CONDITIONS:
                trajs = gen.add_noise(clean, kind, level, gen.rng_for("noise", generator, plant, design, kind,
                                                                      level, seed))
                _, info = dataset_hold(gen.to_dataset(trajs))
                said = info["hold"]
                verdict = "right" if said == truth else ("cannot tell" if said == "smooth" else "wrong")
                records.append({"generator": generator, "plant": p.name, "design": design, "seed": seed,
                                "noise": level, "kind": kind, "truth": truth, "decided": said, "verdict": verdict,
                                **{k: info[k] for k in ("zoh_ratio", "zoh_ratio_se", "smooth_ratio", "smooth_ratio_se")
                                   if k in info}})
                table[(generator, truth)][(level, kind, verdict)] += 1
            print(f"{generator} seed {seed}: " + ", ".join(f"{r['noise']:g}/{r['kind']}={r['decided']}"
                                                            for r in records[-len(CONDITIONS):]), flush=True)
    print(f"\n{'generator':<15} {'hold':<7} " + " ".join(f"{f'{lv:g} {k}':>14}" for lv, k in CONDITIONS))
    for (generator, truth), counts in table.items():
        cells = []
        for level, kind in CONDITIONS:
            total = sum(v for (lv, k, _), v in counts.items() if (lv, k) == (level, kind))
            right, wrong = counts[(level, kind, "right")], counts[(level, kind, "wrong")]
            cells.append(f"{right}/{total}" + (f" ({wrong} wrong)" if wrong else ""))
        print(f"{generator:<15} {truth:<7} " + " ".join(f"{c:>14}" for c in cells))
    if args.json:
        Path(args.json).write_text(json.dumps(records, indent=1))


if __name__ == "__main__":
    main()
