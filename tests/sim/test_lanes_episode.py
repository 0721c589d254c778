"""rnn+lanes in real SUMO: the lane hypotheses swerve past a stopped car too close to brake for."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from planner.lanes import LanePlanner
from sim import cli_episode
from sim.planners import make_planner


def test_rnn_lanes_passes_a_car_it_cannot_brake_for(tmp_path: Path):
    """around_object's road and car, but the ego comes at 14 m/s (vd 13) with the car 30 m ahead of
    its front bumper (braking at 3 m/s^2 needs 33 m): the shipped model with its lane hypotheses
    passes it, no collision, no off-road, >= 0.5 m box clearance, within 6 s."""
    sc = json.loads((Path(cli_episode.__file__).parent / "scenarios" / "around_object.json").read_text())
    sc.update(name="fast_block", time_limit=6.0, vd=13.0,
              objects=[{"edge": "S0", "lane": 1, "pos": 50.0}],
              criterion={"kind": "avoid_objects", "min_clearance": 0.5, "final_cte": 3.5})
    sc["ego"]["v0"] = 14.0
    scen = tmp_path / "fast_block.json"
    scen.write_text(json.dumps(sc))
    out = tmp_path / "run"
    p = argparse.ArgumentParser()
    cli_episode.register(p.add_subparsers(dest="cmd"))
    args = p.parse_args(["episode", "--scenario", str(scen), "--planner", "rnn+lanes", "--out", str(out)])
    assert args.func(args) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["passed"] and not m["collision"] and not m["offroad"] and m["min_clearance"] >= 0.5, m


def test_rnn_lanes_plans_what_the_lane_planner_plans():
    """The closed loop's rnn+lanes (on the compiled or TorchScript batch-1 plan) chooses as
    planner.lanes.LanePlanner on the eager network: the same lane, the same controls to the
    runtimes' rounding (a few 1e-4 late in the horizon)."""
    from planner.synthetic import generate
    from planner.config import SyntheticConfig

    planner = make_planner("rnn+lanes")
    ref = LanePlanner(planner.net)
    scenes, _ = generate(16, 4, planner.cfg, SyntheticConfig())   # scenes 2 and 15 take the left lane
    lanes = []
    with torch.no_grad():
        for i in range(scenes.batch):
            one = scenes[i]
            u, _, lane = planner.lanes.choose(one)
            u_ref, _, lane_ref = ref.choose(one)
            assert torch.equal(lane, lane_ref) and torch.allclose(u, u_ref, atol=5e-3)
            assert torch.equal(planner.plan(one), u)
            lanes.append(int(lane))
    assert max(lanes) > 0


def test_rnn_look_passes_around_object(tmp_path: Path):
    """The paper's around_object (2 m/s, vd 7, the car 30 m ahead): where rnn brakes and stands 3.8 m
    short (one horizon's optimum), rnn+look passes it with >= 0.5 m box clearance and is back on
    the lane by the end, through the CLI."""
    out = tmp_path / "ao"
    p = argparse.ArgumentParser()
    cli_episode.register(p.add_subparsers(dest="cmd"))
    args = p.parse_args(["episode", "--scenario", "around_object", "--planner", "rnn+look", "--out", str(out)])
    assert args.func(args) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["passed"] and not m["collision"] and m["min_clearance"] >= 0.5, m
    checks = m["criteria"][0]["checks"]
    assert checks["objects_not_passed"]["value"] == 0 and checks["final_cte"]["ok"], checks
