"""``rnnplan wheel-nets`` on two of the wheel's smallest networks: the table has zero crashes, and a network
without passenger lanes is a recorded reason (its scenes and its episode), not a crash."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from sim.wheel_nets import label, sumo_package_dir, wheel_networks

SMALL = "sumolib-scenario-scenarios-RealWorld-RiLSA_example2-net"  # 10 kB, a signalised crossing
NO_CARS = "game-rail-net"                                         # 50 kB, rails only


def test_finds_the_wheel_networks():
    root = sumo_package_dir()
    labels = [label(p, root) for p in wheel_networks(root)]
    assert SMALL in labels and NO_CARS in labels and "game-fkk_in-ingolstadt" in labels  # a .net.xml.gz too
    assert len(set(labels)) == len(labels)


def test_wheel_nets_two_small_networks(tmp_path: Path):
    out = tmp_path / "wn"
    proc = subprocess.run([sys.executable, "-m", "sim.cli", "wheel-nets", "--scenes", "5", "--episodes", "1",
                           "--planner", "lattice", "--workers", "1", "--time-limit", "1", "--only", SMALL,
                           "--only", NO_CARS, "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    doc = json.loads((out / "wheel_nets.json").read_text())
    rows = {r["network"]: r for r in doc["networks"]}
    assert doc["status"] == "done" and set(rows) == {SMALL, NO_CARS}
    assert doc["totals"]["crashes"] == 0 and doc["totals"]["nonfinite"] == 0
    assert rows[SMALL]["scenes"] == 5 and rows[SMALL]["episodes"] == 1 and rows[SMALL]["crashes"] == 0
    assert rows[SMALL]["passed"] + rows[SMALL]["failed"] == 1
    rail = rows[NO_CARS]
    assert rail["scenes"] == 0 and rail["episodes"] == 1 and rail["failed"] == 1 and rail["crashes"] == 0
    assert any("no lanes that allow passenger" in k for k in rail["reasons"]), rail["reasons"]
    table = (out / "wheel_nets.md").read_text()
    assert table in proc.stdout
    total = [line for line in table.splitlines() if line.startswith("| **all 2**")][0]
    assert total.split("|")[8].strip() == "0"  # the crashes column
    assert (out / "scenes" / f"{SMALL}.pt").is_file()
    # the output policy: a second run into the same folder is refused, --overwrite replaces its own output
    again = subprocess.run([sys.executable, "-m", "sim.cli", "wheel-nets", "--only", SMALL, "--out", str(out)],
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and again.stderr.startswith("error: ") and "Traceback" not in again.stderr
