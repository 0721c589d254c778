"""Shared fixtures for the SUMO-side tests (real SUMO, no mocks)."""

from __future__ import annotations

import dataclasses
import importlib.util
import subprocess
from pathlib import Path

import pytest
import torch

from planner.checkpoint import save_planner
from planner.config import PlannerConfig
from planner.model import PlannerNet
from sim.scenario import NETWORK_DIR, from_dict

NETS = Path(__file__).parent / "nets"


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def make_scenario(**over):
    """A scenario on the straight road (ego middle lane at 20 m), with fields overridden."""
    data = {"name": "test", "network": str(NETWORK_DIR / "straight.net.xml"), "route": ["S0", "S1"],
            "target_lane": 1, "ego": {"lane": 1, "pos": 20.0, "v0": 5.0, "h0_deg": 0.0}, "vd": 5.0,
            "objects": [], "time_limit": 5.0, "criterion": {"kind": "follow_lane", "after": 0.5}}
    data.update(over)
    return from_dict(data, name=data["name"])


def build_test_net(name: str, out_dir: Path) -> Path:
    """``tests/sim/nets/<name>.*`` (nodes, edges, connections where there are) built by netconvert, no
    turnarounds, into ``out_dir/<name>.net.xml``."""
    spec = importlib.util.spec_from_file_location("networks_build_tests", NETWORK_DIR / "build.py")
    build = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build)
    path = Path(out_dir) / f"{name}.net.xml"
    cmd = [build.netconvert(), "--node-files", str(NETS / f"{name}.nod.xml"), "--edge-files",
           str(NETS / f"{name}.edg.xml"), "--output-file", str(path), "--no-turnarounds", "true",
           "--no-warnings", "true"]
    if (NETS / f"{name}.con.xml").is_file():
        cmd += ["--connection-files", str(NETS / f"{name}.con.xml")]
    subprocess.run(cmd, check=True, capture_output=True)
    return path


def tiny_checkpoint(path: Path) -> Path:
    """An untrained network of 16 hidden units and a 4-step horizon, saved at ``path`` (seed 0)."""
    cfg = PlannerConfig()
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, hidden=16, obj_embed=8),
                              dynamics=dataclasses.replace(cfg.dynamics, horizon=4))
    torch.manual_seed(0)
    save_planner(PlannerNet(cfg).eval(), path)
    return path
