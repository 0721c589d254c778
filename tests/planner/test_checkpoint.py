"""Tier 2: checkpoints: round trip, corrupt and mismatched files, the shipped model."""

import dataclasses

import pytest
import torch

from planner.checkpoint import DEFAULT_CHECKPOINT, CheckpointError, load_planner, save_planner
from planner.config import PlannerConfig, SyntheticConfig
from planner.model import PlannerNet
from planner.openloop import evaluate
from planner.synthetic import generate


def small_cfg(feedback=False):
    cfg = PlannerConfig()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, hidden=16, poly_embed=16, obj_embed=8,
                                                              feedback=feedback))


@pytest.mark.parametrize("feedback", [False, True])
def test_round_trip(tmp_path, feedback):
    net = PlannerNet(small_cfg(feedback))
    save_planner(net, tmp_path / "m.pt")
    back = load_planner(tmp_path / "m.pt")
    s, _ = generate(3, 1, net.cfg, SyntheticConfig())
    assert torch.equal(back.plan(s), net.plan(s)) and back.cfg == net.cfg


def test_corrupt_and_mismatched(tmp_path):
    net = PlannerNet(small_cfg())
    p = tmp_path / "m.pt"
    save_planner(net, p)
    p.write_bytes(p.read_bytes()[:200])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_planner(p)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_planner(tmp_path / "nope.pt")
    torch.save({"something": 1}, p)
    with pytest.raises(CheckpointError, match="not an rnnplan planner checkpoint"):
        load_planner(p)
    # weights of one architecture under the config of another
    payload = torch.load(DEFAULT_CHECKPOINT, weights_only=True) if DEFAULT_CHECKPOINT.exists() else None
    save_planner(net, p)
    bad = torch.load(p, weights_only=True)
    bad["planner_config"]["model"]["hidden"] = 32
    torch.save(bad, p)
    with pytest.raises(CheckpointError, match="weights do not match"):
        load_planner(p)
    bad["planner_config"]["model"]["rnn"] = "transformer"
    torch.save(bad, p)
    with pytest.raises(CheckpointError, match="bad planner config"):
        load_planner(p)
    assert payload is None or "state_dict" in payload


def test_shipped_model_meets_relaxed_figures():
    """The committed model on a small fresh sample (full figures: ``rnnplan openloop --count 1000``)."""
    net = load_planner()
    r = evaluate(net, count=60, seed=31337, ref_iterations=80)
    assert r["cost_ratio_median"] < 3.0
    assert r["keep_lane_count"] > 0 and r["keep_lane_final_cte_m"] < 1.0 and r["keep_lane_final_speed_err"] < 1.5
    assert r["contact_free_rate"] >= 0.8 and r["inside_rate"] >= 0.8
    # the clear-lane subset is part of the lane-keeping one, and there the network holds vd closely
    assert 0 < r["clear_lane_count"] <= r["keep_lane_count"] and r["clear_lane_final_speed_err"] < 0.5
    assert r["keep_lane_ref_final_speed_err"] is not None and r["ref_method"] == "lbfgs"


def test_open_loop_best_reference_is_no_worse_than_either():
    net = load_planner()
    runs = {m: evaluate(net, count=6, seed=77, ref_iterations=15, ref_method=m) for m in ("lbfgs", "pnewton", "best")}
    assert runs["best"]["ref_cost_mean"] <= min(runs["lbfgs"]["ref_cost_mean"], runs["pnewton"]["ref_cost_mean"]) + 1e-3
    with pytest.raises(ValueError, match="unknown reference method"):
        evaluate(net, count=2, seed=1, ref_method="adam")
