"""Closed-loop unroll: the cost of re-planning after executing the first control.

The closed loop executes only the first control of each plan for one
simulation step, then plans again. The plan cost alone rates a whole open-loop
horizon, where the first control is one of T and the t-weighting gives its
step the smallest weight; a network can score well with a plan whose first
control is wrong ("brake later") as long as the rest of the plan repairs it,
and in closed loop the repair never comes. The unroll scores what the loop
does instead: from the start pose, plan, execute the plan's first control for
``dt``, build the scene at the new pose in the same world, plan again, ...
``steps`` times, and return every plan's cost. Gradients flow through the
executed poses, so a first control that leaves the next plan in a worse state
pays for it. Still no demonstrations: only the network's own rollouts and the
driving cost.
"""

from __future__ import annotations

import torch
from torch import Tensor

from planner.config import PlannerConfig
from planner.dynamics import step
from planner.model import plan_cost
from planner.synthetic import World, scene_at


def unroll_costs(net: torch.nn.Module, world: World, pose: Tensor, controls: Tensor, steps: int, dt: float,
                 cfg: PlannerConfig, compiled: bool = False) -> list[dict]:
    """Costs of the re-plans along a differentiable closed-loop unroll.

    ``world``: the scenes' road frame (:class:`planner.synthetic.World`);
    ``pose (B, 4) = [x m, y m, yaw rad, v m/s]``: the ego in that frame;
    ``controls (B, T, 2)``: the plan made there (its own cost is the caller's);
    ``steps``: how many re-plans; ``dt [s]``: how long each plan's first
    control is executed (the loop's step). Returns ``steps`` cost dicts
    (:func:`planner.cost.evaluate`, each term ``(B,)``): the cost of the plan
    made at each following pose; ``compiled``: the costs through ``torch.compile``
    (:func:`planner.cost.step_terms`).
    """
    costs = []
    for _ in range(steps):
        pose = step(pose, controls[:, 0], cfg.dynamics, cfg.vehicle, dt)
        scene = scene_at(world, pose, cfg)
        controls = net(scene)
        costs.append(plan_cost(scene, controls, cfg, compiled))
    return costs
