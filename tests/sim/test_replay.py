"""replay.sumocfg in real SUMO: ``sumo -c <episode>/replay.sumocfg --fcd-output`` (run from another folder)
shows the ego where trajectory.csv has it and every frozen vehicle where the episode's fcd.xml has it."""

from __future__ import annotations

import json
import math
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from planner.config import PlannerConfig
from sim.backend import EGO, to_sumo_pose
from sim.cli_episode import run_one
from sim.loop import run_episode
from sim.planners import make_planner
from sim.record import read_csv, save_episode
from sim.replay import REPLAY_FILE, REPLAY_TOLERANCE, fcd_poses, replay_config
from sim.scenario import ObjectSpec, load_scenario
from sim.sumo import binary, sumo_home


def _replay(episode: Path, cwd: Path) -> Path:
    """Run the episode's replay.sumocfg headless from ``cwd``; its own FCD output."""
    out = cwd / "replayed.fcd.xml"
    sumo_home()  # SUMO_HOME set for the subprocess (its XML validation)
    res = subprocess.run([binary("sumo"), "-c", str(episode / REPLAY_FILE), "--fcd-output", str(out)], cwd=cwd,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return out


def _vehicles(fcd: Path) -> dict[float, dict[str, tuple[float, float]]]:
    steps = {}
    for ts in ET.parse(fcd).getroot().iter("timestep"):
        steps[round(float(ts.get("time")), 6)] = {v.get("id"): (float(v.get("x")), float(v.get("y")))
                                                  for v in ts.iter("vehicle")}
    return steps


def _check_replay(episode: Path, cwd: Path) -> int:
    """The replay's ego against trajectory.csv (front bumper within REPLAY_TOLERANCE, angle within 0.02 deg
    at every recorded step), every vehicle against the episode's fcd.xml; returns the steps compared."""
    meta = json.loads((episode / "config.json").read_text())
    rows = read_csv(episode / "trajectory.csv")
    replayed = _replay(episode, cwd)
    ego = fcd_poses(replayed, EGO)
    front = PlannerConfig().vehicle.front_offset
    assert meta["vehicle"]["length"] - meta["vehicle"]["rear_overhang"] == pytest.approx(front)
    # the FCD labels a SUMO step by its start, the insertion step 0: row k is SUMO's step from
    # sumo_start_time + t where we place the ego, but where SUMO's driver drives the first row is the state
    # its insertion step left (sim.backend.SumoBackend._let_sumo_drive), at FCD time t
    start = 0.0 if meta.get("planner") == "sumo" else meta["sumo_start_time"]
    for t, x, y, yaw in zip(rows["t"], rows["x"], rows["y"], rows["yaw"]):
        xr, yr, ang = ego[round(start + t, 6)]
        xf, yf, ang_rec = to_sumo_pose(x, y, yaw, front)
        assert math.hypot(xr - xf, yr - yf) <= REPLAY_TOLERANCE, (t, (xr, yr), (xf, yf))
        assert abs((ang - ang_rec + 180.0) % 360.0 - 180.0) <= 0.02, (t, ang, ang_rec)
    recorded, again = _vehicles(episode / "fcd.xml"), _vehicles(replayed)
    assert set(recorded) <= set(again)
    for time, vehicles in recorded.items():
        assert set(again[time]) == set(vehicles), time
        for vid, (x, y) in vehicles.items():
            assert math.hypot(again[time][vid][0] - x, again[time][vid][1] - y) <= REPLAY_TOLERANCE, (time, vid)
    return len(rows["t"])


def test_replay_of_a_scripted_episode_reverses_steers_and_changes_lanes(tmp_path):
    """On the curved road: reverse, then forward steering across a lane (a lane change in SUMO); frozen cars on
    the curve, three of them queued 0.5 m apart as warm-up traffic stands (which SUMO's insertion checks would
    hold back for the replay's first step)."""
    sc = replace(load_scenario("lane_change_left_to_right"), v0=0.0, time_limit=8.0,
                 objects=tuple(ObjectSpec("C1", 2, pos) for pos in (40.0, 45.5, 51.0)))
    episode, elsewhere = tmp_path / "episode", tmp_path / "elsewhere"
    episode.mkdir()
    elsewhere.mkdir()

    def controller(obs, k):
        return (-0.5, 0.0) if k < 15 else (0.6, -0.25 if k < 40 else 0.1)

    rec = run_episode(sc, None, controller=controller, fcd_file=episode / "fcd.xml")
    save_episode(rec, episode, plot=False)
    cols = rec.columns()
    assert cols["reversed"].any() and len(set(cols["lane"])) >= 2  # the replay shows both
    assert _check_replay(episode, elsewhere) == len(rec.rows) >= 50


def test_replay_of_sumo_driving_at_a_red_light(tmp_path):
    """SUMO's own driver on the junction network (through the CLI's run_one): stops at the red light."""
    out = tmp_path / "run"
    run_one("red_light_stop", make_planner("sumo"), out, plot=False, planner_name="sumo")
    cfg = (out / REPLAY_FILE).read_text()
    assert "device.fcd-replay.files" in cfg and 'value="fcd.xml"' in cfg and 'value="vtypes.add.xml"' in cfg
    assert _check_replay(out, tmp_path) > 50


def test_no_replay_without_fcd(tmp_path):
    sc = load_scenario("follow_lane")
    rec = run_episode(sc, None, controller=lambda obs, k: (0.0, 0.0), max_steps=3)
    save_episode(rec, tmp_path, plot=False)
    assert not (tmp_path / REPLAY_FILE).exists()


def test_replay_config_names_the_network_and_the_time_span():
    meta = {"scenario": {"name": "x", "network": "networks/straight.net.xml"}, "step_length": 0.1,
            "sumo_start_time": 0.1, "steps": 161}
    root = ET.fromstring(replay_config(meta))
    values = {el.tag: el.get("value") for el in root.iter() if el.get("value") is not None}
    assert Path(values["net-file"]).is_absolute() and values["net-file"].endswith("straight.net.xml")
    # the last row is step 160 at t = 16.0, SUMO's step from 16.1; one more advance could follow
    assert values["begin"] == "0" and float(values["end"]) == pytest.approx(16.3)
    assert values["step-length"] == "0.1" and values["time-to-teleport"] == "-1"
    assert np.isclose(float(values["end"]), 0.1 + 162 * 0.1)
