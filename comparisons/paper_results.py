"""The paper's results: its P and K, Fig. 1 and 2, and what every method needs to match them.

For the four F-16 scenarios it runs every method and reports the iterations (episodes for
the hippocampal method) and the relative errors; the figures come from
examples/paper_figures.py. Writes OUT/paper_results.md, OUT/paper_results.json, PNGs.

    python comparisons/paper_results.py --out results/paper
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
from common import markdown_table, out_dir, write_json

import ioc
from ioc.apps.comparison import compare
from ioc.data.scenarios import PAPER_F16_DIAGONAL, PAPER_F16_NONDIAGONAL

SCENARIOS = ("f16-diagonal", "f16-nondiagonal", "f16-diagonal-expert-utility", "f16-nondiagonal-expert-utility")


def paper_matrices():
    rows = []
    for name, paper in (("f16-diagonal", PAPER_F16_DIAGONAL), ("f16-nondiagonal", PAPER_F16_NONDIAGONAL)):
        truth = ioc.get_scenario(name).truth()
        for key in ("P", "K"):
            rows.append([name, key, f"{np.abs(np.round(truth[key], 4) - paper[key]).max():.1e}",
                         np.array2string(np.round(truth[key], 4), separator=", ").replace("\n", "")])
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/paper")
    p.add_argument("--quick", action="store_true", help="only the two utility-on-all-samples scenarios")
    args = p.parse_args(argv)
    out = out_dir(args.out)
    md = ["# The paper's F-16 results", "", "## P and K (forward oracle, rounded as printed)", "",
          markdown_table(["scenario", "matrix", "max |ours − paper|", "ours"], paper_matrices()),
          "", "The paper's diagonal-case K_e[0] = −0.5919 is a typo for −0.5819 (= B'P_e / R).", ""]
    record = {}
    for name in SCENARIOS[:2] if args.quick else SCENARIOS:
        sc = ioc.get_scenario(name)
        comp = compare(sc.dataset(), system=sc.system, truth=sc.truth())
        record[name] = comp.as_dict()
        md += [f"## {name}", "", comp.markdown_table(), ""]
    write_json(record, out / "paper_results.json")
    fig = subprocess.run([sys.executable, str(Path(__file__).parents[1] / "examples" / "paper_figures.py"), str(out)],
                         capture_output=True, text=True)
    if fig.returncode:
        md += ["Figures failed:", "", "```", fig.stderr[-2000:], "```"]
    else:
        md += ["## Figures", ""] + [f"![{f.stem}]({f.name})" for f in sorted(out.glob("fig*.png"))]
    (out / "paper_results.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return fig.returncode


if __name__ == "__main__":
    sys.exit(main())
