"""The import structure of pyclog: no import cycle, and no import from a lower layer to a higher one.

The layers, lowest first (a module may import from its own layer and the layers below):

    core        pyclog/core/: the engine: the scene, materials, walls, features, the OpenCL device and
                program, the NumPy reference, precision checks, the impact harness (one or two bodies
                on a backend), the model identity; with pyclog/errors.py and pyclog/datafiles.py
    hopper      pyclog/hopper/: the hopper experiment: the TOML schema, geometry and fill, the
                protocol, checkpoints of a batch, presets, clog criteria, arches, estimates,
                snapshots, and the progress line of a run
    results     pyclog/results/: what runs leave: the store (its record schema, the legacy reader,
                the model check), campaigns, executors
    above       what reads results or drives the rest: analysis, validation, tradeoff, clogstudy,
                bench and the command line

A module is named by its path under pyclog/ without ".py"; a package's modules take the layer of its
folder (every module of pyclog/core/ is "core", of pyclog/analysis/ "analysis"). Imports inside functions count (they run);
imports under ``if TYPE_CHECKING:`` (annotations only) never run and do not count.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "pyclog"

LAYERS: dict[str, tuple[str, ...]] = {  # the folders of pyclog/ (and the few modules at its top)
    "core": ("__init__", "errors", "datafiles", "core"),
    "hopper": ("hopper",),
    "results": ("results",),
    "above": ("analysis", "validation", "validate", "tradeoff", "clogstudy", "bench", "bed_runs", "cli", "cli_checks",
              "cli_run", "cli_campaign", "__main__"),
}
ORDER = tuple(LAYERS)


def layer_of(module: str) -> str | None:
    """The layer of a module ("engine", "analysis.report", ...), None when the table lacks it."""
    top = module.split(".")[0]
    for layer, names in LAYERS.items():
        if module in names or top in names:
            return layer
    return None


def module_names(root: Path = PACKAGE) -> dict[str, Path]:
    """{"engine": .../engine.py, "analysis": .../analysis/__init__.py, "analysis.report": ...}."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__" and len(parts) > 1:
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _type_checking_only(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST):
    """Every Import / ImportFrom node that can run (anywhere, functions included; not TYPE_CHECKING blocks)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _type_checking_only(node):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        stack.extend(ast.iter_child_nodes(node))


@cache
def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    """{module: the pyclog modules it imports}, from the source (nothing is imported); callers must not
    change the result (it is cached: both checks read the same graph)."""
    modules = module_names(root)
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        here = name.split(".") if is_pkg else name.split(".")[:-1]  # the package the module sits in
        if name == "__init__":
            here = []
        for node in _imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name.split(".", 1)[1] for a in node.names if a.name.startswith("pyclog.")]
            else:
                if node.level:
                    base = here[: len(here) - (node.level - 1)] if node.level > 1 else list(here)
                elif node.module and (node.module == "pyclog" or node.module.startswith("pyclog.")):
                    base = []
                    node = ast.ImportFrom(module=node.module.partition(".")[2] or None, names=node.names, level=1)
                else:
                    continue
                mod = ".".join(base + (node.module.split(".") if node.module else []))
                targets = []
                for a in node.names:  # "from . import engine" names a module; "from .x import y" may too
                    sub = f"{mod}.{a.name}" if mod else a.name
                    targets.append(sub if sub in modules else mod)
            for t in targets:
                if t and t != name and t in modules:
                    graph[name].add(t)
                elif t == "" and name != "__init__":
                    graph[name].add("__init__")
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index, low, on, stack, out = {}, {}, set(), [], []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for a, targets in sorted(graph.items()):
        for b in sorted(targets):
            la, lb = layer_of(a), layer_of(b)
            if la and lb and ORDER.index(lb) > ORDER.index(la):
                bad.append(f"{a} ({la}) imports {b} ({lb})")
    return bad


def test_every_module_has_a_layer():
    missing = [m for m in module_names() if layer_of(m) is None]
    assert not missing, f"add these modules to LAYERS in tests/test_imports.py: {missing}"


def test_no_import_cycle():
    cycles = find_cycles(import_graph())
    assert not cycles, f"import cycles among pyclog modules: {cycles}"


def test_imports_only_go_down_the_layers():
    bad = upward_imports(import_graph())
    assert not bad, "imports from a lower layer to a higher one:\n" + "\n".join(bad)


# ---- the checker itself, on small packages written for the purpose ---------------------------------
def _package(tmp_path, files: dict[str, str]) -> Path:
    root = tmp_path / "pyclog"
    for name, text in files.items():
        p = root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root


def test_checker_finds_a_cycle_through_a_function_level_import(tmp_path):
    root = _package(tmp_path, {"__init__.py": "", "config.py": "def f():\n    from .hopper import g\n",
                               "hopper.py": "from .config import f\n", "engine.py": "from . import errors\n",
                               "errors.py": ""})
    g = import_graph(root)
    assert g["config"] == {"hopper"} and g["hopper"] == {"config"} and g["engine"] == {"errors"}
    assert find_cycles(g) == [["config", "hopper"]]


def test_checker_ignores_type_checking_imports_and_sees_subpackages(tmp_path):
    root = _package(tmp_path, {"__init__.py": "", "hopper.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                               "    from .config import C\n", "config.py": "from .hopper import x\n",
                               "analysis/__init__.py": "", "analysis/report.py": "from ..store import s\nfrom . import fits\n",
                               "analysis/fits.py": "import pyclog.engine\n", "store.py": "", "engine.py": ""})
    g = import_graph(root)
    assert g["hopper"] == set() and g["config"] == {"hopper"}
    assert g["analysis.report"] == {"store", "analysis.fits"} and g["analysis.fits"] == {"engine"}
    assert find_cycles(g) == []


@pytest.mark.parametrize("src, dst, upward", [("core.engine", "results.store", True), ("results.store", "core.engine", False),
                                              ("hopper.protocol", "cli", True), ("analysis.report", "hopper.config", False),
                                              ("errors", "hopper.config", True), ("core.walls", "errors", False)])
def test_checker_flags_upward_imports(tmp_path, src, dst, upward):
    assert bool(upward_imports({src: {dst}, dst: set()})) is upward
