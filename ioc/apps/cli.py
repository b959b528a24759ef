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
import contextlib
import io
import math
import os
import sys
import warnings

from ..errors import InputError, IOCError, IOCWarning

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
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite non-negative number")
    return v


def _positive_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive sampling period in seconds")
    return v


def _method_options(only=None):
    """``{name: (Option, [methods])}`` over the registry (or the method ``only``), in a stable order."""
    from ..methods import get_method, method_names

    out = {}
    for method in method_names() if only is None else [only]:
        for o in get_method(method).options:
            if o.cli:
                out.setdefault(o.name, (o, []))[1].append(method)
    return out


def _metavar(o):
    """An option's value in help: its own metavar, its choices (argparse shows them), or a word from its name."""
    from ..methods.options import boolean

    if o.metavar or o.choices:
        return o.metavar
    return "{true,false}" if o.read is boolean else o.name.upper()


def _default_text(name, methods):
    """`` (default …)`` with each method's own default; methods whose default is ``None`` decide for themselves."""
    from ..methods import get_method

    defaults = {m: next(o.default for o in get_method(m).options if o.name == name) for m in methods}
    if len(set(map(repr, defaults.values()))) == 1:
        value = next(iter(defaults.values()))
        return "" if value is None else f" (default {value})"
    by_value = {}
    for m, v in defaults.items():
        by_value.setdefault(repr(v), (v, []))[1].append(m)
    return " (default " + "; ".join(f"{'not set' if v is None else v} for {', '.join(ms)}"
                                    for v, ms in by_value.values()) + ")"


def build_parser(light: bool = False, method: str | None = None) -> argparse.ArgumentParser:
    """The command's parser; ``light``: the commands without their arguments (enough for ``ioc --version`` and
    ``ioc --help``), so that neither the method tables nor NumPy are imported; ``method``: ``fit`` with that
    method's options alone (``ioc fit --method NAME --help``)."""
    from .. import __version__

    if light:
        method_names = list
    else:
        from ..methods import method_names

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
    f.add_argument("data", metavar="DATA", help="data CSV (.csv, .csv.gz), Parquet file, directory or glob pattern; "
                   "'-' reads standard input")
    f.add_argument("--method", required=True, choices=method_names())
    _add_data_format(f, light)
    if not light:
        f.add_argument("--offset", action="store_true",
                       help="the expert acts around an operating point, u = u* - K (x - x*), with the cost in "
                            "deviations: estimate x*, u* first (result keys x_ref, u_ref); every method")
    _add_common(f, light, only=method)
    f.add_argument("--json", metavar="OUT.json", help="write the result JSON here")
    f.add_argument("--uncertainty", nargs="?", const="auto", choices=("auto", "bootstrap", "linearized", "fisher"),
                   metavar="METHOD", help="standard errors and intervals for S and R: auto (default when the flag "
                   "is given), bootstrap, linearized or fisher (mle: its observed Fisher information; auto takes it as "
                   "the bread of a sandwich over runs of samples)")
    f.add_argument("--level", type=float, default=0.95, help="confidence level of the intervals (default 0.95)")
    f.add_argument("--samples", type=int, default=None, help="bootstrap resamples (default 200)")
    f.add_argument("--crlb", action="store_true",
                   help="add the Cramér–Rao bound of the data design at the fitted cost (result key crlb: S_std, "
                   "R_std; model-based with --system, else A and B unknown too)")
    f.add_argument("--strict", action="store_true",
                   help="exit 5 when the fit returns without success (not converged or not certified); the result "
                        "files are still written")
    f.add_argument("--seed", type=int, default=None, help="seed of the fit's random draws (statistics, uncertainty)")
    f.add_argument("--certificate-level", type=float, default=0.01, metavar="ALPHA",
                   help="the certificate's false-alarm rate per fit on well-specified data (default 0.01)")
    f.add_argument("--backend", choices=("memory", "stream", "dask"), default="memory",
                   help="memory: read the data into memory (default); stream: read them in record batches, "
                   "reduced to the statistics as they are read (memory independent of the data's length); dask: "
                   "the same with each file a task on a Dask cluster (methods that work from the statistics: "
                   "oneshot, utility-ls, sdp, hippocampal; continuous time)")
    f.add_argument("--scheduler", metavar="ADDR", help="Dask scheduler address for --backend dask (default: a local "
                   "cluster)")

    c = sub.add_parser("compare", help="run every applicable method on one dataset")
    c.add_argument("source", metavar="SCENARIO|DATA")
    c.add_argument("--truth", metavar="TRUTH.json",
                   help="true S and R (and K) for the error columns; a scenario's own truth by default")
    c.add_argument("--methods", metavar="LIST", help="comma-separated subset of: " + ", ".join(method_names()))
    c.add_argument("--out", metavar="DIR", help="write report.md, results.json and figures into DIR (created if "
                   "missing; only the files a compare writes are replaced, all of them at once)")
    c.add_argument("--seed", type=int, default=0, help="seed of a scenario's probe phases and noise (default 0)")
    c.add_argument("--noise", type=_nonnegative_float, default=0.0, metavar="SIGMA",
                   help="relative measurement noise added to a scenario's data (default 0)")
    _add_data_format(c, light)
    _add_common(c, light)

    m = sub.add_parser("methods", help="list the methods, or one method's options with its own defaults")
    m.add_argument("name", nargs="?", choices=method_names(), metavar="METHOD", help="the method to describe")
    return p


