"""The package's import graph has no cycles.

A short AST scan over ``tsfnn/``: every ``import`` and ``from ... import`` of a tsfnn module, at module level or inside
a function, is an edge; only imports under ``if TYPE_CHECKING:`` are left out (they never run). Imports by string
(``importlib.import_module``) are not seen: the controller registry loads its modules that way, one direction only.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "tsfnn"

# Cycles known at the time of writing, each owned by another change in flight; remove an entry when it is gone.
# The test fails on any other cycle, and on a listed one that no longer exists (so the list cannot go stale).
KNOWN_CYCLES: set[frozenset[str]] = set()


def _modules() -> dict[str, tuple[Path, bool]]:
    mods = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts = parts[:-1]
        mods[".".join(parts)] = (path, is_package)
    return mods


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return skip


def import_graph() -> dict[str, set[str]]:
    mods = _modules()
    graph = {}
    for name, (path, is_package) in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        skip = _type_checking_nodes(tree)
        targets = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                targets.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                for alias in node.names:  # ``from . import sim`` imports the module tsfnn.sim
                    sub = f"{module}.{alias.name}"
                    targets.add(sub if sub in mods else module)
        graph[name] = {t for t in targets if t in mods and t != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(frozenset(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_sees_a_cycle_through_a_function_level_import():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [frozenset({"a", "b", "c"})]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_scan_sees_relative_and_function_level_imports():
    graph = import_graph()
    assert "tsfnn.configtools" in graph["tsfnn.config"]  # from .configtools import ... (module level)
    assert "tsfnn.road" in graph["tsfnn.config"]  # from .road import RoadConfig (inside a function)
    assert "tsfnn.configtools" in graph["tsfnn.controllers.lqr"]  # from ..configtools import require


def test_no_import_cycles():
    found = set(cycles(import_graph()))
    assert found - KNOWN_CYCLES == set(), f"import cycles: {[sorted(c) for c in found - KNOWN_CYCLES]}"
    assert KNOWN_CYCLES - found == set(), f"listed cycles now gone, remove them: {KNOWN_CYCLES - found}"


def test_configtools_imports_nothing_from_tsfnn():
    assert import_graph()["tsfnn.configtools"] == set()


def test_a_run_imports_only_what_it_needs():
    """A passive run without recording or figures imports no rerun, matplotlib, scipy.signal or T-S FNN module."""
    import subprocess
    import sys

    code = (
        "import sys, tempfile\n"
        "from tsfnn.cli import main\n"
        "out = tempfile.mkdtemp() + '/run'\n"
        "args = ['run', sys.argv[1], '--out', out, '--set', 'sim.duration=0.05', '--set', 'controller.type=passive',"
        " '--no-record', '--no-figures', '--quiet']\n"
        "assert main(args) == 0\n"
        "print(' '.join(sorted(sys.modules)))\n"
    )
    paper = PACKAGE.parent / "experiments" / "paper.toml"
    out = subprocess.run([sys.executable, "-c", code, str(paper)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    loaded = set(out.stdout.split())
    assert "tsfnn.sim" in loaded and "tsfnn.metrics" in loaded  # the run did run
    for name in (
        "rerun",
        "matplotlib",
        "scipy.signal",
        "pandas",
        "tsfnn.controllers.fuzzy_neural.controller",
        "tsfnn.recording",
    ):
        assert name not in loaded, name


def test_a_batch_process_imports_no_pandas(tmp_path):
    """The batch's own process (sweep, pool, results.parquet) imports no pandas: its columns are built from buffers
    (tsfnn.tablemeta.column), since ``pa.array`` imports pandas wherever it is installed."""
    import subprocess
    import sys

    paper = PACKAGE.parent / "experiments" / "paper.toml"
    sweep = tmp_path / "s.toml"
    sweep.write_text(
        f'base = "{paper.as_posix()}"\n[set]\n"sim.duration" = 0.02\n"controller.type" = "skyhook"\n'
        '[grid]\n"controller.c_sky" = [1000.0, 2000.0]\n'
    )
    code = (
        "import sys\nfrom tsfnn.cli import main\n"
        "assert main(['batch', sys.argv[1], '--out', sys.argv[2], '--workers', '1', '--quiet']) == 0\n"
        "print(' '.join(sorted(sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(sweep), str(tmp_path / "b")], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    loaded = set(out.stdout.split())
    assert "tsfnn.batch.results" in loaded and (tmp_path / "b" / "results.parquet").is_file()
    assert "pandas" not in loaded
