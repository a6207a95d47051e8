"""The one-way layering of ``fearl`` (docs/architecture.md), checked statically.

Imports are read with :mod:`ast` (nothing is imported), so a cycle or a layer
breach fails here before it can bite at run time.  Module-level and
function-level (deferred) imports are told apart: a cycle of module-level
imports is an ``ImportError`` waiting to happen; a cycle closed only by
deferred imports still couples the modules both ways and is flagged too.
"""

from __future__ import annotations

import ast
import collections
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "fearl"

#: Layers, lowest first.  A module may import modules of its own layer or below, never above.
LAYERS: dict[str, int] = {
    # 0: foundations (data types, errors, config, versions, package data)
    "fearl.errors": 0, "fearl.config": 0, "fearl.versions": 0, "fearl.box": 0, "fearl.result": 0,
    "fearl.resources": 0, "fearl.parallel": 0, "fearl.allocator": 0,
    # 1: inputs: the spec language and the networks
    "fearl.spec": 1, "fearl.nn": 1,
    # 2: decision procedures for one query, and the one orchestration loop built on them
    "fearl.solvers": 2, "fearl.pipeline": 2,
    # 3: certification for all z
    "fearl.certify": 3,
    # 4: the run-time shield (reads certificates)
    "fearl.shield": 4,
    # 5: orchestration: verify / VNN-COMP / regression suites, the benchmark harness, the package facade
    "fearl.api": 5, "fearl.vnncomp": 5, "fearl.regress": 5, "fearl.bench": 5, "fearl.report": 5, "fearl": 5,
    # 6: the command lines (on top) and the training side (envs, policies, training)
    "fearl.cli": 6, "fearl.envs": 6, "fearl.train": 6, "fearl.policy": 6, "fearl.evaluation": 6,
}
#: The training side: never imported by the verifier (layers 0-5).
TRAINING_SIDE = ("fearl.envs", "fearl.train", "fearl.policy", "fearl.evaluation")
#: Cycles closed only by function-level imports that are known and owned elsewhere
#: (issue 9 item 3 untangled the spec stages).  Remove an entry when it is fixed: the test says so.
KNOWN_DEFERRED_CYCLES: list[frozenset[str]] = []
#: Private names still imported across packages (none left; keep it that way).
KNOWN_PRIVATE_IMPORTS: set[tuple[str, str, str]] = set()


@dataclass(frozen=True)
class Edge:
    src: str
    dst: str
    name: str  # the imported name ("" for `import x`)
    deferred: bool  # inside a function
    line: int


def _modules() -> dict[str, Path]:
    mods = {}
    for p in PKG.rglob("*.py"):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    return mods


MODULES = _modules()


def _target(name: str) -> str:
    while name not in MODULES and "." in name:
        name = name.rsplit(".", 1)[0]
    return name


def _edges() -> list[Edge]:
    out: list[Edge] = []
    for mod, path in MODULES.items():
        tree = ast.parse(path.read_text(), filename=str(path))

        def visit(node: ast.AST, deferred: bool) -> None:
            for ch in ast.iter_child_nodes(node):
                if isinstance(ch, ast.If) and "TYPE_CHECKING" in ast.unparse(ch.test):
                    continue  # typing only
                d = deferred or isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                if isinstance(ch, ast.Import):
                    for a in ch.names:
                        if a.name == "fearl" or a.name.startswith("fearl."):
                            out.append(Edge(mod, _target(a.name), "", d, ch.lineno))
                elif isinstance(ch, ast.ImportFrom):
                    assert ch.level == 0, f"{path}:{ch.lineno}: relative import (use absolute fearl.* imports)"
                    if ch.module == "fearl" or (ch.module or "").startswith("fearl."):
                        for a in ch.names:
                            full = f"{ch.module}.{a.name}"
                            out.append(Edge(mod, full if full in MODULES else _target(ch.module), a.name, d,
                                            ch.lineno))
                visit(ch, d)

        visit(tree, False)
    return out


EDGES = _edges()


