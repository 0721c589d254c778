"""Tier 2: checkpoints: round trip, corrupt and mismatched files, the shipped model."""

import dataclasses

import pytest
import torch

from planner.checkpoint import DEFAULT_CHECKPOINT, CheckpointError, load_planner, save_planner
from planner.config import PlannerConfig, SyntheticConfig
from planner.model import PlannerNet, plan_cost
from planner.modes import ModePlanner
from planner.openloop import REF_STARTS, evaluate, reference, steady_speed
from planner.optimize import ControlOptimizer
from planner.synthetic import generate


def small_cfg(feedback=False):
    cfg = PlannerConfig()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, hidden=16, obj_embed=8,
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
    bad["planner_config"]["dynamics"]["model"] = "tricycle"
    torch.save(bad, p)
    with pytest.raises(CheckpointError, match="bad planner config"):
        load_planner(p)
    assert payload is None or "state_dict" in payload


def test_the_options_fixed_as_constants_load_at_the_constants_values():
    """A saved config naming an option that became a constant loads only at that constant's value
    (planner.config.REMOVED; a training-only one also at the values older runs were trained with, Earlier),
    and the shipped checkpoint's stored config holds exactly those values."""
    from planner import dynamics, model, scene, synthetic, train
    from planner.config import REMOVED, Earlier

    constants = {"SceneConfig": {"back": scene.BACK},
                 "DynamicsConfig": {k: getattr(dynamics, k.upper()) for k in ("max_steer_deg", "max_speed")},
                 "ModelConfig": {k: getattr(model, k.upper()) for k in ("pos_scale", "speed_scale", "object_range",
                                                                          "reverse_steps", "reverse_speed",
                                                                          "reverse_margin", "poly_embed")},
                 "SyntheticConfig": {k: getattr(synthetic, k.upper()) for k in (
                     "lane_width_min", "lane_width_max", "max_speed", "max_heading_deg", "turn_max_deg",
                     "turn_radius_min", "turn_radius_max", "max_vehicles", "min_gap", "max_distractors",
                     "points_per_vehicle", "vehicle_length", "distractor_behind", "distractor_far")},
                 "TrainConfig": {k: getattr(train, k.upper()) for k in ("checkpoint_every", "eval_scenes", "lr_min",
                                                                          "unroll_dt", "unroll_batch")}}
    for cls, fields in constants.items():
        for name, value in fields.items():
            now = REMOVED[cls][name].now if isinstance(REMOVED[cls][name], Earlier) else REMOVED[cls][name]
            assert now == value and type(now) is type(value), (cls, name)
    stored = torch.load(DEFAULT_CHECKPOINT, weights_only=True)["planner_config"]
    for section, cls in (("scene", "SceneConfig"), ("dynamics", "DynamicsConfig"), ("model", "ModelConfig")):
        assert {k: stored[section][k] for k in constants[cls]} == constants[cls]
    assert stored["model"]["rnn"] == REMOVED["ModelConfig"]["rnn"] == "gru"
    assert stored["dynamics"]["model"] == REMOVED["DynamicsConfig"]["model"] == "bicycle"
    # hypotheses start at zero offsets: the shipped model's reverse gear was grown so
    assert stored["model"]["hypothesis_spread"] == REMOVED["ModelConfig"]["hypothesis_spread"].now == 0.0


