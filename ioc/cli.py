"""Command line: ``ioc scenarios | simulate | fit | compare`` (DESIGN §5).

Exit codes: 0 success (also an iteration that hit its budget), 2 invalid input or usage,
3 the data do not determine the answer, 4 a solver failed. Every failure prints one line
starting ``error:`` on stderr and no traceback (set ``IOC_DEBUG=1`` to see one).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings

import numpy as np

from .errors import InputError, IOCError

__all__ = ["main", "parse_matrix"]


class _Parser(argparse.ArgumentParser):
    """argparse that raises :class:`InputError` instead of printing usage and exiting."""

    def error(self, message):
        raise InputError(f"{message} (see '{self.prog} --help')")


def parse_matrix(text: str, name: str) -> np.ndarray:
    """Parse a matrix option: ``"2"`` (times I), ``"1,2"`` (diagonal), ``"1,0;0,2"`` or JSON ``[[1,0],[0,2]]``."""
    s = text.strip()
    try:
        if s.startswith("["):
            M = np.array(json.loads(s), dtype=float)
        else:
            rows = [[float(v) for v in r.split(",")] for r in s.split(";")]
            if len({len(r) for r in rows}) != 1:
                raise ValueError("rows of unequal length")
            M = np.array(rows, dtype=float)
            if M.shape[0] == 1:
                M = M[0]
    except (ValueError, TypeError, json.JSONDecodeError) as exc:
        raise InputError(f"--{name}: cannot parse {text!r} as a matrix ({exc})") from None
    if not np.isfinite(M).all():
        raise InputError(f"--{name}: non-finite entry in {text!r}")
    if M.ndim == 0 or M.size == 1 and M.ndim == 1:
        return M.reshape(())
    if M.ndim == 1:
        return np.diag(M)
    return M


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return v


def _nonnegative_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not np.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite non-negative number")
    return v


def _alpha(text):
    if text == "auto":
        return text
    v = _nonnegative_float(text)
    if v == 0:
        raise argparse.ArgumentTypeError("alpha must be positive or 'auto'")
    return v


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    from .methods import method_names

    p = _Parser(prog="ioc", description="Inverse optimal control of linear-quadratic regulators.")
    p.add_argument("--version", action="version", version=f"ioc {__version__}")
    sub = p.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    sub.required = True

    sub.add_parser("scenarios", help="list the built-in scenarios")

    s = sub.add_parser("simulate", help="simulate a scenario's expert data to CSV")
    s.add_argument("scenario")
    s.add_argument("--out", required=True, metavar="DATA.csv")
    s.add_argument("--system-out", metavar="SYS.json")
    s.add_argument("--truth-out", metavar="TRUTH.json")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--noise", type=_nonnegative_float, default=0.0, metavar="SIGMA",
                   help="relative measurement-noise standard deviation on x, u and xi")

    f = sub.add_parser("fit", help="recover (S, R) from a data CSV")
    f.add_argument("data", metavar="DATA.csv")
    f.add_argument("--method", required=True, choices=method_names())
    _add_method_options(f)
    f.add_argument("--json", metavar="OUT.json", help="write the result JSON here")

    c = sub.add_parser("compare", help="run every applicable method on one dataset")
    c.add_argument("source", metavar="SCENARIO|DATA.csv")
    c.add_argument("--truth", metavar="TRUTH.json")
    c.add_argument("--methods", metavar="LIST", help="comma-separated subset of: " + ", ".join(method_names()))
    c.add_argument("--out", metavar="DIR")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--noise", type=_nonnegative_float, default=0.0, metavar="SIGMA")
    _add_method_options(c)
    return p


def _add_method_options(p):
    p.add_argument("--system", metavar="SYS.json", help="system file (JSON or NPZ) for model-based methods")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    g = p.add_argument_group("method options")
    g.add_argument("--window", type=_positive_int, help="sample intervals per moment window (default 10)")
    g.add_argument("--gain-estimator", choices=("ls", "tls"), help="expert-gain estimator (eq. 7 / eq. 8)")
    g.add_argument("--S0", help="initial S (hippocampal, trajectory): scalar, diagonal '1,2,3' or '1,0;0,1'")
    g.add_argument("--R0", help="initial R (hippocampal, trajectory)")
    g.add_argument("--alpha", type=_alpha, help="hippocampal step size, a number or 'auto'")
    g.add_argument("--episodes", type=_positive_int, help="hippocampal episode budget")
    g.add_argument("--tol", type=_nonnegative_float, help="convergence tolerance")
    g.add_argument("--objective", choices=("input", "state", "both"), help="trajectory-fit objective")
    g.add_argument("--mode", choices=("auto", "exact", "residual"), help="sdp: impose or minimise the equations")
    g.add_argument("--normalize", choices=("trace", "priess", "fixed"),
                   help="scale normalisation when no utility is measured")
    g.add_argument("--R-fixed", dest="R_fixed", help="fixed R for --normalize fixed")
    g.add_argument("--solver", help="CVXPY solver name (default CLARABEL)")
    g.add_argument("--max-iter", dest="max_iter", type=_positive_int, help="IPOPT iteration limit")


def _progress_callback(args, desc):
    from .progress import Progress

    state = {}

    def callback(i, total, note=""):
        bar = state.get("bar")
        if bar is None:
            bar = state["bar"] = Progress(total, desc, enabled=None if not args.quiet else False)
        bar.update(i, note)

    def close():
        if "bar" in state:
            state["bar"].close()

    return callback, close


def _cmd_scenarios(args):
    from .scenarios import SCENARIOS

    width = max(map(len, SCENARIOS))
    for name, sc in SCENARIOS.items():
        print(f"{name:<{width}}  n={sc.system.n} m={sc.system.m}  {sc.description}")
    return 0


def _cmd_simulate(args):
    from .io import write_csv, write_json, write_system
    from .scenarios import get_scenario

    sc = get_scenario(args.scenario)
    ds = sc.dataset(seed=args.seed, noise=args.noise)
    write_csv(ds, args.out)
    if args.system_out:
        write_system(sc.system, args.system_out)
    if args.truth_out:
        write_json(sc.truth(), args.truth_out)
    print(f"wrote {args.out}: {len(ds)} trajectories, {ds.n_samples} samples (n={ds.n}, m={ds.m})")
    return 0


def _load_system(args):
    if not args.system:
        return None
    from .io import read_system

    return read_system(args.system)


def _cmd_fit(args):
    from .io import read_csv, write_json
    from .methods import get_method

    info = get_method(args.method)
    system = _load_system(args)
    if info.model_based and system is None:
        raise InputError(f"method {info.name!r} is model-based and needs the system: pass --system SYS.json")
    dataset = read_csv(args.data, system)
    kwargs = info.cli_kwargs(args)
    callback, close = _progress_callback(args, info.name)
    try:
        result = info.load()(dataset, system, callback=callback, **kwargs)
    finally:
        close()
    print(result.summary())
    if args.json:
        write_json(result.to_dict(), args.json)
    return 0


def _cmd_compare(args):
    from .compare import run_compare_cli

    return run_compare_cli(args)


COMMANDS = {"scenarios": _cmd_scenarios, "simulate": _cmd_simulate, "fit": _cmd_fit, "compare": _cmd_compare}


def main(argv=None) -> int:
    """Entry point; returns the exit code."""
    try:
        args = build_parser().parse_args(argv)
        # Floating-point warnings would break the one-line error contract; what they signal
        # (non-finite results, failed solves) is caught and reported as an error instead.
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            return COMMANDS[args.command](args)
    except IOCError as exc:
        if os.environ.get("IOC_DEBUG"):
            raise
        msg = " ".join(str(exc).split())
        print(f"error: {msg}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        print("error: out of memory", file=sys.stderr)
        return 1
    except Exception as exc:  # last resort: one line, no traceback, never a silent wrong answer
        if os.environ.get("IOC_DEBUG"):
            raise
        print(f"error: internal error ({type(exc).__name__}: {' '.join(str(exc).split())}); "
              "rerun with IOC_DEBUG=1 for a traceback", file=sys.stderr)
        return 1
