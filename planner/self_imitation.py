"""Self-imitation: the cost's own optimiser shows the network a cheaper basin.

Why: on the open-loop scenes the network's plan costs 1.87x the reference
on average (stop 27, README "Open loop"), and the excess is one habit: it
brakes for a vehicle ahead (speed error 40,000-60,000) where the control
optimiser keeps speed and swerves past (cross-track 5,000-10,000, some
collision cost). Both are local minima of the same cost, and the gradient of
the network's own rollout only ever descends into the one it is in.

A pool of synthetic scenes (seeded by the run's seed, never the evaluation
seeds) gets, once at the start of a run, the cheapest of two batched
L-BFGS runs on the cost: from the network's plan and from the lattice
planner's (which accelerates and passes). Each training step then adds
``weight * distance(u_net, u_pool)`` (squared control error, or the distance
between the rolled-out paths) over a minibatch of the pool, each
scene weighted by how much cheaper the pool's plan is than the network's
current one (zero where it is not), so it never pulls the network away from
a plan the cost prefers (the rule of self-imitation learning, Oh et al. 2018). Still no
demonstrations: every target is a minimiser of the training cost, found by
the planner's own optimiser.
"""

from __future__ import annotations

import dataclasses
import math
import pickle
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from planner.config import PlannerConfig, SyntheticConfig
from planner.lattice import LatticePlanner
from planner.model import PlannerNet, plan_cost, pre_tanh, repeated, trajectory
from planner.optimize import ControlOptimizer, best_of
from planner.scene import Scene
from planner.synthetic import generate

POOL_FORMAT = "rnnplan.imitation/1"


