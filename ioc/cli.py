"""Command line: ``ioc scenarios | simulate | fit | compare`` (docs/design.md §5).

Exit codes: 0 success (also an iteration that hit its budget), 2 invalid input or usage,
3 the data do not determine the answer, 4 a solver failed. Every failure prints one line
starting ``error:`` on stderr and no traceback (set ``IOC_DEBUG=1`` to see one).

The method flags are built from the methods' option tables (:mod:`ioc.options`), so every
option a method takes has a flag with the same name, and a flag the chosen method does not
take is a usage error that names the methods taking it.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

import numpy as np

from .errors import InputError, IOCError

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse that raises :class:`InputError` instead of printing usage and exiting."""

    def error(self, message):
        raise InputError(f"{message} (see '{self.prog} --help')")


def _nonnegative_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not np.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite non-negative number")
    return v


def _method_options():
    """``{name: (Option, [methods])}`` over the registry, in a stable order."""
    from .methods import get_method, method_names

    out = {}
    for method in method_names():
        for o in get_method(method).options:
            if o.cli:
                out.setdefault(o.name, (o, []))[1].append(method)
    return out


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
    s.add_argument("--out", required=True, metavar="DATA.csv", help="the data CSV to write")
    s.add_argument("--system-out", metavar="SYS.json", help="also write the scenario's system file")
    s.add_argument("--truth-out", metavar="TRUTH.json", help="also write the true S, R, K, P")
    s.add_argument("--seed", type=int, default=0, help="seed of the probe phases and the noise (default 0)")
    s.add_argument("--noise", type=_nonnegative_float, default=0.0, metavar="SIGMA",
                   help="relative measurement-noise standard deviation on x, u and xi (default 0)")

    f = sub.add_parser("fit", help="recover (S, R) from a data CSV")
    f.add_argument("data", metavar="DATA", help="data CSV (.csv, .csv.gz), Parquet file, directory or glob pattern")
    f.add_argument("--method", required=True, choices=method_names())
    _add_common(f)
    f.add_argument("--json", metavar="OUT.json", help="write the result JSON here")

    c = sub.add_parser("compare", help="run every applicable method on one dataset")
    c.add_argument("source", metavar="SCENARIO|DATA")
    c.add_argument("--truth", metavar="TRUTH.json", help="true S and R (and K) for the error columns")
    c.add_argument("--methods", metavar="LIST", help="comma-separated subset of: " + ", ".join(method_names()))
    c.add_argument("--out", metavar="DIR", help="write report.md, results.json and figures into DIR")
    c.add_argument("--seed", type=int, default=0, help="seed of a scenario's probe phases and noise (default 0)")
    c.add_argument("--noise", type=_nonnegative_float, default=0.0, metavar="SIGMA",
                   help="relative measurement noise added to a scenario's data (default 0)")
    _add_common(c)
    return p


def _add_common(p):
    p.add_argument("--system", metavar="SYS.json", help="system file (JSON or NPZ) for model-based methods")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    g = p.add_argument_group("method options (each applies to the methods named in brackets)")
    for name, (o, methods) in _method_options().items():
        extra = f" [{', '.join(methods)}]"
        default = "" if o.default is None else f" (default {o.default})"
        g.add_argument(o.flag, dest=f"opt_{name}", metavar=o.metavar or (None if not o.choices else None),
                       choices=o.choices, help=o.help + default + extra)


def _given_options(args) -> dict:
    return {k[4:]: v for k, v in vars(args).items() if k.startswith("opt_") and v is not None}


def _check_applicable(given: dict, methods) -> None:
    """A flag no selected method takes is a usage error (CLI wording)."""
    from .methods import get_method

    table = _method_options()
    for name in given:
        takers = table[name][1]
        if not any(m in takers for m in methods):
            flag = table[name][0].flag
            which = methods[0] if len(methods) == 1 else ", ".join(methods)
            raise InputError(f"{flag} does not apply to --method{'s' if len(methods) > 1 else ''} {which}; "
                             f"it is an option of {', '.join(takers)}")
    for m in methods:
        get_method(m)


def _per_method(given: dict, methods) -> dict:
    from .methods import get_method

    out = {}
    for m in methods:
        names = {o.name for o in get_method(m).options}
        out[m] = {k: v for k, v in given.items() if k in names}
    return out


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
    from .pipeline import fit

    spec = get_method(args.method)
    given = _given_options(args)
    _check_applicable(given, [spec.name])
    system = _load_system(args)
    if spec.model_based and system is None:
        raise InputError(f"method {spec.name!r} is model-based and needs the system: pass --system SYS.json")
    dataset = read_csv(args.data, system)
    callback, close = _progress_callback(args, spec.name)
    try:
        result = fit(dataset, spec.name, system, callback=callback, **given)
    finally:
        close()
    print(result.summary())
    if args.json:
        write_json(result.to_dict(), args.json)
    return 0


def _cmd_compare(args):
    from pathlib import Path

    from .compare import compare
    from .io import read_csv, read_system, read_truth
    from .methods import method_names
    from .progress import Progress
    from .report import write_report
    from .scenarios import SCENARIOS

    if args.source in SCENARIOS:
        sc = SCENARIOS[args.source]
        dataset = sc.dataset(seed=args.seed, noise=args.noise)
        system = read_system(args.system) if args.system else sc.system
        truth = read_truth(args.truth) if args.truth else sc.truth()
    elif (Path(args.source).suffix.lower() in (".csv", ".gz", ".parquet", ".pq") or Path(args.source).exists()
          or any(ch in args.source for ch in "*?[")):  # a data file, a directory or a glob pattern
        system = read_system(args.system) if args.system else None
        dataset = read_csv(args.source, system)
        truth = read_truth(args.truth) if args.truth else None
    else:
        raise InputError(f"{args.source!r} is neither a built-in scenario ({', '.join(SCENARIOS)}) nor a CSV file")
    methods = method_names()
    if args.methods:
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        if not methods:
            raise InputError("--methods is empty")
    given = _given_options(args)
    _check_applicable(given, methods)
    bar = Progress(len(methods), "compare", enabled=False if args.quiet else None)
    try:
        comp = compare(dataset, methods, system=system, truth=truth, options=_per_method(given, methods),
                       callback=lambda i, total, note="": bar.update(i, note))
    finally:
        bar.close()
    print(comp.table())
    if args.out:
        files = write_report(comp, Path(args.out))
        print(f"report: {files[0]} ({', '.join(p.name for p in files[1:])})")
    return 0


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