def _add_data_format(p, light=False):
    if light:
        return
    from ..statistics.hold import HOLDS

    p.add_argument("--dt", metavar="SECONDS", type=_positive_float,
                   help="the data are discrete-time, sampled every SECONDS (a digital controller); must agree with "
                        "the data's step and the system file's dt")
    p.add_argument("--columns", metavar="MAP",
                   help="rename the file's columns to ours: 't=time,x1=theta,u1=force' (our name = the file's name); "
                        "python-control's time, x[0], u[0] are recognised as they are")
    p.add_argument("--hold", choices=HOLDS, default="auto",
                   help="how the input moved between samples: auto (default: decided from the data), smooth, foh "
                        "(the probe piecewise linear, feedback continuous: python-control's forced_response) or zoh "
                        "(the input piecewise constant: a digital controller); discrete-time data are zoh")


def _add_common(p, light=False, only=None):
    if light:
        return
    p.add_argument("--system", metavar="SYS.json", help="system file (JSON or NPZ) for model-based methods, or "
                   "'identify': the data's own least-squares estimate of [A B] (probed data)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    title = (f"options of the method {only}" if only else
             "method options (each applies to the methods named in brackets; 'ioc methods NAME' lists one method's)")
    g = p.add_argument_group(title)
    for name, (o, methods) in _method_options(only).items():
        extra = "" if only else f" [{', '.join(methods)}]"
        switch = {"nargs": "?", "const": "true"} if o.default is False else {}  # a bare --flag is true
        g.add_argument(o.flag, dest=f"opt_{name}", metavar=_metavar(o), choices=o.choices,
                       help=o.help + _default_text(name, methods) + extra, **switch)


def _given_options(args) -> dict:
    return {k[4:]: v for k, v in vars(args).items() if k.startswith("opt_") and v is not None}


def _check_applicable(given: dict, methods) -> None:
    """A flag no selected method takes is a usage error (CLI wording)."""
    from ..methods import get_method
    from ..methods.options import NOT_TAKEN

    table = _method_options()
    for name in given:
        takers = table[name][1]
        if not any(m in takers for m in methods):
            flag = table[name][0].flag
            which = methods[0] if len(methods) == 1 else ", ".join(methods)
            why = "; ".join(w for w in (NOT_TAKEN.get((name, m)) for m in methods) if w)
            raise InputError(f"{flag} does not apply to --method{'s' if len(methods) > 1 else ''} {which}"
                             f"{f' ({why})' if why else ''}; it is an option of {', '.join(takers)}")
    for m in methods:
        get_method(m)


