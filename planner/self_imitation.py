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
``weight * mean((u_net - u_pool)^2)`` over a minibatch of the pool, each
scene weighted by how much cheaper the pool's plan is than the network's
current one (zero where it is not), so it never pulls the network away from
a plan the cost prefers (the rule of self-imitation learning, Oh et al. 2018). Still no
demonstrations: every target is a minimiser of the training cost, found by
the planner's own optimiser.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from planner.config import PlannerConfig, SyntheticConfig
from planner.lattice import LatticePlanner
from planner.model import PlannerNet, plan_cost
from planner.optimize import ControlOptimizer
from planner.scene import Scene
from planner.synthetic import generate

POOL_FORMAT = "rnnplan.imitation/1"


@dataclass
class Pool:
    scenes: Scene      # (P, ...) the pool's scenes
    controls: Tensor   # (P, T, 2) in [-1, 1]: the cheapest optimised plan
    cost: Tensor       # (P,) its cost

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
    def load(path: str | Path, meta: dict) -> "Pool | None":
        """The pool at ``path`` if it was built with ``meta``; None otherwise (rebuild it)."""
        try:
            d = torch.load(path, map_location="cpu", weights_only=True)
        except (OSError, RuntimeError, EOFError, pickle.UnpicklingError):
            return None
        if not isinstance(d, dict) or d.get("format") != POOL_FORMAT or d.get("meta") != meta:
            return None
        scenes = Scene(d["state"], d["centerline"], d["left"], d["right"], d["objects"], d["object_mask"])
        return Pool(scenes, d["controls"], d["cost"])

    def batch(self, size: int, seed: int) -> tuple[Scene, Tensor, Tensor]:
        """``size`` scenes drawn with replacement, seeded: ``(scenes, controls (size, T, 2), cost (size,))``."""
        idx = torch.randint(self.scenes.batch, (size,), generator=torch.Generator().manual_seed(seed))
        return self.scenes[idx], self.controls[idx], self.cost[idx]


def build_pool(net: PlannerNet, count: int, seed: int, syn: SyntheticConfig, iterations: int,
               chunk: int = 250, progress=None) -> Pool:
    """``count`` scenes from ``seed`` with their optimised plans (see module docstring).

    ``progress(n)``: called after each chunk of ``n`` scenes (a progress bar's update).
    Cost here: ~0.5 ms per scene, start and iteration (L-BFGS, 2 threads), so
    4,000 scenes at 200 iterations take ~11 min.
    """
    cfg: PlannerConfig = net.cfg
    scenes, _ = generate(count, seed, cfg, syn)
    lattice = LatticePlanner(cfg)
    opt = ControlOptimizer(cfg, iterations=iterations, tol=0.0, method="lbfgs")
    controls, costs = [], []
    for lo in range(0, count, chunk):
        sc = scenes[lo:lo + chunk]
        with torch.no_grad():
            starts = [net.plan(sc), lattice.plan(sc)]
        runs = [opt.optimize(sc, u) for u in starts]
        u, c = runs[0].controls, runs[0].cost
        for r in runs[1:]:
            better = r.cost < c
            u = torch.where(better[:, None, None], r.controls, u)
            c = torch.where(better, r.cost, c)
        controls.append(u)
        costs.append(c)
        if progress is not None:
            progress(sc.batch)
    return Pool(scenes, torch.cat(controls), torch.cat(costs))


def imitation_loss(net: PlannerNet, scenes: Scene, target: Tensor, target_cost: Tensor,
                   compiled: bool = False) -> tuple[Tensor, Tensor]:
    """Squared control error to ``target (B, T, 2)``, each scene weighted by how much cheaper the
    target is than the network's current plan: ``clamp(log(now / target_cost), 0, 1)``, so a plan
    the cost prefers to the target's is left alone and a target 1 % cheaper (often a flat
    direction the optimiser moved along, not another basin) barely pulls; a 2.7x cheaper one
    pulls fully. ``-> (loss, share of scenes with a positive weight)``."""
    u = net(scenes)
    with torch.no_grad():
        now = plan_cost(scenes, u.detach(), net.cfg, compiled)["total"]
        w = torch.log(now.clamp_min(1e-6) / target_cost.clamp_min(1e-6)).clamp(0.0, 1.0)
    err = (u - target).pow(2).mean((1, 2))
    return (err * w).mean(), (w > 0).to(u.dtype).mean()