@dataclass
class Pool:
    scenes: Scene      # (P, ...) the pool's scenes
    controls: Tensor   # (P, T, 2) in [-1, 1]: the cheapest optimised plan
    cost: Tensor       # (P,) its cost
    clean: Tensor      # (P,) bool: that plan is free of contact and inside the boundaries (planner.openloop's tests)

    def save(self, path: str | Path, meta: dict) -> None:
        """Written atomically: a run killed while writing leaves no pool behind."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        torch.save({"format": POOL_FORMAT, "meta": meta, "state": self.scenes.state,
                    "centerline": self.scenes.centerline, "left": self.scenes.left, "right": self.scenes.right,
                    "objects": self.scenes.objects, "object_mask": self.scenes.object_mask,
                    "controls": self.controls, "cost": self.cost}, tmp)
        tmp.replace(path)

    @staticmethod
    def load(path: str | Path, meta: dict, cfg: PlannerConfig) -> "Pool | None":
        """The pool at ``path`` if it was built with ``meta``; None otherwise (rebuild it)."""
        try:
            d = torch.load(path, map_location="cpu", weights_only=True)
        except (OSError, RuntimeError, EOFError, pickle.UnpicklingError):
            return None
        if not isinstance(d, dict) or d.get("format") != POOL_FORMAT or d.get("meta") != meta:
            return None
        scenes = Scene(d["state"], d["centerline"], d["left"], d["right"], d["objects"], d["object_mask"])
        return Pool(scenes, d["controls"], d["cost"], _clean(scenes, d["controls"], cfg))

    def batch(self, size: int, seed: int, clean_only: bool = False) -> tuple[Scene, Tensor, Tensor]:
        """``size`` scenes drawn with replacement, seeded: ``(scenes, controls (size, T, 2), cost (size,))``;
        ``clean_only``: from the scenes whose plan is clean."""
        rows = self.clean.nonzero()[:, 0] if clean_only else torch.arange(self.scenes.batch)
        none = len(rows) == 0  # no clean plan at all: draw any, with an infinite cost, so none pulls
        rows = torch.arange(self.scenes.batch) if none else rows
        idx = rows[torch.randint(len(rows), (size,), generator=torch.Generator().manual_seed(seed))]
        cost = torch.full((size,), math.inf) if none else self.cost[idx]
        return self.scenes[idx], self.controls[idx], cost


def _clean(scenes: Scene, controls: Tensor, cfg: PlannerConfig) -> Tensor:
    from planner.openloop import contact, inside  # openloop's own tests, so "clean" means what its rates count

    states = trajectory(scenes, controls, cfg)
    return ~contact(scenes, states, cfg) & inside(scenes, states, cfg)


def reverse_start(scenes: Scene, horizon: int, steps: int, level: float = 0.9) -> Tensor:
    """A three-point-turn start ``(B, horizon, 2)`` in [-1, 1]: ``steps`` steps backing up at ``level``
    lock towards the side the ego is turned to (which turns it back towards the road's heading), then
    forward at the opposite lock.

    Why: from a standstill the steering turns nothing, so the gradient of a forward plan never points
    to backing up first; stop 33 found this start reaching the cheaper basin in reverse_then_forward
    (README "Training"). ``level`` < 1 keeps L-BFGS's ``tanh`` space finite.
    """
    side = torch.sign(scenes.state[:, 1])[:, None]                       # h0 > 0: turned left
    back = torch.arange(horizon, device=side.device)[None, :] < steps    # (1, T)
    accel = torch.where(back, -level, level).expand(scenes.batch, horizon)
    steer = torch.where(back, level * side, -level * side)
    return torch.stack((accel, steer), -1).to(scenes.state.dtype)


REVERSE_STEPS = (5, 10)  # the reversing starts' lengths (1 s, 2 s at the 0.2 s step)


def build_pool(net: PlannerNet, count: int, seed: int, syn: SyntheticConfig, iterations: int,
               chunk: int = 250, progress=None, margin: float = 0.0, reverse: bool = False) -> Pool:
    """``count`` scenes from ``seed`` with their optimised plans (see module docstring).

    ``reverse``: two more starts per scene, :func:`reverse_start` with :data:`REVERSE_STEPS`.

    ``margin`` [m]: the plans are optimised with the collision radius this much larger (their
    ``cost`` is still the training cost's). Why: the optimum passes an object as close as the
    cost allows; fitted to 0.0016 mean squared control error on 149 such plans, the network's
    own plans cost 40x theirs in collisions (stop 28, README "Training").

    ``progress(n)``: called after each chunk of ``n`` scenes (a progress bar's update).
    Cost here: ~0.4 ms per scene, start and iteration (L-BFGS, 2 threads; measured:
    1,500 scenes at 200 iterations in ~5 min).
    """
    cfg: PlannerConfig = net.cfg
    scenes, _ = generate(count, seed, cfg, syn)
    lattice = LatticePlanner(cfg)
    wide = dataclasses.replace(cfg, cost=dataclasses.replace(cfg.cost, collision_radius=cfg.cost.collision_radius
                                                             + margin))
    opt = ControlOptimizer(wide, iterations=iterations, tol=0.0, method="lbfgs")
    controls, costs = [], []
    for lo in range(0, count, chunk):
        sc = scenes[lo:lo + chunk]
        with torch.no_grad():
            starts = [net.plan(sc), lattice.plan(sc)]
            if reverse:
                starts += [reverse_start(sc, cfg.dynamics.horizon, k) for k in REVERSE_STEPS]
        u, c = best_of([opt.optimize(sc, u) for u in starts])
        controls.append(u)
        costs.append(c)
        if progress is not None:
            progress(sc.batch)
    u = torch.cat(controls)
    cost = torch.cat(costs) if not margin else plan_cost(scenes, u, cfg)["total"]
    return Pool(scenes, u, cost, _clean(scenes, u, cfg))


_TARGET_EDGE = 1e-2  # a target at full lock asks for atanh(0.99) = 2.65, not for ever larger pre-activations


def imitation_loss(net: PlannerNet, scenes: Scene, target: Tensor, target_cost: Tensor,
                   compiled: bool = False, space: str = "controls") -> tuple[Tensor, Tensor]:
    """The distance to ``target (B, T, 2)``: ``controls``, the mean squared control error; ``logits``, that of
    their atanh (the network's pre-tanh output: the pull reaches a control saturated at +-1, where the
    tanh's derivative, ~1e-5 there, starves a control-space error; stop 34, README "Training"); ``path``,
    the mean distance [m] between the two rolled-out rear-axle positions (an optimiser's controls
    jitter along directions the cost barely sees; its path does not). Each scene weighted by how much cheaper the
    target is than the network's current plan: ``clamp(log(now / target_cost), 0, 1)``, so a plan
    the cost prefers to the target's is left alone and a target 1 % cheaper (often a flat
    direction the optimiser moved along, not another basin) barely pulls; a 2.7x cheaper one
    pulls fully. With ``planner.model.hypotheses`` K > 1 the weight compares the target with the
    network's plan (the hypothesis it executes, :meth:`PlannerNet.choose`) and the pull reaches only the hypothesis nearest the
    target, so a three-point turn can become one hypothesis's plan without bending the others.
    ``-> (loss, share of scenes with a positive weight)``."""
    k = net.cfg.model.hypotheses
    props = net.proposals(scenes)                                   # (B, K, T, 2)
    with torch.no_grad():
        if k > 1:  # the plan the network executes: the hypothesis PlannerNet.choose picks
            cost = plan_cost(repeated(scenes, k), props.flatten(0, 1), net.cfg)["total"].view(-1, k)
            now = cost.gather(1, net.choose(scenes, cost)[:, None])[:, 0]
        else:
            now = plan_cost(scenes, props[:, 0], net.cfg, compiled)["total"]
        w = torch.log(now.clamp_min(1e-6) / target_cost.clamp_min(1e-6)).clamp(0.0, 1.0)
    goal = target[:, None]
    if space == "controls":
        err = (props - goal).pow(2).mean((2, 3))
    elif space == "logits":
        err = (pre_tanh(props) - pre_tanh(goal, _TARGET_EDGE)).pow(2).mean((2, 3))
    else:
        b = scenes.batch
        with torch.no_grad():
            path = trajectory(scenes, target, net.cfg)[:, None, :, :2]
        mine = trajectory(repeated(scenes, k), props.flatten(0, 1), net.cfg)[..., :2].view(b, k, -1, 2)
        err = (mine - path).norm(dim=-1).mean(-1)
    return (err.amin(1) * w).mean(), (w > 0).to(w.dtype).mean()