def _per_method(given: dict, methods) -> dict:
    from ..methods import get_method

    out = {}
    for m in methods:
        names = {o.name for o in get_method(m).options}
        out[m] = {k: v for k, v in given.items() if k in names}
    return out


def _progress_callback(args, desc):
    from ..core.progress import Progress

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
    from ..data.scenarios import SCENARIOS

    width = max(map(len, SCENARIOS))
    for name, sc in SCENARIOS.items():
        print(f"{name:<{width}}  n={sc.system.n} m={sc.system.m}  {sc.description}")
    return 0


def _cmd_simulate(args):
    from ..core.outputs import atomic_path, check_distinct, check_output_file, write_json_atomic
    from ..data.scenarios import get_scenario
    from ..io import write_csv, write_system

    sc = get_scenario(args.scenario)
    outputs = [(flag, path) for flag, path in [("--out", args.out), ("--system-out", args.system_out),
                                               ("--truth-out", args.truth_out)] if path is not None]
    check_distinct([], outputs)
    for flag, path in outputs:
        check_output_file(path, flag)
    ds = sc.dataset(seed=args.seed, noise=args.noise)
    with atomic_path(args.out) as tmp:
        write_csv(ds, tmp)
    if args.system_out is not None:
        with atomic_path(args.system_out) as tmp:
            write_system(sc.system, tmp)
    if args.truth_out is not None:
        write_json_atomic(sc.truth(), args.truth_out)
    print(f"wrote {args.out}: {len(ds)} trajectories, {ds.n_samples} samples (n={ds.n}, m={ds.m})")
    return 0


def _input_files(label, path):
    """``(label, file)`` of every file an input argument names (a directory's or a pattern's files; none for ``-``)."""
    from ..data.formats import expand

    if path is None or str(path) == "-":
        return []
    try:
        files, several = expand(path)
    except InputError:
        return [(label, path)]  # the reader names the problem, after the outputs are checked
    return [(f"{label} ({f})" if several else label, f) for f in files]


#: What stands for standard input in messages.
STDIN_NAME = "<stdin>"


def _stdin_copy():
    """Standard input copied to a temporary file (the readers need a regular file: they seek and read twice).

    The suffix follows the content (Parquet or CSV); the caller removes the file.
    """
    import shutil
    import tempfile

    from ..data.formats.arrow import PARQUET_MAGIC

    src = sys.stdin.buffer if sys.stdin is not None else None
    if src is None:
        raise InputError("DATA '-': there is no standard input to read")
    head = src.read(4)
    fd, tmp = tempfile.mkstemp(prefix="ioc-stdin-", suffix=".parquet" if head == PARQUET_MAGIC else ".csv")
    try:
        with os.fdopen(fd, "wb") as out:
            out.write(head)
            shutil.copyfileobj(src, out, 1 << 20)
    except BaseException:
        os.unlink(tmp)
        raise
    return tmp


class _DataSource:
    """The DATA argument as a path the readers take: standard input (``-``) copied to a temporary file.

    Inside the block an :class:`InputError` naming the temporary file names ``<stdin>`` instead.
    """

    def __init__(self, path):
        self.given, self.tmp = path, None

    def __enter__(self):
        if str(self.given) == "-":
            self.tmp = _stdin_copy()
        return self.tmp or self.given

    def __exit__(self, kind, exc, tb):
        if self.tmp is None:
            return False
        os.unlink(self.tmp)
        if isinstance(exc, InputError) and self.tmp in str(exc):
            raise type(exc)(str(exc).replace(self.tmp, STDIN_NAME)) from None
        return False


def _read_data(args, path, system):
    """The data file through the column mapping, with ``--dt`` applied (``-``: standard input)."""
    from ..data.dataset import Dataset
    from ..io import read_csv

    with _DataSource(path) as source:
        dataset = read_csv(source, system, columns=args.columns)
    if source != path:
        dataset = Dataset(dataset.trajectories, dataset.system, dict(dataset.meta, source=STDIN_NAME))
    _check_samples(dataset)
    return _with_dt(args, dataset)


