"""Tier 2: a tiny training run lowers the cost; resuming equals an uninterrupted run."""

import csv
import json

import pytest
import torch

import planner.train
from planner.checkpoint import load_planner
from planner.config import PRESETS, ConfigError, replace_path
from planner.model import REVERSE_SPEED, PlannerNet, plan_cost
from planner.synthetic import generate
from planner.train import EVAL_SEED, TrainError, evaluate_cost, loss_fn, train, training_batch, training_loss
from planner.unroll import unroll_costs

# 64 held-out scenes and a checkpoint after every epoch (tests/planner/conftest.py)
pytestmark = pytest.mark.usefixtures("small_training")


def tiny(epochs=4, **over):
    cfg = PRESETS["default"]
    for k, v in {"train.epochs": epochs, "train.steps_per_epoch": 4, "train.batch_size": 64, "train.lr": 1e-2,
                 "planner.model.hidden": 16, "planner.model.obj_embed": 16,
                 "train.unroll_steps": 0, "train.reverse_gear": False, **over}.items():
        cfg = replace_path(cfg, k, v)
    return cfg


def test_tiny_training_reduces_cost(tmp_path, monkeypatch):
    """The default recipe in miniature (its unroll loss shortened, on a quarter of the batch as there): the
    cost falls, the run folder is complete, and model.pt is the trained network plus the reverse gear
    (trained.pt without it)."""
    monkeypatch.setattr(planner.train, "UNROLL_BATCH", 16)
    cfg = tiny(epochs=6, **{"train.unroll_steps": 2, "train.reverse_gear": True})
    torch.manual_seed(cfg.train.seed)
    untrained = PlannerNet(cfg.planner)
    scenes, _ = generate(planner.train.EVAL_SCENES, EVAL_SEED, cfg.planner, cfg.synthetic)
    before = evaluate_cost(untrained, scenes)["eval_log_cost"]
    net = train(cfg, tmp_path / "run", progress=False)
    after = evaluate_cost(net, scenes)["eval_log_cost"]
    assert after < before - 0.1
    rows = list(csv.DictReader(open(tmp_path / "run" / "metrics.csv")))
    assert [int(r["epoch"]) for r in rows] == list(range(1, 7))
    assert json.loads((tmp_path / "run" / "config.json").read_text())["train"]["epochs"] == 6
    loaded = load_planner(tmp_path / "run" / "model.pt")
    assert torch.equal(loaded.plan(scenes[:3]), net.plan(scenes[:3]))
    trained = load_planner(tmp_path / "run" / "trained.pt")
    assert (trained.cfg.model.hypotheses, trained.cfg.model.reverse_hypotheses) == (1, 0)
    assert (loaded.cfg.model.hypotheses, loaded.cfg.model.reverse_hypotheses) == (2, 1)
    assert loaded.forward_twin() is not None  # the gear is a twin of the trained plan, no new weights
    # at speed the gear does not engage (it shifts only near standstill): the trained network's plan
    moving = scenes[scenes.state[:, 0] > REVERSE_SPEED + 0.5]
    assert len(moving.state) > 5
    assert torch.allclose(loaded.plan(moving), trained.plan(moving), atol=1e-6)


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
    cfg = tiny(epochs=1, **{"planner.model.object_lane": False})   # switched on below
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


def test_unroll_training_changes_the_loss_and_resumes_exactly(tmp_path):
    cfg = replace_path(tiny(epochs=2), "train.unroll_steps", 2)
    full = train(cfg, tmp_path / "full", progress=False)
    plain = train(replace_path(cfg, "train.unroll_steps", 0), tmp_path / "plain", progress=False)
    assert not torch.equal(next(iter(full.state_dict().values())), next(iter(plain.state_dict().values())))
    train(cfg, tmp_path / "cut", progress=False, stop_after_epochs=1)
    resumed = train(cfg, tmp_path / "cut", resume=True, progress=False)
    for a, b in zip(full.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)


def test_unroll_batch_mixes_the_open_loop_and_the_unroll_loss(monkeypatch):
    """Only the first UNROLL_BATCH synthetic scenes are unrolled, each first control executed for UNROLL_DT;
    a batch no larger than that unrolls every scene."""
    cfg = replace_path(replace_path(tiny(), "train.unroll_steps", 2), "train.batch_size", 16)
    torch.manual_seed(0)
    net = PlannerNet(cfg.planner)
    scenes, world, pose = training_batch(cfg, 0, 0)
    T, t = cfg.planner.dynamics.horizon, cfg.train

    def loss(c):
        return loss_fn(c, t.loss, T)

    def expected(n):
        later = [loss(c) for c in unroll_costs(net, world[:n], pose[:n], controls[:n], 2, planner.train.UNROLL_DT,
                                               cfg.planner)]
        return (first + sum(later)) / (1 + 2)
    controls = net(scenes)
    first = loss(plan_cost(scenes, controls, cfg.planner))
    assert planner.train.UNROLL_BATCH >= 16 and planner.train.UNROLL_DT == 0.1
    whole, _ = training_loss(net, cfg, scenes, world, pose)
    assert torch.isclose(whole, expected(16), rtol=1e-6)
    monkeypatch.setattr(planner.train, "UNROLL_BATCH", 5)
    got, _ = training_loss(net, cfg, scenes, world, pose)
    assert torch.isclose(got, expected(5), rtol=1e-6) and not torch.isclose(whole, got, rtol=1e-3)


