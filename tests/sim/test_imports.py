"""Importing the sim package never imports SUMO or matplotlib (they load lazily when used)."""

from __future__ import annotations

import subprocess
import sys


def test_no_sumo_or_matplotlib_at_import_time():
    code = ("import sys, sim, sim.cli_episode, sim.loop, sim.record, sim.scenario, sim.network, sim.observe, "
            "sim.criteria, sim.bench_cosim, sim.sumo, sim.plot\n"
            "bad = [m for m in ('libsumo', 'traci', 'sumolib', 'matplotlib') if m in sys.modules]\n"
            "assert not bad, bad\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_planner_pulls_in_no_simulator_and_no_plotting():
    code = ("import sys, planner, planner.model, planner.modes, planner.lattice, planner.protocol, planner.train, "
            "planner.optimize, planner.openloop, planner.compiled, planner.synthetic\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('sim', 'libsumo', 'traci', 'sumolib', 'matplotlib')]\n"
            "assert not bad, bad\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
