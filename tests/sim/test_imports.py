"""Importing the packages never imports SUMO or matplotlib (they load lazily when used), planner/ never sim/,
and no two modules import each other, not even through imports inside functions."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _imports_none_of(modules: str, forbidden: tuple[str, ...]) -> None:
    code = (f"import sys, {modules}\n"
            f"bad = [m for m in sys.modules if m.split('.')[0] in {forbidden!r}]\n"
            "assert not bad, bad\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_no_sumo_or_matplotlib_at_import_time():
    _imports_none_of("sim, sim.cli_episode, sim.loop, sim.record, sim.scenario, sim.network, sim.observe, "
                     "sim.criteria, sim.bench_cosim, sim.sumo, sim.plot", ("libsumo", "traci", "sumolib", "matplotlib"))


def test_planner_pulls_in_no_simulator_and_no_plotting():
    _imports_none_of("planner, planner.model, planner.modes, planner.lattice, planner.protocol, planner.train, "
                     "planner.optimize, planner.openloop, planner.runtime.compiled, planner.synthetic",
                     ("sim", "libsumo", "traci", "sumolib", "matplotlib"))


def _project_imports() -> dict[str, set[str]]:
    """Module -> the project modules it imports anywhere in its body (typing-only imports left out)."""
    files = {".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"): p
             for pkg in ("planner", "sim") for p in (ROOT / pkg).rglob("*.py")}
    edges: dict[str, set[str]] = {}
    for mod, path in files.items():
        tree = ast.parse(path.read_text())
        typing_only = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                       and getattr(node.test, "id", None) == "TYPE_CHECKING" for n in ast.walk(node)}
        out = set()
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            if isinstance(node, ast.ImportFrom) and node.module:
                out |= {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in files else node.module
                        for a in node.names}
            elif isinstance(node, ast.Import):
                out |= {a.name for a in node.names}
        edges[mod] = {m for m in out if m in files and m != mod}
    return edges


def test_no_import_cycle():
    edges = _project_imports()
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(mod: str, path: list[str]) -> None:
        state[mod] = 1
        for dep in sorted(edges[mod]):
            assert state.get(dep) != 1, "import cycle: " + " -> ".join(path[path.index(dep):] + [dep])
            if dep not in state:
                visit(dep, path + [dep])
        state[mod] = 2

    for mod in sorted(edges):
        if mod not in state:
            visit(mod, [mod])
    assert {"planner.model", "sim.evaluate", "sim.report"} <= set(edges)


def test_nothing_in_planner_outside_its_runtime_package_imports_the_runtime():
    """The runtime (AOT, TorchScript, ONNX) compiles the model and the policies; they never import it back."""
    edges = _project_imports()

    def reach(mod: str, seen: set[str]) -> set[str]:
        for dep in edges.get(mod, ()):
            if dep not in seen:
                seen.add(dep)
                reach(dep, seen)
        return seen

    core = [m for m in edges if m.startswith("planner") and not m.startswith("planner.runtime")]
    assert {"planner.model", "planner.modes", "planner.lattice", "planner.train"} <= set(core)
    for mod in core:
        assert not {d for d in reach(mod, set()) if d.startswith("planner.runtime")}, mod
    assert "planner.runtime.compiled" in reach("sim.planners", set())
