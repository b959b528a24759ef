"""Shared command-line options and output helpers of the comparison scripts."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ioc.apps.sweep import BACKENDS


def sweep_parser(description: str, default_out: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--out", default=default_out, help=f"output folder (default {default_out})")
    p.add_argument("--backend", choices=BACKENDS, default="processes",
                   help="serial, local joblib processes (default) or a Dask cluster")
    p.add_argument("--scheduler", help="Dask scheduler address; without it a LocalCluster is started")
    p.add_argument("--jobs", type=int, help="worker processes (default: all cores)")
    p.add_argument("--resume", action="store_true", help="skip cases already in OUT/results.json")
    p.add_argument("--quick", action="store_true", help="a small, fast version of the sweep")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--batch-size", type=_batch_size, default="auto",
                   help="cases per worker task (default auto: about 1 s of work, >= 4 batches per worker)")
    p.add_argument("--no-pilot", dest="pilot", action="store_false",
                   help="send every case to the workers at once instead of timing two cases here first (saves "
                        "this process's imports, seconds, on a sweep known to be long)")
    return p


def _batch_size(text: str):
    return text if text == "auto" else int(text)


def sweep_options(args) -> dict:
    """The dispatch options of :func:`sweep_parser` for :func:`ioc.apps.sweep.run_cases`."""
    return {"batch_size": args.batch_size, "pilot": args.pilot}


def out_dir(path) -> Path:
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


def write_report(out, stem: str, text: str, records) -> None:
    """A script's report: ``OUT/STEM.md`` (the text, also printed) and ``OUT/STEM.json`` (its records)."""
    out = out_dir(out)
    (out / f"{stem}.md").write_text(text)
    (out / f"{stem}.json").write_text(json.dumps(records, indent=1, default=float))
    print(text)


def write_json(obj, path) -> None:
    from ioc.io import write_json as _write

    _write(obj, path)


def markdown_table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def fit_slope(x, y) -> float:
    """Least-squares slope of log y against log x (the scaling exponent)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0) & np.isfinite(y)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def quartiles(values):
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if v.size == 0:
        return (np.nan, np.nan, np.nan)
    return tuple(np.percentile(v, [25, 50, 75]))


def dumps(obj) -> str:
    return json.dumps(obj, indent=2, default=float)