def _check_samples(dataset) -> None:
    """Refuse at once data with fewer samples than states: no method can determine the gain from them."""
    from ..data.formats.batches import check_sample_count

    check_sample_count(dataset.n_samples, dataset.n, dataset.m)


def _with_dt(args, dataset):
    from ..data.dataset import Dataset

    if args.dt is None:
        return dataset
    try:
        return Dataset(dataset.trajectories, dataset.system, dict(dataset.meta), args.dt)
    except InputError as exc:
        raise InputError(f"--dt {args.dt:g}: {exc}") from None


def _load_system(args):
    if not args.system:
        return None
    if args.system == "identify":  # the data's own estimate (ioc.fit(system="identify"))
        return "identify"
    from ..io import read_system

    return read_system(args.system)


def _cmd_fit(args):
    from ..core.outputs import check_distinct, check_output_file
    from ..methods import get_method
    from ..pipeline import fit

    spec = get_method(args.method)
    given = _given_options(args)
    _check_applicable(given, [spec.name])
    if args.json is not None:
        given_files = [] if args.system == "identify" else [("--system", args.system)]
        check_distinct(_input_files("DATA", args.data) + given_files, [("--json", args.json)])
        check_output_file(args.json, "--json")
    system = _load_system(args)
    if spec.model_based and system is None:
        raise InputError(f"method {spec.name!r} is model-based and needs the system: pass --system SYS.json")
    streamed = args.backend in ("stream", "dask")
    if args.scheduler is not None and args.backend != "dask":
        raise InputError("--scheduler applies to --backend dask only")
    if streamed and args.dt is not None:
        raise InputError(f"--backend {args.backend} reads continuous-time data; --dt needs --backend memory (for now)")
    if streamed and args.crlb:
        raise InputError(f"--crlb needs the samples themselves; use --backend memory (not {args.backend})")
    callback, close = _progress_callback(args, spec.name)
    with _DataSource(args.data) if streamed else contextlib.nullcontext(args.data) as source:
        dataset = source if streamed else _read_data(args, args.data, None if system == "identify" else system)
        try:
            extra = {"backend": args.backend, "scheduler": args.scheduler, "columns": args.columns} if streamed else {}
            result = fit(dataset, spec.name, system, callback=callback, uncertainty=args.uncertainty,
                         level=args.level, samples=args.samples, seed=args.seed,
                         certificate_level=args.certificate_level, hold=args.hold, offset=args.offset, **extra,
                         **given)
        finally:
            close()
    if args.crlb:
        from ..assess.crlb import crlb

        # the bound of the model the fit used (with N, around the operating point)
        result.crlb = crlb(dataset, system if system is not None else None, result, hold=args.hold,
                           cross=result.N is not None, offset=result.x_ref is not None)
    if args.json is not None:  # the file first: a closed stdout (| head) must not lose the result
        result.to_json(args.json)
    print(cli_wording(result.summary()))
    return 5 if args.strict and not result.success else 0


