"""Tier 2: a tiny training run lowers the cost; resuming equals an uninterrupted run."""

import csv
import math
import json

import pytest
import torch

from planner.checkpoint import load_planner
from planner.config import PRESETS, ConfigError, TrainConfig, replace_path
from planner.model import PlannerNet, plan_cost, saturation_penalty
from planner.synthetic import generate
from planner.train import EVAL_SEED, TrainError, evaluate_cost, loss_fn, train, training_batch, training_loss
from planner.unroll import unroll_costs


def tiny(epochs=4, **over):
    cfg = PRESETS["default"]
    for k, v in {"train.epochs": epochs, "train.steps_per_epoch": 4, "train.batch_size": 64,
                 "train.eval_scenes": 64, "train.checkpoint_every": 1, "train.lr": 1e-2,
                 "planner.model.hidden": 16, "planner.model.poly_embed": 32, "planner.model.obj_embed": 16,
                 **over}.items():
        cfg = replace_path(cfg, k, v)
    return cfg


def test_tiny_training_reduces_cost(tmp_path):
    cfg = tiny(epochs=6)
    torch.manual_seed(cfg.train.seed)
    untrained = PlannerNet(cfg.planner)
    scenes, _ = generate(cfg.train.eval_scenes, EVAL_SEED, cfg.planner, cfg.synthetic)
    before = evaluate_cost(untrained, scenes)["eval_log_cost"]
    net = train(cfg, tmp_path / "run", progress=False)
    after = evaluate_cost(net, scenes)["eval_log_cost"]
    assert after < before - 0.1
    rows = list(csv.DictReader(open(tmp_path / "run" / "metrics.csv")))
    assert [int(r["epoch"]) for r in rows] == list(range(1, 7))
    assert json.loads((tmp_path / "run" / "config.json").read_text())["train"]["epochs"] == 6
    loaded = load_planner(tmp_path / "run" / "model.pt")
    assert torch.equal(loaded.plan(scenes[:3]), net.plan(scenes[:3]))


def test_resume_equals_uninterrupted(tmp_path):
    cfg = tiny(epochs=4)
    full = train(cfg, tmp_path / "full", progress=False)
    train(cfg, tmp_path / "cut", progress=False, stop_after_epochs=2)  # "killed" after epoch 2
    resumed = train(cfg, tmp_path / "cut", resume=True, progress=False)
    for a, b in zip(full.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)
    rows_full = list(csv.DictReader(open(tmp_path / "full" / "metrics.csv")))
    rows_cut = list(csv.DictReader(open(tmp_path / "cut" / "metrics.csv")))
    assert [r["eval_cost"] for r in rows_full] == [r["eval_cost"] for r in rows_cut]


def test_resume_refuses_other_config_and_fresh_run_refuses_existing(tmp_path):
    cfg = tiny(epochs=2)
    train(cfg, tmp_path / "r", progress=False, stop_after_epochs=1)
    saved = (tmp_path / "r" / "config.json").read_bytes()
    with pytest.raises(TrainError, match=r"config differs from the run being resumed: train.lr is 0.001, "
                                         r"the run's is 0.01 \(a resume may change only train.epochs"):
        train(replace_path(tiny(epochs=3), "train.lr", 1e-3), tmp_path / "r", resume=True, progress=False)
    assert (tmp_path / "r" / "config.json").read_bytes() == saved
    with pytest.raises(TrainError, match="already holds"):
        train(cfg, tmp_path / "r", progress=False)
    with pytest.raises(TrainError, match="nothing to resume"):
        train(cfg, tmp_path / "empty", resume=True, progress=False)


def test_resume_with_more_epochs_applies_them_and_equals_the_longer_run(tmp_path, capsys):
    """Issue 44 item 6: train.epochs may change on resume (train.RESUMABLE); it is applied, said on stderr and
    saved in config.json. With a constant learning rate, 2 epochs resumed to 4 are the 4-epoch run exactly."""
    short, long = tiny(epochs=2, **{"train.lr_schedule": "constant"}), tiny(epochs=4, **{"train.lr_schedule": "constant"})
    full = train(long, tmp_path / "full", progress=False)
    train(short, tmp_path / "r", progress=False)  # finished: model.pt written at epoch 2
    capsys.readouterr()
    resumed = train(long, tmp_path / "r", resume=True, progress=False)
    assert capsys.readouterr().err == "resume: train.epochs 2 -> 4\n"
    for a, b in zip(full.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)
    assert json.loads((tmp_path / "r" / "config.json").read_text())["train"]["epochs"] == 4
    assert [int(r["epoch"]) for r in csv.DictReader(open(tmp_path / "r" / "metrics.csv"))] == [1, 2, 3, 4]
    with pytest.raises(TrainError, match="train.epochs 3 is below the 4 epochs its checkpoints/last.pt holds"):
        train(tiny(epochs=3, **{"train.lr_schedule": "constant"}), tmp_path / "r", resume=True, progress=False)
    assert json.loads((tmp_path / "r" / "config.json").read_text())["train"]["epochs"] == 4


