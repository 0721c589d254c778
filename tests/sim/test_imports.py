"""Importing the packages never imports SUMO or matplotlib (they load lazily when used), and planner/ never sim/."""

from __future__ import annotations

import subprocess
import sys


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
                     "planner.optimize, planner.openloop, planner.compiled, planner.synthetic",
                     ("sim", "libsumo", "traci", "sumolib", "matplotlib"))
