"""End to end through the CLI subcommand (real SUMO, the optimizer planner)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from planner.checkpoint import save_planner
from planner.config import PlannerConfig
from planner.model import PlannerNet
from sim import cli_episode
from sim.record import compute_metrics, load_record


def test_short_scenario_passes_end_to_end(tmp_path: Path):
    ckpt = tmp_path / "net.pt"
    save_planner(PlannerNet(PlannerConfig()).eval(), ckpt)  # any network: the optimizer refines its plan
    sc = json.loads((Path(cli_episode.__file__).parent / "scenarios" / "follow_lane.json").read_text())
    sc.update(time_limit=2.0, criterion={"kind": "follow_lane", "after": 0.5})
    scen = tmp_path / "short.json"
    scen.write_text(json.dumps(sc))
    out = tmp_path / "run"
    p = argparse.ArgumentParser()
    cli_episode.register(p.add_subparsers(dest="cmd"))
    args = p.parse_args(["episode", "--scenario", str(scen), "--planner", "optimizer", "--checkpoint", str(ckpt),
                         "--out", str(out)])
    assert args.func(args) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["passed"] and not m["collision"] and not m["offroad"] and m["reason"] == "time_limit"
    assert m["steps"] == 21 and "plan_ms_p50" not in m  # wall-clock figures: timing.json, timing.csv
    assert json.loads((out / "timing.json").read_text())["plan_ms_p50"] > 0
    for f in ("trajectory.csv", "fcd.xml", "plot.png", "config.json", "vtypes.add.xml", "plans.json", "timing.csv",
              "replay.sumocfg"):
        assert (out / f).stat().st_size > 0
    # metrics are recomputable from the files alone
    rows, meta, _ = load_record(out)
    again = compute_metrics(rows, meta)
    assert again["passed"] == m["passed"] and again["cte_mean"] == m["cte_mean"]
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
