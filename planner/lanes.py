"""Lane hypotheses: the network also plans as if its target were the lane to either side.

Why: the network's plan stays in one basin of the cost. Where a vehicle stands
in the target lane closer than braking can stop for, it brakes into it
(open-loop scenes 343 and 993 of ``rnnplan openloop``'s seed: 1.4-2.1 million,
where the optimiser swerves past for 42,000-140,000; README "Open loop"). The
same network, shown the centerline moved one lane over, plans the swerve: each
of its plans is costed on the real Scene (the real target), and a moved plan
is kept only where it is cheaper than the own by the margin, so the choice is
the cost's and near-ties keep the network's own plan.

Pure PyTorch on :class:`~planner.scene.Scene` batches; the Scene has no lane
widths, so the shifts are fixed distances (SUMO's default lane is 3.2 m wide).
"""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch import Tensor

from planner import geometry
from planner.config import PlannerConfig
from planner.model import PlannerNet, plan_cost, repeated
from planner.scene import Scene

DEFAULT_SHIFTS = (3.2, -3.2)   # [m], left then right


class LanePlanner:
    """``net``'s plan, or its plan on the centerline moved by one of ``shifts [m]`` (left positive),
    whichever costs least on the real Scene; a moved plan must cost below ``(1 - margin)`` times the
    network's own. Offers ``cfg`` and ``plan(scene)`` like :class:`~planner.model.PlannerNet`.

    ``plan``: what runs the network on a Scene (default ``net.plan``; the closed loop passes its
    compiled batch-1 plan, :meth:`~planner.model.PlannerNet.compiled`); ``cfg``: the cost that
    chooses (default the network's; an ablation's in the closed loop, as it records)."""

    def __init__(self, net: PlannerNet, shifts: tuple[float, ...] = DEFAULT_SHIFTS, margin: float = 0.2,
                 plan: Callable[[Scene], Tensor] | None = None, cfg: PlannerConfig | None = None):
        if not 0.0 <= margin < 1.0:
            raise ValueError(f"lane margin {margin} must be in [0, 1)")
        if any(not abs(d) > 0 for d in shifts):
            raise ValueError(f"lane shifts {shifts} must be non-zero")
        self.net, self.shifts, self.margin = net, tuple(float(d) for d in shifts), margin
        self.cfg = cfg or net.cfg
        self._plan = plan or net.plan

    def choose(self, scene: Scene) -> tuple[Tensor, Tensor, Tensor]:
        """``-> (controls (B, T, 2), cost (B,), lane (B,) long)``: lane 0 is the network's own plan,
        i > 0 the plan on the centerline moved by ``shifts[i - 1]``."""
        n = len(self.shifts) + 1
        with torch.no_grad():
            plans = [self._plan(scene)]
            for d in self.shifts:
                moved = geometry.offset_polyline(scene.centerline, d)   # finite where the scene's is
                plans.append(self._plan(Scene.unchecked(scene.state, moved, scene.left, scene.right,
                                                        scene.objects, scene.object_mask)))
            u = torch.stack(plans, 1)                                           # (B, n, T, 2)
            # one cost call for all n plans (at batch 1 a call costs about as much as three scenes)
            cost = plan_cost(repeated(scene, n), u.flatten(0, 1), self.cfg)["total"].view(-1, n)
            own = cost[:, :1]
            rank = torch.where(cost < (1.0 - self.margin) * own, cost, torch.full_like(cost, math.inf))
            rank[:, 0] = own[:, 0]
            lane = rank.argmin(1)
            pick = lane[:, None, None, None].expand(-1, 1, *u.shape[2:])
        return u.gather(1, pick)[:, 0], cost.gather(1, lane[:, None])[:, 0], lane

    def plan(self, scene: Scene) -> Tensor:
        """The chosen controls ``(B, T, 2)`` in [-1, 1]."""
        return self.choose(scene)[0]