def test_with_hypotheses_only_each_scenes_winner_counts_in_the_loss():
    cfg = replace_path(replace_path(tiny(), "train.batch_size", 16), "planner.model.hypotheses", 3)
    torch.manual_seed(0)
    net = PlannerNet(cfg.planner)
    with torch.no_grad():   # offsets of their own, as training moves them apart (a new network's are zero)
        for p in (net.hyp_h0, net.hyp_input):
            p[1:].normal_()
    scenes, world, pose = training_batch(cfg, 0, 0)
    T = cfg.planner.dynamics.horizon
    props = net.proposals(scenes)
    winners = loss_fn(plan_cost(scenes, net.select(scenes, props)[0], cfg.planner), "log", T)
    plain, c = training_loss(net, cfg, scenes, world, pose)
    assert torch.isclose(plain, winners, rtol=1e-6)
    every = torch.stack([loss_fn(plan_cost(scenes, props[:, j], cfg.planner), "log", T) for j in range(3)])
    assert len(set(every.tolist())) == 3                   # three plans apart
    assert bool((plain <= every * (1 + 1e-6)).all())      # the winner is no dearer than any one hypothesis
    assert bool((plain < every.max()).all())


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
    # nor a checkpoint of another width (widening was removed: docs/history.md)
    wider = replace_path(replace_path(back, "planner.model.hypotheses", 3), "planner.model.hidden", 24)
    with pytest.raises(TrainError, match="another planner config"):
        train(wider, tmp_path / "d", progress=False)




def test_a_saved_config_naming_a_removed_option_loads_at_its_fixed_value_and_is_refused_otherwise(tmp_path):
    from planner.config import REMOVED, TrainRunConfig, from_dict, to_dict
    from planner.train import load_run_config

    old = to_dict(tiny())
    old["train"]["imitation_scenes"] = REMOVED["TrainConfig"]["imitation_scenes"]
    old["planner"]["cost"]["stop_lookahead"] = 0
    # and the options fixed as constants, at the value every preset and the shipped model hold
    old["synthetic"]["min_gap"], old["train"]["eval_scenes"], old["planner"]["model"]["reverse_steps"] = 8.0, 512, 3
    assert from_dict(TrainRunConfig, old) == tiny()          # an older run's config.json still loads
    old["planner"]["cost"]["stop_lookahead"] = 6
    (tmp_path / "config.json").write_text(json.dumps(old))
    with pytest.raises(TrainError, match=r"stop_lookahead=6 is an option that was removed"):
        load_run_config(tmp_path)
    old["planner"]["cost"]["stop_lookahead"] = 0
    old["synthetic"]["min_gap"] = 5.5
    with pytest.raises(ConfigError, match=r"SyntheticConfig: min_gap=5.5 is an option that was removed \(it now "
                                          r"always behaves as 8.0"):
        from_dict(TrainRunConfig, old)
    old["synthetic"]["min_gap"] = 8.0
    old["train"]["no_such_option"] = 1
    with pytest.raises(ConfigError, match="unknown key 'no_such_option'"):
        from_dict(TrainRunConfig, old)


def test_a_removed_training_option_loads_at_the_values_older_runs_were_trained_with(tmp_path):
    """An Earlier entry of REMOVED (a training-only option fixed as a constant while stored configs hold
    other values): a config.json holding one of those loads as the record of that run, but a resume, which
    would go on at the constant instead, refuses it, unless the option did nothing in that run; any other
    value is refused everywhere."""
    from planner.config import REMOVED, Earlier, TrainRunConfig, from_dict, to_dict
    from planner.train import load_run_config

    entry = REMOVED["TrainConfig"]["unroll_dt"]
    assert isinstance(entry, Earlier) and entry.now == planner.train.UNROLL_DT and 0.25 in entry.earlier
    cfg = replace_path(tiny(), "train.unroll_steps", 2)
    old = to_dict(cfg)
    old["train"].update(unroll_dt=0.1, unroll_batch=128, lr_min=1e-5)
    old["synthetic"].update(distractor_behind=90.0, distractor_far=100.0)
    assert from_dict(TrainRunConfig, old, earlier=False) == cfg   # the values every run now has

    def resumed(data):
        (tmp_path / "config.json").write_text(json.dumps(data))
        return load_run_config(tmp_path)
    assert resumed(old) == cfg
    old["train"]["unroll_dt"] = 0.25   # as an earlier run had it
    assert from_dict(TrainRunConfig, old) == cfg
    with pytest.raises(TrainError, match=r"TrainConfig: unroll_dt=0.25 is an option that was removed: every run "
                                         r"now has 0.1, so a run trained with 0.25 \(unroll_steps 2\) cannot go on"):
        resumed(old)
    old["train"]["unroll_steps"] = 0   # where it did nothing, the same run: it goes on
    assert resumed(old) == replace_path(cfg, "train.unroll_steps", 0)
    old["train"]["unroll_dt"] = 0.3
    with pytest.raises(ConfigError, match=r"unroll_dt=0.3 is an option that was removed \(it now always behaves "
                                          r"as 0.1; configs of older runs may also hold 0.25, 0.5, what they "
                                          r"were trained with"):
        from_dict(TrainRunConfig, old)
    # a paper-preset run's config (no distractors, a constant learning rate) holds the dataclass's old values
    paper = to_dict(PRESETS["paper"])
    paper["synthetic"].update(distractor_behind=28.0, distractor_far=0.0)
    paper["train"].update(lr_min=5e-5, unroll_dt=0.1, unroll_batch=0)
    assert resumed(paper) == PRESETS["paper"]
    paper["synthetic"]["p_distractors"] = 0.5
    with pytest.raises(TrainError, match=r"distractor_behind=28.0 .* \(p_distractors 0.5\) cannot go on"):
        resumed(paper)
