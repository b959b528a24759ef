"""comparisons/wrong_system.py's summaries: the detection curve, its plot, and the clean sets' false alarms.

The records are made here (no fits): each one's verdict is known, so every count is derived from them.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))

import wrong_system  # noqa: E402


def _row(method, delta, level, caught, discrete=False, seed=0, plant="f16"):
    return {"method": method, "delta": delta, "level": level, "off": 0.8 * delta, "discrete": discrete,
            "seed": seed, "plant": plant, "which": "A", "outcome": "ok", "success": not caught, "eS": 0.01,
            "eR": 0.01, "gain_tolerance": 1e-4, "residual_tolerance": 1e-3}


ROWS = ([_row("sdp", d, lv, caught=d / lv > 10) for d in (0.015, 0.05, 0.2) for lv in (0.002, 0.01)]
        + [_row("sdp", d, 0.0, caught=True) for d in (0.015, 0.2)]
        + [_row("sdp", 0.0, lv, caught=lv == 0.01, seed=s) for lv in (0.0, 0.01) for s in (0, 1)])


def test_detection_curve_bins_every_wrong_file_once_by_distance_over_noise():
    curve = wrong_system.detection_curve(ROWS)["sdp"]
    wrong = [r for r in ROWS if r["delta"] > 0]
    assert sum(f for *_, f, _ in curve) == len(wrong)
    assert sum(c for *_, c in curve) == sum(not r["success"] for r in wrong)
    finite = [b for b in curve if np.isfinite(b[1])]
    assert all(lo < hi for lo, hi, _, _ in finite) and all(a[1] <= b[0] for a, b in zip(finite, finite[1:]))
    for lo, hi, fits, caught in finite:  # each bin holds the files whose ratio falls in it
        inside = [r for r in wrong if r["level"] > 0 and lo <= r["off"] / r["level"] < hi * (1 + 1e-12)]
        assert fits == len(inside) and caught == sum(not r["success"] for r in inside)
    assert curve[-1][:3] == (np.inf, np.inf, 2)  # the noise-free wrong files: the last point


def test_false_alarms_count_the_clean_sets_noise_free_included():
    fa = wrong_system.false_alarms(ROWS)
    assert fa[("sdp", "continuous", 0.0)] == (2, 0)
    assert fa[("sdp", "continuous", 0.01)] == (2, 2)
    assert all(key[2] in (0.0, 0.01) for key in fa)  # only the true system's rows


def test_detection_curve_is_plotted(tmp_path):
    pytest.importorskip("matplotlib")
    path = tmp_path / "curve.png"
    wrong_system.plot_detection(wrong_system.detection_curve(ROWS), path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_report_holds_the_curve_the_plot_and_the_false_alarms(tmp_path, monkeypatch):
    # the sweep engine stubbed by records whose verdicts follow from the case: caught beyond 10x the noise
    def run_cases(fn, cases, **kwargs):
        out = []
        for c in cases:
            caught = c["delta"] > 0 and (c["level"] == 0 or 0.8 * c["delta"] / c["level"] > 10)
            out.append(dict(_row(c["method"], c["delta"], c["level"], caught, c["discrete"], c["seed"], c["plant"]),
                            case=c))
        return out

    monkeypatch.setattr(wrong_system, "run_cases", run_cases)
    monkeypatch.setitem(sys.modules, "wrong_system", wrong_system)
    wrong_system.main(["--seeds", "1", "--plants", "f16", "--methods", "sdp", "--out", str(tmp_path)])
    md = (tmp_path / "wrong_system.md").read_text()
    assert "Detection curve" in md and "false alarms" in md and "noise-free" in md
    assert (tmp_path / "detection_curve.png").read_bytes()[:4] == b"\x89PNG"
