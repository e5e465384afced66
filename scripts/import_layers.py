"""The import layers of tso_app's wings, and any import cycle.

    python scripts/import_layers.py          # the layers, the arrows between wings, cycles
    python scripts/import_layers.py --json   # the same as JSON

Every import counts, a lazy one inside a function too (it is an arrow all the same). A wing is
a top-level entry of ``tso_app/``: a package (``cell``, ``runtime``, ...) or a module
(``cli``, ``errors``). A name taken from the package root (``from tso_app import
__version__``) is no arrow: importing any submodule runs the root first anyway. ``WINGS`` below is the intended order, bottom first: a wing may import
only the wings below it (and itself). Exit 1 when a wing imports one above it, when two wings
import each other (directly or round a longer loop), or when two modules do.
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path

PACKAGE = "tso_app"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE

# Bottom first. Wings on one line are independent of each other.
WINGS: tuple[tuple[str, ...], ...] = (
    ("errors", "glsetup", "_lazy"),  # the exit codes; the GL backend; the lazy attribute helper
    ("motion",),  # planning with mink: hardware types in, trajectories out
    ("runtime",),  # the App and everything it runs; built objects only
    ("config",),  # the schema, loading, messages
    ("cell",),  # config -> typed settings -> built cells: every assembler
    ("evaluation", "liveview", "gym"),  # episodes at scale; the viewers; the Gymnasium envs
    ("commands",),  # one module per command
    ("cli",),  # the face
    ("__main__", "__init__"),  # python -m tso_app; the package root (it registers the gym envs)
)


def wing_of(module: str) -> str | None:
    """``tso_app.cell.session`` -> ``cell``; ``tso_app.cli`` -> ``cli``; None outside tso_app."""
    parts = module.split(".")
    if parts[0] != PACKAGE:
        return None
    return parts[1] if len(parts) > 1 else "__init__"


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """Every tso_app module ``path`` imports (``from tso_app import cli`` counts as tso_app.cli)."""
    tree = ast.parse(path.read_text(), str(path))
    here = module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == PACKAGE)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from . import x / from .x import y
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            if base.split(".")[0] != PACKAGE:
                continue
            for a in node.names:
                candidate = f"{base}.{a.name}"
                is_module = (ROOT.parent / Path(*candidate.split("."))).with_suffix(".py").is_file() or \
                    (ROOT.parent / Path(*candidate.split(".")) / "__init__.py").is_file()
                if is_module:
                    found.add(candidate)
                elif base != PACKAGE:  # a name of the package root itself (__version__) is no arrow:
                    found.add(base)  # every import of a submodule runs the root first anyway
    found.discard(here)
    return found


def module_graph() -> dict[str, set[str]]:
    return {module_name(p): imports_of(p) for p in sorted(ROOT.rglob("*.py")) if "__pycache__" not in p.parts}


def wing_graph(modules: dict[str, set[str]]) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for m, deps in modules.items():
        w = wing_of(m)
        graph.setdefault(w, set())
        for d in deps:
            dw = wing_of(d)
            if dw is not None and dw != w:
                graph[w].add(dw)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one member (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in graph:
                continue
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
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def level_of() -> dict[str, int]:
    return {w: i for i, line in enumerate(WINGS) for w in line}


def upward(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    """(wing, wing above it or on its own line that it imports), and wings WINGS does not name."""
    level = level_of()
    bad = []
    for w, deps in sorted(graph.items()):
        for d in sorted(deps):
            if w not in level or d not in level or level[d] >= level[w]:
                bad.append((w, d))
    return bad


def report() -> dict:
    modules = module_graph()
    wings = wing_graph(modules)
    return {
        "layers": [list(line) for line in WINGS],
        "arrows": {w: sorted(d) for w, d in sorted(wings.items())},
        "wing_cycles": cycles(wings),
        "module_cycles": cycles(modules),
        "upward": [list(p) for p in upward(wings)],
        "unplaced": sorted(w for w in wings if w not in level_of()),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    r = report()
    if args.json:
        print(json.dumps(r, indent=1))
    else:
        level = level_of()
        for i, line in reversed(list(enumerate(WINGS))):
            for w in line:
                below = r["arrows"].get(w, [])
                print(f"{i}  {w:<12} -> {', '.join(sorted(below, key=lambda d: (-level.get(d, -1), d))) or '-'}")
        for key, what in (("wing_cycles", "wing cycle"), ("module_cycles", "module cycle"),
                          ("upward", "imports a wing not below it"), ("unplaced", "wing not in WINGS")):
            for item in r[key]:
                print(f"{what}: {' -> '.join(item) if isinstance(item, list) else item}")
    return 1 if r["wing_cycles"] or r["module_cycles"] or r["upward"] or r["unplaced"] else 0


if __name__ == "__main__":
    sys.exit(main())