def _cycles(edges) -> list[frozenset[str]]:
    graph = collections.defaultdict(set)
    for e in edges:
        if e.src != e.dst:
            graph[e.src].add(e.dst)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[frozenset[str]] = []

    def strong(v: str) -> None:  # Tarjan
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(frozenset(comp))

    for v in sorted(set(graph) | {e.dst for e in edges}):
        if v not in index:
            strong(v)
    return found


def _layer_key(mod: str) -> str:
    parts = mod.split(".")
    return ".".join(parts[:2])


def _describe(comp, edges) -> str:
    return "; ".join(f"{e.src} -> {e.dst} (line {e.line}{', deferred' if e.deferred else ''})"
                     for e in edges if e.src in comp and e.dst in comp and e.src != e.dst)


def test_graph_is_read():
    # guards the test itself: it sees the imports it must see
    assert any(e.src == "fearl.api" and e.dst == "fearl.solvers.query" for e in EDGES)
    assert any(e.deferred and e.src == "fearl.api" and e.dst == "fearl.nn.ort" for e in EDGES)
    assert len(MODULES) > 50


def test_one_orchestration_loop():
    # verify, run-instance and certify share fearl.pipeline; none keeps its own copy of the loop's parts
    for mod in ("fearl.api", "fearl.vnncomp", "fearl.certify.api"):
        assert any(e.src == mod and e.dst == "fearl.pipeline" and not e.deferred for e in EDGES), mod
    shared = {"check_dims", "check_io", "safe_decide", "reconcile", "load_model", "load_spec",
              "FairDeadline", "ProgressBar", "model_meta", "spec_meta"}
    copies = []
    for mod, path in MODULES.items():
        if mod in ("fearl.pipeline", "fearl.spec", "fearl") or mod.startswith(("fearl.cli", "fearl.train")):
            continue  # fearl.spec.load_spec and the facade are the loaders the pipeline calls
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and node.name.lstrip("_") in shared:
                copies.append(f"{mod}.{node.name}")
    assert not copies, f"copies of fearl.pipeline parts: {copies}"
    # the orchestration modules do not import each other
    assert not [e for e in EDGES if {e.src, e.dst} <= {"fearl.api", "fearl.vnncomp"} and e.src != e.dst]


def test_one_executor():
    # scale-out (issue 12 item 5): the sweep, verify and certify spread their work through fearl.parallel only
    for mod in ("fearl.api", "fearl.vnncomp", "fearl.certify.api"):
        assert any(e.src == mod and e.dst == "fearl.parallel" for e in EDGES), mod
    pools = ("ProcessPoolExecutor", "multiprocessing.Pool", "import ray", "from ray")
    users = sorted({m for m, p in MODULES.items() if _layer_key(m) not in TRAINING_SIDE
                    and any(t in p.read_text() for t in pools)})
    assert users == ["fearl.parallel"], users


def test_one_onnxruntime_helper():
    users = sorted({str(p.relative_to(ROOT)) for m, p in MODULES.items()
                    if _layer_key(m) not in TRAINING_SIDE and "import onnxruntime" in p.read_text()})
    assert users == ["fearl/nn/ort.py"], users


def test_backend_names_only_in_the_registry():
    # a literal list of backend names anywhere else is a copy that drifts (issue 9: five of them)
    import re

    name = r"""["'](?:exact|milp|z3|bounds|eprove|eprove-joint-z|enumerate)["']"""
    pat = re.compile(rf"\(\s*{name}\s*,\s*{name}\s*,\s*{name}")  # three or more names in a row
    hits = [f"{p.relative_to(ROOT)}" for m, p in MODULES.items()
            if m != "fearl.solvers.registry" and pat.search(p.read_text())]
    assert not hits, f"hard-coded backend lists (read fearl.solvers.registry): {hits}"


def test_no_cycle_of_module_level_imports():
    top = [e for e in EDGES if not e.deferred]
    cycles = _cycles(top)
    assert not cycles, "import cycles: " + " | ".join(_describe(c, top) for c in cycles)


