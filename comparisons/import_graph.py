"""The package's own import graph, imports inside functions included (docs/design.md §6.1).

Lists every intra-package import edge (module level and function level), the strongly connected
components of the graph (import cycles), the private (underscore) names imported across modules,
and the module and folder sizes in lines::

    python comparisons/import_graph.py [--root ioc] [--edges] [--json out.json]

An edge ``a -> b`` means that module ``a`` imports module ``b`` (``from .b import x``, ``from . import
b``, ``import ioc.b``, or ``importlib.import_module`` with a constant name). Importing a submodule also
runs its package's ``__init__``: that implicit edge is counted unless the package encloses the
importer (it is then already being imported). The top package ``ioc`` itself is left out: its
``__init__`` imports nothing at module level (PEP 562 ``__getattr__``).
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from collections import defaultdict
from pathlib import Path


def module_files(root: Path) -> dict[str, Path]:
    pkg = root.name
    out = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    assert pkg in out
    return out


def _resolve(importer: str, is_package: bool, level: int, module: str | None) -> str:
    if level == 0:
        return module or ""
    base = importer.split(".")
    if not is_package:
        base = base[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


class _Visitor(ast.NodeVisitor):
    def __init__(self, name, is_package, modules, pkg):
        self.name, self.is_package, self.modules, self.pkg = name, is_package, modules, pkg
        self.depth = 0
        self.edges = []     # (target, kind, lineno)
        self.private = []   # (target, name, lineno)

    def _scope(self):
        return "function" if self.depth else "module"

    def visit_FunctionDef(self, node):
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_AsyncFunctionDef = visit_FunctionDef

    def _add(self, target, lineno, kind=None):
        if target in self.modules and target != self.name:
            self.edges.append((target, kind or self._scope(), lineno))

    def visit_Import(self, node):
        for alias in node.names:
            if alias.name == self.pkg or alias.name.startswith(self.pkg + "."):
                self._add(alias.name, node.lineno)

    def visit_ImportFrom(self, node):
        base = _resolve(self.name, self.is_package, node.level, node.module)
        if not (base == self.pkg or base.startswith(self.pkg + ".")):
            return
        for alias in node.names:
            sub = f"{base}.{alias.name}"
            if sub in self.modules:
                self._add(sub, node.lineno)
            else:
                self._add(base, node.lineno)
                if alias.name.startswith("_") and not alias.name.startswith("__") and base != self.name:
                    self.private.append((base, alias.name, node.lineno))

    def visit_Call(self, node):
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
        if name == "import_module" and node.args:
            arg = node.args[0]
            pkg_arg = node.args[1] if len(node.args) > 1 else None
            text = None
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                text = arg.value
            elif isinstance(arg, ast.JoinedStr):
                # f"{__name__}.{x}" / f".{x}": the prefix names the package; the rest is dynamic
                text = "".join(v.value if isinstance(v, ast.Constant) else "{}" for v in arg.values)
            if text is not None:
                anchor = self.name if self.is_package else self.name.rpartition(".")[0]
                if text.startswith("{}"):
                    text = anchor + text[2:]
                if text.startswith("."):
                    text = (anchor if pkg_arg is not None else self.name) + text
                if "{}" in text:
                    prefix = text.split("{}")[0].rstrip(".")
                    for m in self.modules:
                        if m.startswith(prefix + ".") and m.count(".") == prefix.count(".") + 1:
                            self._add(m, node.lineno, "dynamic")
                else:
                    self._add(text, node.lineno, "dynamic")
        self.generic_visit(node)


def graph(root: Path):
    modules = module_files(root)
    pkg = root.name
    edges = defaultdict(list)
    private = []
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), str(path))
        v = _Visitor(name, path.name == "__init__.py", modules, pkg)
        v.visit(tree)
        for target, kind, line in v.edges:
            edges[name].append((target, kind, line))
            # the packages between the top package and the target run first, unless they enclose the importer
            parts = target.split(".")
            for i in range(2, len(parts)):
                parent = ".".join(parts[:i])
                if parent in modules and not (name == parent or name.startswith(parent + ".")):
                    edges[name].append((parent, kind + " (package)", line))
        private += [(name, t, n, line) for t, n, line in v.private]
    return modules, edges, private


def strongly_connected(nodes, succ):
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]
    sys.setrecursionlimit(10000)

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in succ.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            out.append(sorted(comp))

    for v in nodes:
        if v not in index:
            visit(v)
    return out


def sizes(root: Path, modules):
    lines = {m: len(p.read_text().splitlines()) for m, p in modules.items()}
    folders = defaultdict(int)
    for m, p in modules.items():
        folders[str(p.parent.relative_to(root.parent))] += lines[m]
    return lines, dict(folders)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default=str(Path(__file__).resolve().parents[1] / "ioc"))
    ap.add_argument("--edges", action="store_true", help="list every edge")
    ap.add_argument("--sizes", action="store_true", help="list module and folder sizes")
    ap.add_argument("--json", help="write the figures to this file")
    args = ap.parse_args(argv)
    root = Path(args.root).resolve()
    modules, edges, private = graph(root)
    pkg = root.name
    succ = {m: sorted({t for t, _, _ in es if t != pkg}) for m, es in edges.items()}
    nodes = [m for m in modules if m != pkg]
    comps = [c for c in strongly_connected(nodes, succ) if len(c) > 1]
    lines, folders = sizes(root, modules)
    n_edges = sum(len({(t, k) for t, k, _ in es}) for es in edges.values())
    by_kind = defaultdict(int)
    for es in edges.values():
        for _t, k in {(t, k) for t, k, _ in es}:
            by_kind[k.split(" ")[0]] += 1

    if args.edges:
        print("edges (importer -> imported [kind] line):")
        for m in sorted(edges):
            for t, k, line in sorted(set(edges[m])):
                print(f"  {m} -> {t} [{k}] {line}")
    print(f"modules: {len(modules)} ({sum(lines.values())} lines); directly in {pkg}/: "
          f"{sum(1 for m, p in modules.items() if p.parent == root and p.name != '__init__.py')} modules "
          f"(+ __init__)")
    print(f"edges: {n_edges} (" + ", ".join(f"{k} {v}" for k, v in sorted(by_kind.items())) + ")")
    print(f"import cycles (strongly connected components of more than one module): {len(comps)}")
    for c in comps:
        print(f"  {len(c)} modules: {', '.join(c)}")
    pairs = sorted({(a, b) for a, b, _, _ in private})
    triples = sorted({(a, b, n) for a, b, n, _ in private})
    print(f"private names imported across modules: {len(triples)} (importer, name) over {len(pairs)} pairs of modules")
    for a, b, n, line in sorted(private):
        print(f"  {a}:{line} imports {b}.{n}")
    outside = sorted({(m, t) for m, es in edges.items() for t, _, _ in es
                      if any(p.startswith("_") and not p.startswith("__") for p in t.split(".")[1:])
                      and not (m == t.rpartition(".")[0] or m.startswith(t.rpartition(".")[0] + "."))})
    print(f"private modules imported from outside their package: {len(outside)}")
    for m, t in outside:
        print(f"  {m} imports {t}")
    if args.sizes:
        print("sizes (lines):")
        for f, n in sorted(folders.items()):
            print(f"  {f}/  {n}")
        for m, n in sorted(lines.items()):
            print(f"    {m}  {n}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "modules": lines, "folders": folders, "cycles": comps,
            "private": [list(p) for p in private],
            "edges": {m: sorted({(t, k) for t, k, _ in es}) for m, es in edges.items()},
        }, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
