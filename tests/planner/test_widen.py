import dataclasses

import pytest
import torch

from planner.config import PRESETS, replace_path
from planner.model import PlannerNet
from planner.synthetic import generate
from planner.train import TrainError, train
from planner.widen import widen_state


def small(**model):
    cfg = PRESETS["default"].planner
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, hidden=8, poly_embed=16, obj_embed=8, **model))


@pytest.mark.parametrize("kind", [dict(feedback=True, rnn="gru"), dict(feedback=True, rnn="lstm"),
                                  dict(feedback=False, rnn="gru"), dict(feedback=True, rnn="gru", object_lane=True)])
def test_widened_network_plans_exactly_as_the_narrow_one_and_its_new_units_learn(kind):
    old_cfg = small(**kind)
    torch.manual_seed(0)
    narrow = PlannerNet(old_cfg)
    with torch.no_grad():  # a trained-looking head, so the plans are not all near zero
        narrow.head.weight.normal_(0, 0.5)
    new_cfg = dataclasses.replace(old_cfg, model=dataclasses.replace(old_cfg.model, hidden=13, poly_embed=20,
                                                                      obj_embed=11))
    torch.manual_seed(1)
    wide = PlannerNet(new_cfg)
    wide.load_state_dict(widen_state(narrow.state_dict(), old_cfg.model, new_cfg.model, wide.state_dict()))
    scenes, _ = generate(32, 3, old_cfg, PRESETS["default"].synthetic)
    # in float64, so only rounding differs (the summation order of wider matmuls); the feedback features
    # switch discretely where the nearest segment or object ties (at a polyline vertex), and there even a
    # 1e-16 difference can flip a later step: a scene or two of 32 may do that, a wrong weight block
    # would change every scene
    wide_scenes = dataclasses.replace(scenes, **{f.name: getattr(scenes, f.name).double()
                                                 for f in dataclasses.fields(scenes)
                                                 if getattr(scenes, f.name).is_floating_point()})
    with torch.no_grad():
        a, b = narrow.double()(wide_scenes), wide.double()(wide_scenes)
    assert a.abs().max() > 0.1
    per_scene = (a - b).abs().amax((1, 2))
    assert (per_scene < 1e-10).sum() >= 30, per_scene
    wide.float()
    wide(scenes).square().sum().backward()
    # the head's columns for the new units start at zero but get a gradient: they are not dead
    assert wide.head.weight.grad[:, 8:].abs().sum() > 0
    assert torch.all(wide.head.weight[:, 8:] == 0)


def test_narrower_is_refused():
    cfg = small()
    net = PlannerNet(cfg)
    thin = dataclasses.replace(cfg.model, hidden=4)
    with pytest.raises(ValueError, match="narrower"):
        widen_state(net.state_dict(), cfg.model, thin, PlannerNet(dataclasses.replace(cfg, model=thin)).state_dict())


def test_training_from_a_narrower_checkpoint_starts_from_its_plans(tmp_path):
    cfg = PRESETS["default"]
    for k, v in {"train.epochs": 1, "train.steps_per_epoch": 2, "train.batch_size": 32, "train.eval_scenes": 32,
                 "train.lr": 1e-2, "planner.model.hidden": 8, "planner.model.poly_embed": 16,
                 "planner.model.obj_embed": 8, "train.unroll_steps": 0, "train.reverse_gear": False}.items():
        cfg = replace_path(cfg, k, v)   # widening takes a one-hypothesis checkpoint: no gear added
    first = train(cfg, tmp_path / "a", progress=False)
    wide = replace_path(replace_path(cfg, "train.init", str(tmp_path / "a" / "model.pt")), "train.lr", 1e-12)
    wide = replace_path(replace_path(wide, "planner.model.hidden", 12), "planner.model.obj_embed", 10)
    second = train(wide, tmp_path / "b", progress=False)
    assert second.cfg.model.hidden == 12
    scenes, _ = generate(16, 5, cfg.planner, cfg.synthetic)
    per_scene = (second.plan(scenes) - first.plan(scenes)).abs().amax((1, 2))
    assert (per_scene < 1e-4).sum() >= 14, per_scene  # float32: see the ties above
    with pytest.raises(TrainError, match="another planner config"):
        train(replace_path(replace_path(cfg, "train.init", str(tmp_path / "b" / "model.pt")), "train.lr", 1e-12),
              tmp_path / "c", progress=False)