def _cmd_compare(args):
    from pathlib import Path

    from ..core.outputs import check_distinct, check_output_dir
    from ..core.progress import Progress
    from ..data.scenarios import SCENARIOS
    from ..io import read_truth
    from ..methods import method_names
    from .comparison import compare

    if args.out is not None:
        from .report import REPORT_FILES

        check_output_dir(args.out, "--out")
        inputs = [("--system", None if args.system == "identify" else args.system), ("--truth", args.truth)]
        if args.source not in SCENARIOS:
            inputs += _input_files("DATA", args.source)
        check_distinct(inputs, [(f"--out (its {name})", Path(args.out) / name) for name in REPORT_FILES])
    if args.source in SCENARIOS:
        if args.columns:
            raise InputError("--columns applies to a data file, not to a built-in scenario")
        sc = SCENARIOS[args.source]
        dataset = _with_dt(args, sc.dataset(seed=args.seed, noise=args.noise))
        system = _load_system(args) if args.system else sc.system
        truth = read_truth(args.truth) if args.truth else sc.truth()
    elif (Path(args.source).suffix.lower() in (".csv", ".gz", ".parquet", ".pq") or Path(args.source).exists()
          or any(ch in args.source for ch in "*?[") or args.source == "-"):  # a data file, directory or pattern
        system = _load_system(args)
        dataset = _read_data(args, args.source, None if system == "identify" else system)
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
                       callback=lambda i, total, note="": bar.update(i, note), hold=args.hold)
    finally:
        bar.close()
    for r in comp.rows:
        r.reason = cli_wording(r.reason)
    print(comp.table())
    print("\n" + cli_wording(comp.trust()))
    if comp.truth is None and comp.succeeded:
        print("\nrecovered costs (no --truth to compare with):")
        print(comp.estimates())
    if args.out is not None:
        files = _write_report_whole(comp, Path(args.out))
        print(f"report: {files[0]} ({', '.join(p.name for p in files[1:])})")
    code = comp.exit_code()
    if code:
        print(f"error: no method gave an answer ({len(comp.rows)} refused or failed; reasons in the table"
              + (" and the report" if args.out is not None else "") + ")", file=sys.stderr)
    return code


def _write_report_whole(comp, out):
    """The report written whole or not at all: staged in a hidden folder inside ``out``, then moved in as one set.

    Two compares into one folder leave one run's files (:func:`ioc.core.outputs.install_files`);
    an interrupted one leaves the folder as it was.
    """
    import shutil
    import tempfile
    from pathlib import Path

    from ..core.outputs import install_files
    from ..errors import OutputError
    from .report import REPORT_FILES, write_report

    try:
        out.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=".ioc-report-", dir=out))
    except OSError as exc:
        raise OutputError(f"cannot write the report into {str(out)!r}: {exc.strerror or exc}") from None
    try:
        staged = write_report(comp, stage)
        files = install_files(staged, out, remove=REPORT_FILES)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return files


#: Library keywords that are not method options but have a flag of the same meaning.
#: (``dt=0.01 s`` in a message states a value, so ``dt`` is not rewritten.)
_KEYWORD_FLAGS = {"system": ("--system", "SYS.json"), "columns": ("--columns", None),
                  "truth": ("--truth", "TRUTH.json"), "backend": ("--backend", None),
                  "scheduler": ("--scheduler", "ADDR")}


def cli_wording(text: str) -> str:
    """Library wording (``alpha='auto'``, ``system=(A, B)``) in command-line wording (``--alpha auto``).

    The library speaks Python (its messages name keywords); the command line names flags.
    Only names that are options or known keywords are rewritten.
    """
    import re

    if not text:
        return text
    flags = {name: (o.flag, o.metavar) for name, (o, _) in _method_options().items()}
    flags.update(_KEYWORD_FLAGS)
    names = "|".join(sorted(map(re.escape, flags), key=len, reverse=True))
    value = r"""'([^']*)'|"([^"]*)"|(\([^()]*\))|([^\s,;()]+)"""
    pattern = re.compile(rf"(?<![\w.-])({names})=(?:{value})?")

    def repl(m):
        flag, meta = flags[m.group(1)]
        v = next((g for g in m.group(2, 3, 5) if g is not None), None)
        if v is None or m.group(4) is not None or v == "...":
            v = meta or m.group(1).upper()
        return f"{flag} {v}"

    text = pattern.sub(repl, text)
    # "--normalize trace, 'priess' or 'fixed'": the alternatives lose their quotes too
    return re.sub(r"(--[\w-]+ [\w.-]+)((?:,? (?:or )?'[\w.-]+')+)",
                  lambda m: m.group(1) + m.group(2).replace("'", ""), text)


def _cmd_methods(args):
    from ..methods import get_method, method_names

    if args.name is None:
        width = max(map(len, method_names()))
        for name in method_names():
            method = get_method(name)
            needs = "needs the system" if method.model_based else "model-free"
            print(f"{name:<{width}}  {method.summary} ({needs})")
        print("'ioc methods NAME' lists a method's options with its own defaults")
        return 0
    print(_option_help(args.name), end="")
    return 0