@pytest.fixture
def one_thread():
    """The reference's batched Newton steps are small ops: on a shared 2-core machine two threads ran
    them ~6x slower than one."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_shipped_model_meets_relaxed_figures(one_thread):
    """The committed model on a small fresh sample (full figures: ``rnnplan openloop --count 1000``)."""
    net = load_planner()
    r = evaluate(net, count=60, seed=31337, ref_iterations=8, planner="rnn")
    assert r["cost_ratio_median"] < 3.0
    assert r["keep_lane_count"] > 0 and r["keep_lane_final_cte_m"] < 1.0 and r["keep_lane_final_speed_err"] < 1.5
    assert r["contact_free_rate"] >= 0.8 and r["inside_rate"] >= 0.8
    # the clear-lane subset is part of the lane-keeping one, and there the network holds vd closely
    assert 0 < r["clear_lane_count"] <= r["keep_lane_count"] and r["clear_lane_final_speed_err"] < 0.5
    assert r["keep_lane_ref_final_speed_err"] is not None and r["planner"] == "rnn"
    assert r["plan_cost_mean"] == r["net_cost_mean"]  # the network alone is the planner under test
    # on a free straight road it settles within 1.5 m/s of vd from 5 m/s up (the shipped network: 5.30,
    # 7.90, 10.40, 12.80 at vd 5, 8, 11, 14); the 26-epoch network's bias, 11.7 at vd 14, lost follow_lane
    # as rnn (docs/history.md, "One recipe as a preset")
    for vd, v in r["steady_speed"].items():
        assert v is not None and (float(vd) < 5 or abs(v - float(vd)) <= 1.5), (vd, v)


def test_steady_speed_is_where_the_first_acceleration_turns_negative():
    cfg = PlannerConfig()

    def plan(scene):  # accelerates below vd + 1.05, brakes above: settles at the grid's vd + 1.1
        a = (scene.state[:, 2] + 1.05 - scene.state[:, 0]).sign()
        return torch.stack((a, torch.zeros_like(a)), -1)[:, None].expand(-1, cfg.dynamics.horizon, 2)
    assert steady_speed(plan, cfg, vds=(5.0, 8.0)) == {5.0: 6.1, 8.0: 9.1}
    assert steady_speed(lambda s: plan(s).abs(), cfg, vds=(5.0,)) == {5.0: None}  # never brakes in the span


def test_open_loop_reference_is_the_best_of_its_starts_and_the_same_for_every_planner(one_thread):
    net = load_planner()
    cfg, iters = net.cfg, 6
    scene, _ = generate(6, 77, cfg, SyntheticConfig())
    u, c, starts = reference(scene, net, iters)
    assert set(starts) == set(REF_STARTS) == {"cold", "network", "lattice"}
    assert torch.allclose(plan_cost(scene, u, cfg)["total"], c, rtol=1e-5)
    for name, start in starts.items():  # never worse than a start, nor than that start optimised alone
        assert bool((c <= plan_cost(scene, start, cfg)["total"]).all()), name
        alone = ControlOptimizer(cfg, iterations=iters, tol=0.0, method="pnewton", freeze=True).optimize(scene, start)
        assert bool((c <= alone.cost * (1 + 1e-5)).all()), name
    # the reference as the planner under test: ratio 1, and its own contact/inside rates are 1
    same = evaluate(net, count=6, seed=77, ref_iterations=iters, plan=lambda s: reference(s, net, iters)[0],
                    planner="reference")
    for k in ("cost_ratio_mean", "cost_ratio_median", "cost_ratio_p90"):
        assert same[k] == pytest.approx(1.0, abs=1e-5), k
    assert same["contact_free_rate"] in (None, 1.0) and same["inside_rate"] in (None, 1.0)
    modes = ModePlanner(net.plan, cfg)

    def default(s):
        modes.reset()
        return modes.plan(s)
    rec = evaluate(net, count=6, seed=77, ref_iterations=iters, plan=default, planner="default")
    for k in ("cost_ratio_mean", "cost_ratio_median", "cost_ratio_p90", "contact_free_rate", "inside_rate",
              "contact_free_count", "inside_count", "plan_cost_mean", "net_cost_mean", "ref_cost_mean"):
        assert k in rec, k
    assert rec["planner"] == "default" and rec["ref_iterations"] == iters
    assert rec["cost_ratio_p90"] >= rec["cost_ratio_median"]
    # the same reference as for the reference itself (and as for any planner), the same scenes
    for k in ("ref_cost_mean", "net_cost_mean", "contact_free_count", "inside_count", "keep_lane_count"):
        assert rec[k] == same[k], k
