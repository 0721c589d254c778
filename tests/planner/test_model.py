"""Tier 2: the planner network's input handling."""

import dataclasses

import torch

from planner.config import PlannerConfig, SyntheticConfig
from planner.model import PlannerNet
from planner.synthetic import generate


def test_objects_beyond_range_do_not_change_the_plan():
    torch.manual_seed(0)
    cfg = PlannerConfig()
    net = PlannerNet(cfg)
    scenes, _ = generate(4, 3, cfg, SyntheticConfig(p_objects=0.0, p_stop_row=0.0))
    assert not scenes.object_mask.any()
    far = scenes.objects.clone()
    far[:, 0] = torch.tensor([-150.0, 3.0])          # a parked car far behind
    far[:, 1] = torch.tensor([40.0, 95.0])           # a parallel road
    mask = scenes.object_mask.clone()
    mask[:, :2] = True
    with_far = dataclasses.replace(scenes, objects=far, object_mask=mask)
    assert torch.equal(net.plan(with_far), net.plan(scenes))
    near = far.clone()
    near[:, 0] = torch.tensor([20.0, 0.0])
    assert not torch.equal(net.plan(dataclasses.replace(scenes, objects=near, object_mask=mask)), net.plan(scenes))
