"""The statistics' tall QRs: Householder (``ioc.core.qr.fold``) against CholeskyQR2 (issue 32, "Reading").

    python comparisons/bench_qr.py [--rows 4096] [--repeats 200] [--quick] [--out results/bench]

Every per-sample kind of the statistics is folded ``FOLD_ROWS`` rows at a time into its running
triangular factor: ``fold(R, M)``, LAPACK's ``dgeqrf`` on ``[R; M]`` (Householder, BLAS-2 at these
widths). CholeskyQR2 needs only matrix products: ``G = A'A``, ``R1 = chol(G)``, ``Q = A R1^-1``,
``R = chol(Q'Q) R1`` (BLAS-3), O(eps)-accurate up to ``cond(A)`` about 1e8. For each width (those of
the 10⁶-row bench's folds at n = 3, m = 1: 4 .. 15 columns, and wider ones of larger systems) it
prints the CPU per fold of each, measured in turns (one call of each, alternately, ``--repeats``
times: the paired median), on one BLAS thread; and the largest relative difference between the two
factors over random matrices with condition numbers 1e2 .. 1e12.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ioc.core.linalg import canonical_factor  # noqa: E402
from ioc.core.parallel import one_blas_thread  # noqa: E402
from ioc.core.qr import FOLD_ROWS, fold  # noqa: E402


def cholesky_qr2(R: np.ndarray, M: np.ndarray) -> np.ndarray:
    """The factor of ``[R; M]`` by CholeskyQR2, the rows' two parts never stacked.

    ``Q = [R; M] R1^-1`` by a product with the small triangle's inverse: the fastest form measured here
    (a triangular solve with the tall rows took about 1.5x as long).
    """
    from scipy.linalg import solve_triangular

    R1 = np.linalg.cholesky(R.T @ R + M.T @ M).T
    inv = solve_triangular(R1, np.eye(R1.shape[0]))
    QR, QM = R @ inv, M @ inv
    return np.linalg.cholesky(QR.T @ QR + QM.T @ QM).T @ R1


def conditioned(rows, cols, cond, rng):
    """A random ``rows × cols`` matrix whose singular values run geometrically from 1 to ``1/cond``."""
    U = np.linalg.qr(rng.standard_normal((rows, cols)))[0]
    V = np.linalg.qr(rng.standard_normal((cols, cols)))[0]
    return (U * np.geomspace(1.0, 1.0 / cond, cols)) @ V.T


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=FOLD_ROWS)
    p.add_argument("--repeats", type=int, default=200)
    p.add_argument("--quick", action="store_true", help="20 repeats (make bench --quick)")
    p.add_argument("--out", default="results/bench", help="folder for bench_qr.md")
    args = p.parse_args(argv)
    repeats = 20 if args.quick else args.repeats
    rng = np.random.default_rng(0)
    lines = ["| columns | Householder fold (µs) | CholeskyQR2 (µs) | CholeskyQR2 / Householder (paired) |",
             "|---:|---:|---:|---:|"]
    print("\n".join(lines))
    with one_blas_thread():
        for cols in (4, 7, 8, 9, 15, 24, 45, 54):
            M = rng.standard_normal((args.rows, cols))
            R = np.triu(rng.standard_normal((cols, cols)))
            fold(R, M), cholesky_qr2(R, M)
            hh, cq = [], []
            for i in range(repeats):
                for f, out in ((fold, hh), (cholesky_qr2, cq))[:: 1 if i % 2 == 0 else -1]:
                    t = time.process_time()
                    f(R, M)
                    out.append(time.process_time() - t)
            ratio = np.median(np.array(cq) / np.maximum(hh, 1e-9))
            lines.append(f"| {cols} | {np.median(hh) * 1e6:.0f} | {np.median(cq) * 1e6:.0f} | {ratio:.2f} |")
            print(lines[-1], flush=True)
    lines += ["", "| cond(A) | largest relative difference of the factors (8 matrices of 15 columns) |", "|---:|---:|"]
    print("\n".join(lines[-3:]))
    zero = np.zeros((0, 15))
    for cond in (1e2, 1e4, 1e6, 1e8, 1e10, 1e12):
        worst = 0.0
        for _ in range(8):
            A = conditioned(args.rows, 15, cond, rng)
            ref = canonical_factor(fold(zero, A))
            try:
                got = canonical_factor(cholesky_qr2(zero, A))
                worst = max(worst, float(np.abs(got - ref).max() / np.abs(ref).max()))
            except np.linalg.LinAlgError:
                worst = np.inf
        lines.append(f"| {cond:.0e} | {'Cholesky failed' if worst == np.inf else f'{worst:.1e}'} |")
        print(lines[-1])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_qr.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