def test_init_from_checkpoint(tmp_path):
    cfg = tiny(epochs=1)
    first = train(cfg, tmp_path / "a", progress=False)
    cfg2 = replace_path(replace_path(cfg, "train.init", str(tmp_path / "a" / "model.pt")), "train.lr", 1e-9)
    second = train(cfg2, tmp_path / "b", progress=False)
    for a, b in zip(first.state_dict().values(), second.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-5)  # lr ~0: the weights stay the loaded ones
    other = replace_path(replace_path(cfg, "planner.model.hidden", 8), "train.init", str(tmp_path / "a" / "model.pt"))
    with pytest.raises(TrainError, match="another planner config"):
        train(other, tmp_path / "c", progress=False)
    # another cost is fine: fine-tuning the same network to another objective
    new_cost = replace_path(cfg2, "planner.cost.rho", 100.0)
    third = train(new_cost, tmp_path / "d", progress=False)
    for a, b in zip(first.state_dict().values(), third.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-5)
    # and so is another object fade: the same weights, an input that fades far points in
    faded = replace_path(cfg2, "planner.model.object_fade", 30.0)
    fourth = train(faded, tmp_path / "e", progress=False)
    assert fourth.cfg.model.object_fade == 30.0
    for a, b in zip(first.state_dict().values(), fourth.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-5)
    # and another planning step: as many controls, each held longer (a longer horizon)
    longer = train(replace_path(cfg2, "planner.dynamics.dt", 0.3), tmp_path / "f", progress=False)
    assert longer.cfg.dynamics.dt == 0.3
    for a, b in zip(first.state_dict().values(), longer.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-5)
    # but not another number of steps
    with pytest.raises(TrainError, match="another planner config"):
        train(replace_path(cfg2, "planner.dynamics.horizon", 7), tmp_path / "g", progress=False)
    # switching the lane-relative object inputs on: their weights start at zero, so the plans are the
    # source's; switching them off again would drop learned weights
    from planner.synthetic import generate
    lane = train(replace_path(cfg2, "planner.model.object_lane", True), tmp_path / "h", progress=False)
    assert lane.obj_mlp[0].weight.shape[1] == first.obj_mlp[0].weight.shape[1] + 3
    scenes, _ = generate(16, 5, cfg.planner, cfg.synthetic)
    assert torch.allclose(lane.plan(scenes), first.plan(scenes), atol=1e-4)
    back = replace_path(replace_path(cfg, "train.init", str(tmp_path / "h" / "model.pt")), "train.lr", 1e-9)
    with pytest.raises(TrainError, match="another planner config"):
        train(back, tmp_path / "i", progress=False)


def test_on_policy_scenes_come_from_the_networks_own_plan_and_resume_exactly(tmp_path):
    from planner.model import PlannerNet
    from planner.train import scene_batch

    cfg = replace_path(tiny(epochs=2), "train.on_policy_fraction", 0.5)
    net = PlannerNet(cfg.planner)
    plain = scene_batch(cfg, 0, 0)
    mixed = scene_batch(cfg, 0, 0, net=net)
    half = round(0.5 * cfg.train.batch_size)
    assert mixed.batch == plain.batch
    assert torch.equal(mixed.centerline[half:], plain.centerline[half:])       # the rest untouched
    assert not torch.equal(mixed.state[:half], plain.state[:half])             # the ego has moved on
    assert torch.equal(scene_batch(cfg, 0, 0, net=net).state, mixed.state)      # seeded, given the weights
    full = train(cfg, tmp_path / "full", progress=False)
    train(cfg, tmp_path / "cut", progress=False, stop_after_epochs=1)
    resumed = train(cfg, tmp_path / "cut", resume=True, progress=False)
    for a, b in zip(full.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)


