"""Tier 2: the closed-loop unroll re-plans where each first control takes the ego, differentiably."""

import torch

from planner.config import PlannerConfig, SyntheticConfig
from planner.dynamics import initial_state, step
from planner.model import plan_cost
from planner.synthetic import generate_world, scene_at
from planner.unroll import unroll_costs

CFG = PlannerConfig()


def test_each_replan_is_made_where_the_previous_first_control_took_the_ego_and_gradients_reach_it():
    scene, _, world = generate_world(16, 4, CFG, SyntheticConfig())
    pose = initial_state(scene.state[:, 0], scene.state[:, 1])
    g = torch.Generator().manual_seed(0)
    first = (torch.rand(16, CFG.dynamics.horizon, 2, generator=g) * 2 - 1).requires_grad_()
    later = torch.rand(16, CFG.dynamics.horizon, 2, generator=g) * 2 - 1

    def net(s):  # a planner that always plans `later`: the re-plans depend on `first` only through the pose
        return later

    costs = [c["total"] for c in unroll_costs(net, world, pose, first, 3, 0.1, CFG)]
    assert len(costs) == 3 and all(c.shape == (16,) and torch.isfinite(c).all() for c in costs)
    # by hand: execute first[:, 0], then later[:, 0] twice, each for 0.1 s
    p = step(pose, first[:, 0], CFG.dynamics, CFG.vehicle, 0.1)
    for k in range(3):
        expect = plan_cost(scene_at(world, p, CFG), later, CFG)["total"]
        assert torch.allclose(costs[k], expect, rtol=1e-5), k
        p = step(p, later[:, 0], CFG.dynamics, CFG.vehicle, 0.1)
    costs[-1].sum().backward()
    # only the executed first control moves the ego before the re-plans
    assert first.grad[:, 0].abs().sum() > 0 and first.grad[:, 1:].abs().sum() == 0