def _option_help(method):
    """The ``fit`` help's group of one method's options (the same text as ``ioc fit --method NAME --help``)."""
    parser = build_parser(method=method)
    fit = parser._subparsers._group_actions[0].choices["fit"]
    formatter = fit._get_formatter()
    for group in fit._action_groups:
        if group.title == f"options of the method {method}":
            formatter.start_section(group.title)
            formatter.add_arguments(group._group_actions)
            formatter.end_section()
    return formatter.format_help()


def _method_for_help(argv):
    """The method of ``ioc fit --method NAME --help`` (``None`` for any other command line)."""
    if not argv or argv[0] != "fit" or not {"-h", "--help"} & set(argv):
        return None
    for i, word in enumerate(argv):
        if word == "--method" and i + 1 < len(argv):
            return argv[i + 1]
        if word.startswith("--method="):
            return word.split("=", 1)[1]
    return None


COMMANDS = {"scenarios": _cmd_scenarios, "simulate": _cmd_simulate, "fit": _cmd_fit, "compare": _cmd_compare,
            "methods": _cmd_methods}


def run() -> int:
    """The ``ioc`` command (and ``python -m ioc``): :func:`main`, then a short interpreter exit.

    At exit the interpreter's collector would walk every object the imports made (NumPy, SciPy,
    pyarrow; docs/design.md §6.1 has the cost). Frozen objects are skipped; finalizers and
    ``atexit`` handlers still run, and the outputs are flushed and closed before this point.
    Not in :func:`main`, which tests and scripts call in their own process.

    The process is the command's own, so its allocator is told to keep freed memory for reuse
    (:func:`_reuse_freed_memory`).
    """
    import gc

    _one_blas_thread()
    _reuse_freed_memory()
    code = main()
    gc.freeze()
    return code


def _one_blas_thread():
    """Run BLAS on one thread in the command's process, unless the user set a BLAS or OpenMP thread count.

    NumPy's and SciPy's OpenBLAS each start a thread per core when loaded, and those threads
    spin for a while waiting for work, CPU taken from the reading and the fit (docs/design.md §6.1).
    The fits' matrices are small (tens of columns) and their long loops run on threads of their
    own (the reader, the statistics' two halves, a sweep's processes), so no BLAS call of a fit
    gains from more threads. Set before NumPy loads: a no-op when it already has.
    """
    from ..core.parallel import THREAD_VARS

    # OpenBLAS falls back to GOTO_NUM_THREADS, then OMP_NUM_THREADS: a user's setting of any is kept
    if "numpy" not in sys.modules and not any(os.environ.get(v) for v in THREAD_VARS):
        os.environ["OPENBLAS_NUM_THREADS"] = "1"


def _reuse_freed_memory():
    """Ask glibc's allocator to keep up to 32 MB of freed memory in one heap, and to map only arrays over 32 MB.

    By default glibc gives the top of a heap back to the system as soon as a little of it is
    free. A large log's read and its fit allocate and free megabytes chunk after chunk, so every
    reuse faulted its pages in again; keeping them spares those faults. By default each reading
    or statistics thread also allocates from a heap of its own, each keeping its freed pages: one
    heap for all (``M_ARENA_MAX``) kept about 110 MB less at the peak of a 10⁶-row fit, at the
    same CPU (docs/design.md §6.1 has the measurements). No-op where the C library is not glibc.
    """
    import ctypes

    try:
        # the C library's symbols are the interpreter's own (dlopen of the program): ``ctypes.util.find_library``
        # imported subprocess and ran ldconfig, about 15 ms of CPU on every command (issue 32)
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        import ctypes.util

        try:
            mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
        except (OSError, AttributeError):
            return
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, M_ARENA_MAX = -1, -3, -8
    mallopt(M_TRIM_THRESHOLD, 32 << 20)
    mallopt(M_MMAP_THRESHOLD, 32 << 20)
    mallopt(M_ARENA_MAX, 1)