def test_unroll_training_changes_the_loss_and_resumes_exactly(tmp_path):
    cfg = replace_path(replace_path(tiny(epochs=2), "train.unroll_steps", 2), "train.on_policy_fraction", 0.25)
    full = train(cfg, tmp_path / "full", progress=False)
    plain = train(replace_path(cfg, "train.unroll_steps", 0), tmp_path / "plain", progress=False)
    assert not torch.equal(next(iter(full.state_dict().values())), next(iter(plain.state_dict().values())))
    train(cfg, tmp_path / "cut", progress=False, stop_after_epochs=1)
    resumed = train(cfg, tmp_path / "cut", resume=True, progress=False)
    for a, b in zip(full.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)


def test_unroll_batch_and_weight_mix_the_open_loop_and_the_unroll_loss():
    cfg = replace_path(replace_path(tiny(), "train.unroll_steps", 2), "train.batch_size", 16)
    torch.manual_seed(0)
    net = PlannerNet(cfg.planner)
    scenes, world, pose = training_batch(cfg, 0, 0)
    T, t = cfg.planner.dynamics.horizon, cfg.train

    def loss(c):
        return loss_fn(c, t.loss, T)
    controls = net(scenes)
    first = loss(plan_cost(scenes, controls, cfg.planner))
    later = [loss(c) for c in unroll_costs(net, world[:5], pose[:5], controls[:5], 2, t.unroll_dt, cfg.planner)]
    mixed = replace_path(replace_path(cfg, "train.unroll_batch", 5), "train.unroll_weight", 0.25)
    got, _ = training_loss(net, mixed, scenes, world, pose)
    assert torch.isclose(got, (first + 0.25 * sum(later)) / (1 + 0.25 * 2), rtol=1e-6)
    # unroll_batch 0 and unroll_batch >= the batch both unroll every synthetic scene
    whole, _ = training_loss(net, cfg, scenes, world, pose)
    big, _ = training_loss(net, replace_path(cfg, "train.unroll_batch", 999), scenes, world, pose)
    assert torch.equal(whole, big) and not torch.isclose(whole, got, rtol=1e-3)
    for key, bad in (("train.unroll_batch", -1), ("train.unroll_weight", 0.0)):
        with pytest.raises(ConfigError):
            replace_path(cfg, key, bad).validate()


def test_saturation_weight_adds_the_penalty_of_the_first_plans_controls_after_the_unroll_mix():
    cfg = replace_path(replace_path(tiny(), "train.unroll_steps", 2), "train.batch_size", 16)
    torch.manual_seed(0)
    net = PlannerNet(cfg.planner)
    with torch.no_grad():
        net.head.bias.fill_(2.0)                 # plans beyond the limit: a penalty to add
    scenes, world, pose = training_batch(cfg, 0, 0)
    plain, _ = training_loss(net, cfg, scenes, world, pose)
    pen = saturation_penalty(net(scenes), 0.5)
    assert float(pen.detach()) > 0.1
    on = replace_path(replace_path(cfg, "train.saturation_weight", 3.0), "train.saturation_limit", 0.5)
    got, _ = training_loss(net, on, scenes, world, pose)
    assert torch.isclose(got, plain + 3.0 * pen, rtol=1e-5)
    for key, bad in (("train.saturation_weight", -1.0), ("train.saturation_limit", 0.0),
                     ("train.saturation_weight", float("nan"))):
        with pytest.raises(ConfigError, match=key.split(".")[1]):
            replace_path(cfg, key, bad).validate()


def test_hypothesis_weight_adds_every_hypothesis_loss_to_the_winners():
    cfg = replace_path(replace_path(tiny(), "train.batch_size", 16), "planner.model.hypotheses", 3)
    torch.manual_seed(0)
    net = PlannerNet(cfg.planner)
    scenes, world, pose = training_batch(cfg, 0, 0)
    T = cfg.planner.dynamics.horizon
    props = net.proposals(scenes)
    winners = loss_fn(plan_cost(scenes, net.select(scenes, props)[0], cfg.planner), "log", T)
    plain, c = training_loss(net, cfg, scenes, world, pose)
    assert torch.isclose(plain, winners, rtol=1e-6)
    every = torch.stack([loss_fn(plan_cost(scenes, props[:, j], cfg.planner), "log", T) for j in range(3)]).mean()
    relaxed, _ = training_loss(net, replace_path(cfg, "train.hypothesis_weight", 0.1), scenes, world, pose)
    assert torch.isclose(relaxed, winners + 0.1 * every, rtol=1e-5)
    with pytest.raises(ConfigError, match="hypothesis_weight"):
        replace_path(cfg, "train.hypothesis_weight", -1.0).validate()


