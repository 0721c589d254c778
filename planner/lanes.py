"""Lane hypotheses: the network also plans as if its target were the lane to either side.

Why: the network's plan stays in one basin of the cost. Where a vehicle stands
in the target lane closer than braking can stop for, it brakes into it
(open-loop scenes 343 and 993 of ``rnnplan openloop``'s seed: 1.4-2.1 million,
where the optimiser swerves past for 42,000-140,000; README "Open loop"). The
same network, shown the centerline moved one lane over, plans the swerve: each
of its plans is costed on the real Scene (the real target), and a moved plan
is kept only where it is cheaper than the own by the margin, so the choice is
the cost's and near-ties keep the network's own plan.

Why a look-ahead (``segments``): from a slow start the pass does not complete
inside one horizon, so over one horizon braking behind a stopped car costs
less than the swerve that ends beside it (around_object: 10,000-33,000 against
31,700-32,200 at every Scene of its episode, stop 39), and the loop brakes
until it stands. Followed by the network's own plan from where it ends, each
hypothesis is costed over ``segments`` horizons as one t-weighted plan: the
braking plan's continuation stands or drives into the car, the swerve's
continuation passes and returns (stop 20 measured that the cost's optimum over
a 12 s horizon passes).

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
from planner import cost as cost_mod
from planner.model import PlannerNet, repeated, trajectory
from planner.openloop import clearance_steps, inside_steps
from planner.scene import Scene
from planner.synthetic import World, scene_at

DEFAULT_SHIFTS = (3.2, -3.2)   # [m], left then right
# [m] the least object point-to-box distance a moved plan may keep: an object point is a vehicle's
# centre line, so 1.5 m is about 0.6 m box to box (0.9 m half width); at the 1 m of the open-loop
# contact test a neighbour-lane car 0.1 m away passes (random highway/008 of stop 41 collided so)
CLEARANCE = 1.5


def select(cost: Tensor, keep: Tensor, enter: Tensor, held: Tensor | None, margin: float) -> Tensor:
    """The lane :meth:`LanePlanner.choose` keeps -> ``(B,) long``, from each plan's look-ahead
    ``cost (B, n)``, whether its lane may be kept (``keep (B, n) bool``: its plan is clean over the
    horizon executed next) or entered (``enter (B, n) bool``: its plan is clean over the whole
    look-ahead and its lane free), and the lane ``held (B,) long`` last (None: the own plan, lane 0).

    The own plan is kept while it is held (the network's plan is the default, clean or not) and
    entered back where it may be kept. A held moved lane that may not be kept gives way to the cheapest plan
    that may (the own one only if its plan is clean: cutting back beside the car that made the moved
    plan unclean collided in random spreewaldring/000 and /038); where none may, it is held still.
    Another lane replaces the held one where it may be entered and costs below ``(1 - margin)``
    times the held one's. Entering asks more than keeping: a held lane given up for the far end of a
    continuation (a plan of the network's from a state the loop never reaches) cut back into the car
    it was passing.
    """
    enter = enter.clone()
    enter[:, 0] = keep[:, 0]           # back to the own lane: where its plan is clean over the next horizon
    held = torch.zeros(cost.shape[0], dtype=torch.long, device=cost.device) if held is None else held.clone()
    lost = (held > 0) & ~keep.gather(1, held[:, None])[:, 0] & keep.any(1)
    held[lost] = torch.where(keep, cost, torch.full_like(cost, math.inf))[lost].argmin(1)
    ref = cost.gather(1, held[:, None])
    rank = torch.where(enter & (cost < (1.0 - margin) * ref), cost, torch.full_like(cost, math.inf))
    rank.scatter_(1, held[:, None], ref)
    return rank.argmin(1)


def judge(scene: Scene, ahead: Tensor, cfg: PlannerConfig, clearance: float) -> tuple[Tensor, Tensor]:
    """Each scene's ``n`` look-ahead plans rated on it: ``ahead (B * n, S, 2)``, scene i's plans in rows
    ``i * n .. i * n + n - 1`` -> ``(cost (B * n,), ok (B * n, S) bool)``: the t-weighted cost over all
    ``S`` steps, and whether each step keeps every box corner inside the road and ``clearance`` m from
    every object point. One rollout serves both."""
    every = repeated(scene, ahead.shape[0] // scene.batch)
    path = trajectory(every, ahead, cfg)
    cost = cost_mod.evaluate(every, path, cfg.cost, cfg.vehicle)["total"]
    ok = inside_steps(every, path, cfg) & (clearance_steps(every, path, cfg) >= clearance)
    return cost, ok


class JudgeModule(torch.nn.Module):
    """:func:`judge` tensor in, tensors out (the Scene's tensors, then ``ahead``), for ahead-of-time
    compilation (:func:`planner.compiled.timed_compile_judge`)."""

    def __init__(self, cfg: PlannerConfig, clearance: float):
        super().__init__()
        self.cfg, self.clearance = cfg, clearance

    def forward(self, *tensors: Tensor) -> tuple[Tensor, Tensor]:
        return judge(Scene.unchecked(*tensors[:-1]), tensors[-1], self.cfg, self.clearance)


class LanePlanner:
    """``net``'s plan, or its plan on the centerline moved by one of ``shifts [m]`` (left positive),
    whichever costs least on the real Scene; a moved plan must cost below ``(1 - margin)`` times the
    network's own, and keep every box corner inside the road and ``clearance`` m from every object point
    over its whole look-ahead (:func:`planner.openloop.inside`, :func:`~planner.openloop.clearance`). Offers ``cfg`` and ``plan(scene)`` like :class:`~planner.model.PlannerNet`.

    ``plan``: what runs the network on a Scene (default ``net.plan``; the closed loop passes its
    compiled batch-1 plan, :meth:`~planner.model.PlannerNet.compiled`); ``cfg``: the cost that
    chooses (default the network's; an ablation's in the closed loop, as it records); ``segments``:
    each plan is followed by the network's own plan from where it ends ``segments - 1`` times and
    costed over all of it (1: one horizon, the plans alone); ``gate [m]``: the moved plans are made
    only where a valid object point stands ahead within ``gate`` of the centerline and within reach
    of the look-ahead (:meth:`near`), elsewhere the network's own plan is kept
    (None: everywhere). Why: on a free lane nothing is there to swerve round, and one plan instead
    of 3 x ``segments`` keeps the loop's rate. ``compiled``: rate a batch-1 choice with the
    compiled :func:`judge` where ``rnnplan compile`` cached one for this cost and shape
    (:func:`planner.compiled.load_judge`; the closed loop's), else eagerly."""

    def __init__(self, net: PlannerNet, shifts: tuple[float, ...] = DEFAULT_SHIFTS, margin: float = 0.2,
                 plan: Callable[[Scene], Tensor] | None = None, cfg: PlannerConfig | None = None,
                 segments: int = 1, gate: float | None = None, clearance: float = CLEARANCE,
                 compiled: bool = False):
        if not 0.0 <= margin < 1.0:
            raise ValueError(f"lane margin {margin} must be in [0, 1)")
        if any(not abs(d) > 0 for d in shifts):
            raise ValueError(f"lane shifts {shifts} must be non-zero")
        if not (isinstance(segments, int) and 1 <= segments <= 4):
            raise ValueError(f"look-ahead segments {segments} must be an integer in 1..4")
        if gate is not None and not gate > 0:
            raise ValueError(f"lane gate {gate} must be > 0 m")
        if not clearance >= 0:
            raise ValueError(f"lane clearance {clearance} must be >= 0 m")
        self.net, self.shifts, self.margin, self.segments = net, tuple(float(d) for d in shifts), margin, segments
        self.gate, self.clearance = gate, clearance
        self.cfg = cfg or net.cfg
        self._plan = plan or net.plan
        self._one_at_a_time = plan is not None   # a given plan may be a batch-1 compiled library
        self._judge = None
        if compiled:
            from planner.compiled import load_judge

            self._judge = load_judge(self.cfg, *self.judge_shape, self.clearance)

    def _judge_eager(self, scene: Scene, ahead: Tensor) -> tuple[Tensor, Tensor]:
        return judge(scene, ahead, self.cfg, self.clearance)

    @property
    def judge_runtime(self) -> str:
        """``"aoti"`` where batch-1 choices are rated by the compiled judge, else ``"eager"``."""
        return "eager" if self._judge is None else "aoti"

    @property
    def judge_shape(self) -> tuple[int, int]:
        """``(plans, steps)`` each choice rates at batch 1: what a compiled judge is built for."""
        return len(self.shifts) + 1, self.segments * self.cfg.dynamics.horizon

    def choose(self, scene: Scene, held: Tensor | None = None,
               seen: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """``-> (controls (B, T, 2), cost (B,), lane (B,) long)``: lane 0 is the network's own plan,
        i > 0 the plan on the centerline moved by ``shifts[i - 1]``.

        ``held (B,) long``: the lane each scene chose last (default 0, the own plan): another lane
        must cost below ``(1 - margin)`` times the held one's to replace it, the own plan included, so
        a receding-horizon loop does not switch back and forth between near-ties (:func:`select`).
        ``seen``: :meth:`objects_ahead` of ``scene``, where the caller has it."""
        n = len(self.shifts) + 1
        with torch.no_grad():
            if seen is None and self.gate is not None:
                seen = self.objects_ahead(scene)
            plans = [self._plan(scene)]
            free = [torch.ones(scene.batch, dtype=torch.bool, device=scene.state.device)]
            for d in self.shifts:
                moved = geometry.offset_polyline(scene.centerline, d)   # finite where the scene's is
                plans.append(self._plan(Scene.unchecked(scene.state, moved, scene.left, scene.right,
                                                        scene.objects, scene.object_mask)))
                # with a gate, a moved lane must be free as the gate sees it: swerving into a lane where
                # a vehicle stands ahead traded one blocked lane for another in dense random traffic
                free.append(torch.ones_like(free[0]) if self.gate is None else ~self.near(scene, d, seen))
            u = torch.stack(plans, 1)                                           # (B, n, T, 2)
            ahead = self._continued(repeated(scene, n), u.flatten(0, 1))        # (B * n, segments * T, 2)
            # one cost call for all n plans (at batch 1 a call costs about as much as three scenes), by
            # the compiled judge where one fits (batch 1), else eagerly
            fast = self._judge is not None and self._judge.accepts(scene, ahead)
            cost, ok = (self._judge if fast else self._judge_eager)(scene, ahead)
            cost = cost.view(-1, n)
            # a lane is entered only where its plan is clean over the whole look-ahead: a bad continuation of
            # the own plan must not buy a swerve off the road, nor one that only a lucky next plan gets out of
            enter = ok.all(1).view(-1, n) & torch.stack(free, 1)
            keep = ok[:, :u.shape[2]].all(1).view(-1, n)
            lane = select(cost, keep, enter, held, self.margin) * self.near(scene, 0.0, seen)  # nothing near: own
            pick = lane[:, None, None, None].expand(-1, 1, *u.shape[2:])
        return u.gather(1, pick)[:, 0], cost.gather(1, lane[:, None])[:, 0], lane

    def _continued(self, scene: Scene, u: Tensor) -> Tensor:
        """``u (B, T, 2)`` followed ``segments - 1`` times by the network's plan on ``scene`` seen from
        where the controls so far end (:func:`planner.synthetic.scene_at`, the real target) -> ``(B, segments * T, 2)``."""
        if self.segments == 1:
            return u
        world = World(scene.centerline, scene.left, scene.right, scene.objects, scene.object_mask, scene.state[:, 2])
        for _ in range(self.segments - 1):
            seen = scene_at(world, trajectory(scene, u, self.cfg)[:, -1], self.cfg)
            if self._one_at_a_time:
                nxt = torch.cat([self._plan(Scene.unchecked(*(t[i:i + 1] for t in seen.tensors().values())))
                                 for i in range(seen.batch)])
            else:
                nxt = self._plan(seen)
            u = torch.cat((u, nxt), 1)
        return u

    def objects_ahead(self, scene: Scene) -> tuple[Tensor, Tensor]:
        """``(lateral (B, k) [m], ahead (B, k) bool)``: each object point's offset from the centerline
        (left +) and whether it is valid, ahead of the ego's projection and within ``segments``
        horizons at max(v0, vd) plus the collision radius."""
        dyn = self.cfg.dynamics
        pts = torch.cat((scene.objects, torch.zeros_like(scene.objects[:, :1])), 1)   # the ego last
        s, lateral = geometry.stations(pts, scene.centerline)
        reach = (self.segments * dyn.horizon * dyn.dt * scene.state[:, [0, 2]].abs().amax(1)
                 + self.cfg.cost.collision_radius)
        gap = s[:, :-1] - s[:, -1:]
        return lateral[:, :-1], scene.object_mask & (gap > 0) & (gap <= reach[:, None])

    def near(self, scene: Scene, shift: float = 0.0, seen: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """``(B,) bool``: an object point ahead (:meth:`objects_ahead`) lies within ``gate`` m of the
        centerline moved by ``shift`` m (all True without a gate). The moved line's offsets are the
        centerline's less the shift: exact on straight roads, and a gate needs no more."""
        if self.gate is None:
            return torch.ones(scene.batch, dtype=torch.bool, device=scene.state.device)
        lateral, ahead = self.objects_ahead(scene) if seen is None else seen
        return (ahead & ((lateral - shift).abs() < self.gate)).any(1)

    def step(self, scene: Scene, held: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """One choice as a loop makes it: ``-> (controls (B, T, 2), lane (B,) long)``; with a gate and
        nothing near in any scene, the network's plan alone (lane 0) and no other work."""
        seen = None
        if self.gate is not None:
            seen = self.objects_ahead(scene)
            if not bool(self.near(scene, 0.0, seen).any()):
                with torch.no_grad():
                    return self._plan(scene), torch.zeros(scene.batch, dtype=torch.long, device=scene.state.device)
        u, _, lane = self.choose(scene, held, seen)
        return u, lane

    def plan(self, scene: Scene) -> Tensor:
        """The chosen controls ``(B, T, 2)`` in [-1, 1]."""
        return self.step(scene)[0]