def test_no_new_cycle_through_function_level_imports():
    cycles = _cycles(EDGES)
    new = [c for c in cycles if c not in KNOWN_DEFERRED_CYCLES]
    assert not new, "cycles closed by deferred imports: " + " | ".join(_describe(c, EDGES) for c in new)
    fixed = [sorted(c) for c in KNOWN_DEFERRED_CYCLES if c not in cycles]
    assert not fixed, f"fixed, remove from KNOWN_DEFERRED_CYCLES: {fixed}"


def test_cycle_detector_finds_cycles():
    fake = [Edge("a", "b", "", True, 1), Edge("b", "c", "", False, 1), Edge("c", "a", "", False, 1),
            Edge("c", "d", "", False, 1)]
    assert _cycles(fake) == [frozenset({"a", "b", "c"})]


def test_every_module_has_a_layer():
    missing = sorted({_layer_key(m) for m in MODULES} - set(LAYERS))
    assert not missing, f"assign a layer in LAYERS (and docs/architecture.md) to: {missing}"


def test_imports_flow_one_way():
    bad = []
    for e in EDGES:
        a, b = LAYERS[_layer_key(e.src)], LAYERS[_layer_key(e.dst)]
        if b > a:
            bad.append(f"{e.src}:{e.line} imports {e.dst} (layer {a} -> {b})")
    assert not bad, "imports against the layering:\n" + "\n".join(bad)


def test_the_verifier_never_imports_the_training_side():
    bad = [f"{e.src}:{e.line} imports {e.dst}" for e in EDGES
           if _layer_key(e.dst) in TRAINING_SIDE and _layer_key(e.src) not in TRAINING_SIDE + ("fearl.cli",)]
    assert not bad, bad
    # and the environments do not pull in training
    assert not [e for e in EDGES if e.src.startswith("fearl.envs") and _layer_key(e.dst) in ("fearl.train",
                                                                                              "fearl.policy")]


def _package(mod: str) -> str:
    return _layer_key(mod)


def test_no_private_names_across_packages():
    found = {(e.src, e.dst, e.name) for e in EDGES
             if e.name.startswith("_") and not e.name.startswith("__") and _package(e.src) != _package(e.dst)}
    new = sorted(found - KNOWN_PRIVATE_IMPORTS)
    assert not new, f"private names imported across packages (make them public): {new}"
    fixed = sorted(KNOWN_PRIVATE_IMPORTS - found)
    assert not fixed, f"fixed, remove from KNOWN_PRIVATE_IMPORTS: {fixed}"


@pytest.mark.parametrize("init", sorted(PKG.rglob("__init__.py")), ids=lambda p: str(p.parent.relative_to(ROOT)))
def test_every_package_declares_all(init):
    tree = ast.parse(init.read_text())
    names = None
    defined = set()
    for node in tree.body:
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                if isinstance(t, ast.Name):
                    defined.add(t.id)
                    if t.id == "__all__":
                        names = ast.literal_eval(node.value)
        elif isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            defined.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            defined |= {(a.asname or a.name).split(".")[0] for a in node.names}
    assert names is not None, f"{init}: no __all__"
    submodules = {p.stem for p in init.parent.glob("*.py")} | {p.name for p in init.parent.iterdir() if p.is_dir()}
    unknown = [n for n in names if n not in defined and n not in submodules]
    assert not unknown, f"{init}: __all__ names what is not there: {unknown}"


def test_presentation_is_out_of_the_data_types():
    # rich tables and exit codes live in fearl.report; the data types keep to_json
    data_types = {"fearl.result": ("Status", "Result"), "fearl.api": ("VerificationReport", "PropertyReport"),
                  "fearl.certify.certificate": ("Certificate", "PropertyCertificate"),
                  "fearl.regress": ("SuiteResult", "CheckResult")}
    found = []
    for mod, classes in data_types.items():
        tree = ast.parse(MODULES[mod].read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and node.name in classes:
                for item in node.body:
                    if isinstance(item, ast.FunctionDef) and item.name in ("render_table", "exit_code"):
                        found.append(f"{mod}.{node.name}.{item.name}")
        if "import rich" in MODULES[mod].read_text() or "from rich" in MODULES[mod].read_text():
            found.append(f"{mod} imports rich")
    assert not found, found