def test_init_adds_hypotheses_to_a_one_plan_checkpoint_and_never_drops_them(tmp_path):
    cfg = tiny(epochs=1)
    first = train(cfg, tmp_path / "a", progress=False)
    grown_cfg = replace_path(replace_path(replace_path(cfg, "train.init", str(tmp_path / "a" / "model.pt")),
                                          "train.lr", 1e-9), "planner.model.hypotheses", 3)
    grown_cfg = replace_path(grown_cfg, "planner.model.reverse_hypotheses", 1)   # the last one in reverse gear
    grown = train(grown_cfg, tmp_path / "b", progress=False)
    scenes, _ = generate(16, 5, cfg.planner, cfg.synthetic)
    with torch.no_grad():
        props = grown.proposals(scenes)
        assert torch.allclose(props[:, 0], first.plan(scenes), atol=1e-4)   # hypothesis 1 is the source
        ours = plan_cost(scenes, grown.plan(scenes), grown.cfg)["total"]
        theirs = plan_cost(scenes, first.plan(scenes), first.cfg)["total"]
    assert bool((ours <= theirs * (1 + 1e-4)).all())                      # the cheapest of 3 never costs more
    back = replace_path(replace_path(cfg, "train.init", str(tmp_path / "b" / "model.pt")), "train.lr", 1e-9)
    with pytest.raises(TrainError, match="another planner config"):
        train(back, tmp_path / "c", progress=False)
    # the hypotheses' input offsets are laid out by gate and unit: a several-plan checkpoint is not widened
    wider = replace_path(replace_path(back, "planner.model.hypotheses", 3), "planner.model.hidden", 24)
    with pytest.raises(TrainError, match="another planner config"):
        train(wider, tmp_path / "d", progress=False)


def test_safety_weight_adds_the_log_of_the_collision_and_boundary_terms():
    T = 30
    costs = {"total": torch.tensor([60000.0, 300.0]), "col": torch.tensor([500.0, 30.0]),
             "bnd": torch.tensor([3000.0, 0.0])}
    base = torch.log1p(costs["total"] / T).mean()
    assert torch.isclose(loss_fn(costs, "log", T), base)
    extra = torch.log1p(torch.tensor([3500.0, 30.0]) / T).mean()
    assert torch.isclose(loss_fn(costs, "log", T, 0.5), base + 0.5 * extra)
    assert torch.isclose(loss_fn(costs, "sum", T, 0.5), costs["total"].mean())  # the paper's loss ignores it
    # why: in a scene whose total is dominated by an unavoidable speed error, the boundary term's
    # gradient weight is 1/(T + total) alone and 1/(T + total) + λ/(T + col + bnd) with the term
    bnd = costs["bnd"].clone().requires_grad_()
    loss_fn({**costs, "bnd": bnd, "total": costs["total"] - costs["bnd"] + bnd}, "log", T, 1.0).backward()
    expect = (1 / (T + costs["total"]) + 1 / (T + costs["col"] + costs["bnd"])) / 2
    assert torch.allclose(bnd.grad, expect)
    with pytest.raises(ConfigError, match="safety_weight"):
        TrainConfig(safety_weight=-1.0).validate()


def test_loss_power_weights_each_scene_by_its_cost_to_the_power_p_minus_1():
    T = 30
    total = torch.tensor([60000.0, 300.0], requires_grad=True)
    assert torch.isclose(loss_fn({"total": total}, "log", T, power=0.0), torch.log1p(total / T).mean())
    assert torch.isclose(loss_fn({"total": total}, "log", T, power=1.0), (total / T).mean())
    assert torch.isclose(loss_fn({"total": total}, "log", T, power=1e-6), torch.log1p(total / T).mean(), rtol=1e-4)
    loss_fn({"total": total}, "log", T, power=0.5).backward()
    # closed form: d/dc ((1 + c/T)^p - 1)/p / B = (1 + c/T)^(p - 1) / (T B)
    assert torch.allclose(total.grad, (1 + total.detach() / T) ** -0.5 / (2 * T))
    # the costly scene's weight relative to the cheap one: sqrt of the log loss's ratio
    log_ratio = (1 + 300.0 / T) / (1 + 60000.0 / T)
    assert math.isclose(float(total.grad[0] / total.grad[1]), log_ratio ** 0.5, rel_tol=1e-4)
    for bad in (-0.1, 1.5):
        with pytest.raises(ConfigError, match="loss_power"):
            TrainConfig(loss_power=bad).validate()