def main(argv=None) -> int:
    """Entry point; returns the exit code."""
    if (sys.argv[1:] if argv is None else list(argv)) in (["--version"], ["-h"], ["--help"]):
        build_parser(light=True).parse_args(argv)  # prints and exits, with the start-up of argparse alone
    import numpy as np

    try:
        method = _method_for_help(sys.argv[1:] if argv is None else list(argv))
        from ..methods import method_names

        args = build_parser(method=method if method in method_names() else None).parse_args(argv)
        # Floating-point warnings would break the one-line error contract; what they signal
        # (non-finite results, failed solves) is caught and reported as an error instead.
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            warnings.simplefilter("ignore", IOCWarning)  # the command prints a result's warnings itself
            code = COMMANDS[args.command](args)
        sys.stdout.flush()  # a full disk or a closed pipe shows here, not at interpreter exit
        return code
    except BrokenPipeError:
        # The reader went away (``ioc fit … | head``): as the Python docs recommend, point stdout
        # at devnull so the interpreter's final flush does not fail again, and exit quietly.
        _silence_stdout()
        return 141  # 128 + SIGPIPE, the shell's code for a process ended by a closed pipe
    except IOCError as exc:
        if os.environ.get("IOC_DEBUG"):
            raise
        msg = _bounded(cli_wording(" ".join(str(exc).split())))
        print(f"error: {msg}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:
        if os.environ.get("IOC_DEBUG"):
            raise
        if _out_of_memory(exc):
            return _report_out_of_memory()
        if getattr(exc, "errno", None) is not None and _is_stdout_error(exc):
            _silence_stdout()
            print(f"error: cannot write the output: {exc.strerror}", file=sys.stderr)
            return 1
        print(f"error: {exc.strerror or exc}" + (f": {exc.filename}" if exc.filename else ""), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        return _report_out_of_memory()
    except RecursionError:
        print("error: input nested too deeply to read", file=sys.stderr)
        return 2
    except Exception as exc:  # last resort: one line, no traceback, never a silent wrong answer
        if os.environ.get("IOC_DEBUG"):
            raise
        if _out_of_memory(exc):  # a library that could not load or allocate (ImportError, casadi's RuntimeError)
            return _report_out_of_memory()
        print(f"error: internal error ({type(exc).__name__}: {' '.join(str(exc).split())}); "
              "rerun with IOC_DEBUG=1 for a traceback", file=sys.stderr)
        return 1


#: Longest error message printed; a longer one (a header of a million cells quoted back) is cut in its middle.
MESSAGE_CHARS = 2000


def _bounded(msg: str) -> str:
    if len(msg) <= MESSAGE_CHARS:
        return msg
    return f"{msg[:MESSAGE_CHARS * 3 // 4]} … ({len(msg) - MESSAGE_CHARS} characters left out) … " \
           f"{msg[-MESSAGE_CHARS // 4:]}"


#: What the messages of a failed allocation say (the dynamic loader, C++, the C library).
_NO_MEMORY = ("failed to map segment", "cannot allocate memory", "bad_alloc", "out of memory")


def _out_of_memory(exc) -> bool:
    """Whether ``exc`` reports memory that could not be had (a library's own wording, or ENOMEM)."""
    import errno

    if isinstance(exc, MemoryError) or getattr(exc, "errno", None) == errno.ENOMEM:
        return True
    text = str(exc).lower()
    return any(s in text for s in _NO_MEMORY)


def _report_out_of_memory() -> int:
    """One line and the exit code of a failed solve (4, docs/design.md §5): the work did not fit in memory."""
    try:
        sys.stderr.write("error: out of memory (the data or the method's workspace do not fit in the memory this "
                         "process may use)\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
    return 4


def _is_stdout_error(exc) -> bool:
    """An OSError without a file name comes from writing stdout (a full disk, ``> /dev/full``)."""
    return exc.filename is None


def _silence_stdout() -> None:
    try:
        sys.stdout.flush()
    except (OSError, ValueError):
        pass
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):  # stdout replaced (tests) or closed
        pass
