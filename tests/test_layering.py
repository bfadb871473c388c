"""The dependency rules of docs/architecture.md, checked on the source: every import of every module
of ours (module level, inside functions, under ``if TYPE_CHECKING:``) read from its AST.

- layering, lowest first: controllers < reference < vehicle_io < sim < latctl; dbc (the CAN contract)
  imports nothing of ours; tools/ are scripts that nothing imports;
- ``latctl drive`` (latctl/commands/drive.py and what it imports) and the log tools (latctl/logtools,
  their tools/*.py wrappers) load no sim module, not even in a function (the demo's compositions of
  the stack with the simulator are latctl/demo_runs.py, outside the drive path);
- no import cycles between modules, function-level imports included: a cycle that "works" because
  one side imports lazily is still two modules that cannot be understood one without the other.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("controllers", "reference", "dbc", "vehicle_io", "sim", "latctl", "tools")

ALLOWED: dict[str, set[str]] = {
    "controllers": set(),
    "reference": {"controllers"},
    "dbc": set(),
    "vehicle_io": {"controllers", "reference", "dbc"},
    "sim": {"controllers", "reference", "dbc", "vehicle_io"},
    "latctl": {"controllers", "reference", "dbc", "vehicle_io", "sim"},
    "tools": {"controllers", "reference", "dbc", "vehicle_io", "sim", "latctl"},
}
"""Top-level packages each package may import besides itself (tools: not even itself)."""

LOG_TOOL_SCRIPTS = ("decode_can", "log_metrics", "mcap_info", "mcap_to_candump", "mcap_to_csv", "plot_drive",
                    "recover")
"""tools/*.py wrappers of latctl.logtools (the others in tools/ are simulation benchmarks)."""


@dataclass(frozen=True)
class Edge:
    src: str
    dst: str
    line: int
    function: str | None
    """The enclosing top-level function or method's name, None at module level."""
    typing_only: bool
    """Under ``if TYPE_CHECKING:``: never executed."""


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out[_module_name(path)] = path
    return out


MODULES = _modules()


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _resolve(name: str, src: str) -> str | None:
    """The module of ours that ``name`` denotes (the longest prefix that is one), or None if not ours."""
    if name.split(".")[0] not in PACKAGES:
        return None
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        cand = ".".join(parts[:k])
        if cand in MODULES:
            return cand
    raise AssertionError(f"{src} imports {name}, which is not a module of the tree")


def _edges_of(mod: str, path: Path) -> list[Edge]:
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    edges: list[Edge] = []

    def visit(node: ast.AST, function: str | None, typing_only: bool) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.body:
                visit(child, function, True)
            for child in node.orelse:
                visit(child, function, typing_only)
            return
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and function is None:
            function = node.name
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the module's package
                pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
                pkg = pkg[: len(pkg) - (node.level - 1)]
                base = ".".join(pkg + ([base] if base else []))
            # `from pkg import mod` imports the module pkg.mod, `from mod import name` the module mod
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        for name in names:
            dst = _resolve(name, mod)
            if dst is not None and dst != mod:
                edges.append(Edge(mod, dst, node.lineno, function, typing_only))
        for child in ast.iter_child_nodes(node):
            visit(child, function, typing_only)

    visit(tree, None, False)
    return edges


EDGES = [e for mod, path in MODULES.items() for e in _edges_of(mod, path)]


def _top(mod: str) -> str:
    return mod.split(".")[0]


def test_the_scan_sees_imports_at_every_level():
    """The scanner finds an import of each kind that is known to be there, so an empty or partial
    scan cannot pass the rules below: module level, function level, and typing only."""
    def has(src: str, dst: str, **kw) -> bool:
        return any(e.src == src and e.dst == dst and all(getattr(e, k) == v for k, v in kw.items()) for e in EDGES)

    assert has("sim.closed_loop", "controllers.lateral_step", function=None, typing_only=False)
    assert has("sim.bench", "sim.figures", function="write_outputs")
    assert has("latctl.commands.demo", "latctl.demo_runs", function="run", typing_only=False)
    assert has("latctl.stack", "vehicle_io.foxglove_live", function=None, typing_only=True)
    assert len(MODULES) > 80 and len(EDGES) > 300


def test_layering():
    bad = [f"{e.src}:{e.line} imports {e.dst}" for e in EDGES
           if _top(e.dst) != _top(e.src) or _top(e.src) == "tools"
           if _top(e.dst) not in ALLOWED[_top(e.src)]]
    assert not bad, "imports against the layering (docs/architecture.md):\n" + "\n".join(bad)


def _closure(roots: set[str]) -> dict[str, list[str]]:
    """Modules reached from ``roots`` by executed imports (typing-only ones skipped), each with the
    chain that reaches it."""
    chain = {r: [r] for r in roots}
    todo = sorted(roots)
    while todo:
        src = todo.pop()
        for e in EDGES:
            if e.src != src or e.typing_only or e.dst in chain:
                continue
            chain[e.dst] = chain[src] + [f"{e.dst} (line {e.line})"]
            todo.append(e.dst)
    return chain


DRIVE_ROOTS = {"latctl.commands.drive", "latctl.stack"} | {m for m in MODULES if m.startswith("latctl.logtools")} \
    | {f"tools.{t}" for t in LOG_TOOL_SCRIPTS}


def test_drive_and_log_tools_import_no_sim_module():
    chain = _closure(DRIVE_ROOTS)
    sim = {m: c for m, c in chain.items() if _top(m) == "sim"}
    assert not sim, "\n".join(" -> ".join(c) for c in sim.values())
    assert "vehicle_io.loop" in chain and "latctl.logtools.mcap_info" in chain  # the closure does follow imports


def test_drive_modules_load_no_sim_module_when_imported():
    """The same for the interpreter (an independent check: it also sees importlib and __init__ imports):
    importing the drive command and every log tool leaves no sim module in sys.modules."""
    mods = sorted(DRIVE_ROOTS - {f"tools.{t}" for t in LOG_TOOL_SCRIPTS})
    code = ("import sys\n" + "".join(f"import {m}\n" for m in mods)
            + "print(sorted(m for m in sys.modules if m == 'sim' or m.startswith('sim.')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert out.stdout.strip() == "[]", out.stdout


def _cycles(edges: list[Edge]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for e in edges:
        graph[e.src].add(e.dst)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_cycle_finder_finds_a_cycle():
    """The finder itself, on a made-up graph: a -> b -> c -> a is one cycle, d -> a is none."""
    mods = ("controllers.geometry", "controllers.observe", "controllers.lqr", "controllers.pid")
    made_up = [Edge(a, b, 1, None, False) for a, b in zip(mods[:3], mods[1:3] + mods[:1], strict=True)]
    made_up.append(Edge(mods[3], mods[0], 1, None, False))
    assert _cycles(made_up) == [sorted(mods[:3])]


@pytest.mark.parametrize("typing_too", [False, True], ids=["executed", "with typing-only"])
def test_no_import_cycles(typing_too):
    edges = [e for e in EDGES if typing_too or not e.typing_only]
    found = _cycles(edges)
    detail = ["{" + ", ".join(c) + "}: " + "; ".join(f"{e.src}:{e.line} -> {e.dst}" for e in edges
                                                    if e.src in c and e.dst in c) for c in found]
    assert not found, "import cycles:\n" + "\n".join(detail)
