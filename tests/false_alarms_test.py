"""comparisons/false_alarms.py's precision statistic: stated precision / real RMS error over seeds (issue 28).

The records are made here (no fits), with errors whose RMS over a cell's seeds is known exactly.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))

import false_alarms  # noqa: E402

# three draws whose mean square is exactly 1 and whose middle draw is small: one draw's error is
# chi-distributed, so a calibrated precision over single draws has a median ratio well above 1
Z = (0.2, 0.6, np.sqrt(3.0 - 0.2 ** 2 - 0.6 ** 2))


def _rec(method, gen, seed, precision, z, kind="white", plant="f16", design="own"):
    return {"case": {"block": "clean", "method": method, "gen": gen, "kind": kind, "level": 0.01, "seed": seed,
                     "plant": plant, "design": design},
            "outcome": "ok", "precision": {"S": precision, "R": precision}, "eS": z * precision,
            "eR": z * precision}


def _cells(scale, precisions=(0.01, 0.03, 0.002)):
    # per cell, the plant, design and stated precision change with the seed (the fractional grid's rotation)
    return [_rec("oneshot", g, s, p, scale * z, plant=("f16", "two-mass", "random")[s], design=("own", "long")[s % 2])
            for g in ("ioc-sim", "digital", "scipy-foh") for s, (p, z) in enumerate(zip(precisions, Z))]


def test_precision_ratio_is_the_precision_over_the_rms_error_over_seeds():
    rows = _cells(1.0)
    single = np.median([r["precision"]["S"] / r["eS"] for r in rows])
    assert single > 1.5  # what a ratio of single draws would state for this calibrated precision
    cells = false_alarms.precision_ratio(rows)
    assert len(cells) == 3
    assert np.allclose(list(cells.values()), 1.0)
    # a precision twice the RMS error reads 2, half of it 0.5
    assert np.allclose(list(false_alarms.precision_ratio(_cells(0.5)).values()), 2.0)
    assert np.allclose(list(false_alarms.precision_ratio(_cells(2.0), "R").values()), 0.5)


def test_precision_ratio_splits_by_plant_and_design_on_the_full_grid_and_skips_single_draws():
    full = [_rec("sdp", "ioc-sim", s, 0.01, z, plant=p, design=d)
            for p in ("f16", "random") for d in ("own", "long") for s, z in enumerate(Z)]
    cells = false_alarms.precision_ratio(full)
    assert len(cells) == 4 and np.allclose(list(cells.values()), 1.0)
    assert false_alarms.precision_ratio([_rec("sdp", "ioc-sim", 0, 0.01, 1.0)]) == {}
    # a record without a stated precision is left out, not divided by
    rows = _cells(1.0) + [dict(_rec("oneshot", "ioc-sim", 5, 0.0, 0.3), precision={})]
    assert np.allclose(list(false_alarms.precision_ratio(rows).values()), 1.0)
