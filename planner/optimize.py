"""Per-scene optimisation.

Two modes:

- :class:`ControlOptimizer` optimises the control sequence itself. Controls
  are ``tanh(z)`` of free variables ``z`` (so the limits hold without
  projection). Each iteration takes a damped Newton step on every scene of the
  batch at once: the exact Hessian of the cost in ``z`` (``(B, 2T, 2T)``, by
  forward-over-reverse autodiff) is made positive definite by replacing its
  eigenvalues with ``max(|lambda|, damping)`` (a saddle-free Newton step), and
  a few step lengths are tried per scene, keeping the best that lowers the
  cost. Damping shrinks after success and grows after failure. Measured here
  against plain Adam on the controls: Adam (lr 0.05) is still ~19% above the
  reference after 25 iterations (``rnnplan bench`` measures how many this takes).
  ``pnewton`` works on the controls themselves, held in [-1, 1] by projection:
  many optima lie on the control limits (full braking, full lock), which in
  ``z`` lie at infinity, where ``tanh``'s vanishing slope makes every method
  crawl. It holds the controls at a bound whose gradient points outward and
  takes the same saddle-free Newton step in the others (projected Newton,
  Bertsekas 1982). The two can share one batch, row by row
  (``optimize(projected=)``, :func:`multistart`'s ``methods``, :func:`mixed`).
- :func:`finetune` is the paper's mode: "the model solely as an optimiser over
  a single set of states" — Adam on the network's weights, on one scene,
  until the cost stops improving.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass

import torch
from torch import Tensor
from torch.func import hessian, vmap

from planner.config import PlannerConfig
from planner.model import PlannerNet, plan_cost
from planner.scene import Scene

# step lengths the line search tries in order: 1, 0.5, 0.25, 0.1, then 4x shorter each until below 1e-6
_STEPS = (1.0, 0.5, 0.25, 0.1) + tuple(0.1 / 4 ** k for k in range(1, 10))
_ZMAX = 0.999
_AT_BOUND = 1e-6  # a control this close to -1 or 1 is on the bound (pnewton)
METHODS = ("newton", "pnewton", "lbfgs")
# Newton's eigenvalue floor, relative to the largest |eigenvalue|: at the start and at its smallest
_DAMP0, _DAMP_MIN = 1e-3, 1e-6
_DAMP_MAX = 1e3  # ... and at its largest (after failed steps)


@dataclass
class OptResult:
    controls: Tensor      # (B, T, 2) in [-1, 1]
    cost: Tensor          # (B,) final cost
    history: Tensor       # (iters + 1, B) cost after each iteration (row 0: the start)
    iterations: int


def _cost_fn(cfg: PlannerConfig):
    def single(z: Tensor, box: Tensor, *scene_tensors: Tensor) -> Tensor:
        scene = Scene.unchecked(*[t[None] for t in scene_tensors])
        return plan_cost(scene, _controls(z[None], box[None]).reshape(1, -1, 2), cfg)["total"][0]
    return single


def _controls(z: Tensor, box: Tensor) -> Tensor:
    """The controls of the free variables ``z (B, 2T)``: ``z`` itself in the rows where ``box (B,)``
    (``pnewton``, kept in [-1, 1]), ``tanh(z)`` in the others."""
    return torch.where(box[:, None], z, torch.tanh(z))


# (e0, decay) of :meth:`ControlOptimizer._smoothed`: with two starts (the network's plan and the
# lattice's, :func:`multistart`) 1.0 / 0.75 took the fewest median iterations to within 2 % both on
# the 30 bench scenes (23; 0.7: 31, 0.8: 26, 0.85: 28; e0 0.5: 24, 2.0: 35) and on 30 others (17;
# 16-20 for decays 0.7-0.85). Stop 25 chose 0.85 from the network's start alone.
CONTINUATION = (1.0, 0.75)


class ControlOptimizer:
    """Batched control-sequence optimiser (see module docstring).

    ``method``: ``newton`` (saddle-free damped Newton, exact Hessian; fastest
    per iteration count, ~60 gradient evaluations per iteration) or ``lbfgs``
    (batched limited-memory BFGS with a per-scene backtracking line search;
    one gradient per iteration, for large batches).
    ``plan(scene, init)`` returns controls ``(B, T, 2)``; ``init`` is a warm
    start ``(B, T, 2)`` in [-1, 1] (``None``: zeros, i.e. hold speed, straight).
    """

    def __init__(self, cfg: PlannerConfig, iterations: int = 25, tol: float = 1e-7, method: str = "newton",
                 memory: int = 10, continuation: tuple[float, float] | None = None, freeze: bool = False):
        if method not in METHODS:
            raise ValueError(f"unknown optimiser method {method!r}: expected one of {', '.join(METHODS)}")
        if continuation is not None and method == "lbfgs":
            raise ValueError("continuation needs a Newton method (L-BFGS's curvature pairs span one cost)")
        if freeze and (method == "lbfgs" or continuation is not None):
            raise ValueError("freeze needs a Newton method without continuation")
        self.cfg = cfg
        self.iterations = iterations
        self.tol = tol
        self.method = method
        self.memory = memory
        self.box = method == "pnewton"  # the default of every row; optimize(projected=) sets them per row
        self._box = torch.zeros(0, dtype=torch.bool)  # (B,) the current run's rows
        # (e0, decay): iteration i steps on the cost with its smooth |x| widened to
        # max(e, e0 * decay^i) (:meth:`_smoothed`); None: the cost itself throughout
        self.continuation = continuation
        # freeze (Newton methods): a row whose step failed at the largest damping takes no more steps,
        # so its Hessian (most of an iteration's time) is no longer computed. Exact: a failed step
        # leaves z, the gradient and the Hessian as they were and only raises the damping, so at its
        # cap every later step is the same failed one. Why: projected Newton's rows stop improving
        # anywhere between ~20 and ~250 iterations (30 rows of 10 synthetic scenes), and the
        # open-loop reference runs 400 on every row (those 30 rows, 250 iterations: 129 -> 60 s, same costs)
        self.freeze = freeze
        self._now = cfg  # the cost the current iteration steps on
        self._hess_of = {}

    def _hess(self, z: Tensor, *scene_tensors: Tensor) -> Tensor:
        e = self._now.cost.abs_smoothing
        if e not in self._hess_of:
            self._hess_of[e] = vmap(hessian(_cost_fn(self._now)))
        return self._hess_of[e](z, *scene_tensors)

    def _smoothed(self, it: int) -> PlannerConfig:
        """The cost iteration ``it`` steps on. Why: the cross-track, heading and speed terms are
        absolute values, whose smoothed kinks (curvature 1/e = 1000 at 0) confine a Newton step
        to ~e near every step where a term crosses 0, so the exact cost converges in hundreds of
        iterations; a wider kink that narrows back to the cost's own (continuation) reaches the
        same basin's optimum in tens (measured: ``rnnplan bench``, README "Speed")."""
        if self.continuation is None:
            return self.cfg
        e0, decay = self.continuation
        e = max(self.cfg.cost.abs_smoothing, e0 * decay ** it)
        return dataclasses.replace(self.cfg, cost=dataclasses.replace(self.cfg.cost, abs_smoothing=e))

    def plan(self, scene: Scene, init: Tensor | None = None) -> Tensor:
        return self.optimize(scene, init).controls

    def _total(self, z: Tensor, scene: Scene) -> Tensor:
        """Total cost ``(B,)`` of the free variables ``z (B, 2T)``."""
        return plan_cost(scene, _controls(z, self._box).reshape(z.shape[0], -1, 2), self._now)["total"]

    def _value_grad(self, z: Tensor, scene: Scene) -> tuple[Tensor, Tensor]:
        with torch.enable_grad():
            zz = z.detach().requires_grad_(True)
            f = self._total(zz, scene)
            (g,) = torch.autograd.grad(f.sum(), zz)
        return f.detach(), g

    def _f(self, z: Tensor, scene: Scene) -> Tensor:
        with torch.no_grad():
            return self._total(z, scene)

    def optimize(self, scene: Scene, init: Tensor | None = None, iterations: int | None = None,
                 target: Tensor | None = None, groups: int = 1, projected: Tensor | None = None) -> OptResult:
        """Run up to ``iterations`` steps; stop early when every scene has converged
        (relative improvement below ``tol``) or, with ``target (B,)``, reached it.

        ``groups`` G > 1: the batch is G copies of ``B / G`` scenes (:func:`multistart`),
        and a scene counts as having reached ``target`` once any of its copies has.
        ``projected (B,)`` bool (Newton methods): the rows optimised by projected Newton on the
        controls (the others in ``tanh`` space); default: every row as ``method`` says."""
        iters = self.iterations if iterations is None else iterations
        b, t = scene.batch, self.cfg.dynamics.horizon
        if projected is not None and self.method == "lbfgs":
            raise ValueError("projected rows need a Newton method")
        self._box = torch.full((b,), self.box) if projected is None else projected.reshape(b).to(torch.bool)
        if init is None:
            z = torch.zeros(b, t * 2)
        else:
            u = init.reshape(b, t * 2)
            z = torch.where(self._box[:, None], u.clamp(-1.0, 1.0), torch.atanh(u.clamp(-_ZMAX, _ZMAX)))
        step = self._lbfgs_step if self.method == "lbfgs" else self._newton_step
        cont = self.continuation is not None
        self._now = self.cfg
        f, g = self._value_grad(z, scene)
        history = [f.clone()]
        best_f, best_z = f, z  # under continuation: the best iterate so far
        st = {"damp": torch.full((b,), _DAMP0), "S": [], "Y": []}
        fails = torch.zeros(b, dtype=torch.long)  # consecutive iterations without progress
        frozen = torch.zeros(b, dtype=torch.bool)  # freeze: the rows that take no more steps
        done = 0
        for it in range(iters):
            if cont:  # step on this iteration's smoothed cost; record the cost itself
                self._now = self._smoothed(it)
                f_s, g = self._value_grad(z, scene)
                z_new, f_new_s = step(z, f_s, g, scene, st)
                improved = f_new_s < f_s
                self._now = self.cfg
                f_new = self._f(z_new, scene)
                g_new = g
            elif self.freeze:
                at_cap = st["damp"] >= _DAMP_MAX
                z_new, f_new = (self._step_rows(step, ~frozen, z, f, g, scene, st) if bool(frozen.any())
                                else step(z, f, g, scene, st))
                improved = f_new < f
                frozen = frozen | (~improved & at_cap)
                g_new = self._value_grad(z_new, scene)[1] if it + 1 < iters else g
            else:
                z_new, f_new = step(z, f, g, scene, st)
                improved = f_new < f
                # the next iteration's gradient (not needed after the last one)
                g_new = self._value_grad(z_new, scene)[1] if it + 1 < iters else g
            rel = (f - f_new) / f.abs().clamp_min(1e-9)
            if self.method == "lbfgs":
                self._remember(st, z_new - z, g_new - g, improved)
            # a failed step raises the damping (Newton) or resets to the gradient (L-BFGS);
            # three in a row mean no step length helps any more
            fails = torch.where(improved, torch.zeros_like(fails), fails + 1)
            stalled = fails >= 3
            z, f, g = z_new, f_new, g_new
            history.append(f.clone())
            if cont:
                better = f < best_f
                best_f = torch.where(better, f, best_f)
                best_z = torch.where(better[:, None], z, best_z)
            done = it + 1
            if target is None:
                # under continuation the cost may rise while the smoothing narrows: not converged
                conv = stalled | (improved & (rel < self.tol) & (rel >= 0))
            else:
                conv = (f <= target).reshape(groups, -1).any(0).repeat(groups) | stalled
            if bool(conv.all()):
                break
        if cont:  # the cost itself is not monotone along a continuation path: the best iterate
            z, f = best_z, best_f
        return OptResult(_controls(z, self._box).reshape(b, t, 2), f, torch.stack(history), done)

    def _remember(self, st: dict, s_k: Tensor, y_k: Tensor, improved: Tensor) -> None:
        """L-BFGS memory: the newest ``(s, y)`` pair in, the oldest beyond ``memory`` out; a row whose step
        failed forgets its pairs (its next direction is the gradient)."""
        st["S"].append(s_k)
        st["Y"].append(y_k)
        if len(st["S"]) > self.memory:
            st["S"].pop(0)
            st["Y"].pop(0)
        stuck = ~improved
        if bool(stuck.any()):
            st["S"] = [torch.where(stuck[:, None], 0.0, x) for x in st["S"]]
            st["Y"] = [torch.where(stuck[:, None], 0.0, x) for x in st["Y"]]

    def _step_rows(self, step, rows: Tensor, z: Tensor, f: Tensor, g: Tensor, scene: Scene,
                   st: dict) -> tuple[Tensor, Tensor]:
        """``step`` (a Newton method's) on the rows ``rows (B,)`` bool only; the others keep ``z`` and ``f``."""
        idx = rows.nonzero()[:, 0]
        z_new, f_new = z.clone(), f.clone()
        if len(idx) == 0:
            return z_new, f_new
        box, damp = self._box, st["damp"]
        sub = {"damp": damp[idx], "S": [], "Y": []}
        self._box = box[idx]
        try:
            zs, fs = step(z[idx], f[idx], g[idx], Scene.unchecked(*(t[idx] for t in scene.tensors().values())), sub)
        finally:
            self._box = box
        z_new[idx], f_new[idx] = zs, fs
        st["damp"] = damp.index_put((idx,), sub["damp"])
        return z_new, f_new

    def _line_search(self, z: Tensor, f: Tensor, direction: Tensor, scene: Scene) -> tuple[Tensor, Tensor]:
        """Backtracking: each scene takes the first of :data:`_STEPS` that lowers its cost.

        The short lengths (to below 1e-6) are there because the cost is badly
        conditioned (a steering change moves every later position, so its
        gradient is ~50x the acceleration's), and a unit-length gradient step
        can raise the cost even at 1 % of its length. Stops as soon as every
        scene has a step; scenes without one keep ``z``.
        """
        best_f, best_z = f.clone(), z.clone()
        found = torch.zeros_like(f, dtype=torch.bool)
        for a in _STEPS:
            cand = z + a * direction
            # the projected path: a step that leaves the box ends on its face
            cand = torch.where(self._box[:, None], cand.clamp(-1.0, 1.0), cand)
            fc = self._f(cand, scene)
            take = (fc < best_f) & ~found
            best_f = torch.where(take, fc, best_f)
            best_z = torch.where(take[:, None], cand, best_z)
            found = found | take
            if bool(found.all()):
                break
        return best_z, best_f

    def _newton_step(self, z, f, g, scene, st):
        """Saddle-free damped Newton; with ``box`` (``pnewton``) projected onto [-1, 1] (Bertsekas
        1982): controls at a bound whose gradient pushes outward are held there (identity rows of
        the Hessian, no step), the step is taken in the others and the line search projects it."""
        h = self._hess(z, self._box, *tuple(scene.tensors().values()))
        h = 0.5 * (h + h.transpose(1, 2))
        box = bool(self._box.any())
        if box:
            active = self._box[:, None] & (((z <= -1.0 + _AT_BOUND) & (g > 0)) | ((z >= 1.0 - _AT_BOUND) & (g < 0)))
            free = (~active).to(z.dtype)
            h = h * free[:, :, None] * free[:, None, :] + torch.diag_embed(1.0 - free)
            g = g * free
        ev, vec = torch.linalg.eigh(h)
        scale = ev.abs().amax(-1).clamp_min(1e-8)
        ev_mod = torch.maximum(ev.abs(), (st["damp"] * scale)[:, None])
        direction = -(vec @ ((vec.transpose(1, 2) @ g[..., None])[..., 0] / ev_mod)[..., None])[..., 0]
        if box:
            direction = direction * free
        z_new, f_new = self._line_search(z, f, direction, scene)
        st["damp"] = torch.where(f_new < f, (st["damp"] / 3).clamp_min(_DAMP_MIN), (st["damp"] * 10).clamp_max(_DAMP_MAX))
        return z_new, f_new

    def _lbfgs_step(self, z, f, g, scene, st):
        q = g.clone()
        alphas = []
        pairs = list(zip(st["S"], st["Y"]))
        rhos = [1.0 / (y * s).sum(-1).where((y * s).sum(-1) > 1e-10, torch.full_like(f, math.inf)) for s, y in pairs]
        for (s, y), rho in zip(reversed(pairs), reversed(rhos)):
            a = rho * (s * q).sum(-1)
            alphas.append(a)
            q = q - a[:, None] * y
        if pairs:
            s, y = pairs[-1]
            sy, yy = (s * y).sum(-1), (y * y).sum(-1)
            gamma = torch.where(sy > 1e-10, sy / yy.clamp_min(1e-12), 1.0 / g.norm(dim=-1).clamp_min(1e-8))
        else:
            gamma = 1.0 / g.norm(dim=-1).clamp_min(1e-8)  # first step: unit-length gradient step
        r = gamma[:, None] * q
        for (s, y), rho, a in zip(pairs, rhos, reversed(alphas)):
            bcoef = rho * (y * r).sum(-1)
            r = r + s * (a - bcoef)[:, None]
        direction = -r
        # not a descent direction (curvature pairs gone bad): fall back to the gradient
        bad = (direction * g).sum(-1) >= 0
        direction = torch.where(bad[:, None], -g / g.norm(dim=-1, keepdim=True).clamp_min(1e-8), direction)
        return self._line_search(z, f, direction, scene)


def multistart(opt: ControlOptimizer, scene: Scene, inits: list[Tensor | None], iterations: int | None = None,
               target: Tensor | None = None, methods: list[str] | None = None) -> OptResult:
    """``opt`` run from several starts at once, each scene keeping its best.

    ``inits``: ``S`` warm starts ``(B, T, 2)`` or None (zeros). The ``S x B``
    problems run as one batch, so an iteration advances every start; the
    result's ``cost`` and ``history (iters + 1, B)`` are the best over the
    starts after each iteration, its ``controls`` the best start's. With
    ``target (B,)`` a scene's starts stop once any of them reached it.
    ``methods``: per start ``newton`` or ``pnewton`` (``opt`` a Newton method;
    default: ``opt.method`` for every start).
    Why: the cost has separate local minima (pass an object left or right,
    brake or swerve), and a warm start from the network settles in the
    network's basin; a second start costs one more batch row, not more
    iterations. Measured (stop 26, README "Speed"): with the continuation,
    the lattice planner's plan (its cheapest candidate without a violation)
    as the second start takes the median iterations to within 2 % from 37
    to 17 on 30 synthetic scenes
    (on the bench's 30 from 31, the network alone at decay 0.85, to 23);
    zeros as a second start add nothing. Stop 27: a third row, the network's
    start under projected Newton (which ends lower than Newton in ``tanh``
    space on about half the scenes: many optima hold a control at its
    limit), 23.5 -> 21.5 on the bench's 30 and 17.5 -> 16 on the other 30
    (:func:`mixed`).
    """
    b, t = scene.batch, opt.cfg.dynamics.horizon
    s = len(inits)
    if methods is not None:
        if len(methods) != s or any(m not in ("newton", "pnewton") for m in methods):
            raise ValueError(f"methods: one of newton/pnewton per start, got {methods!r} for {s} starts")
    init = torch.cat([torch.zeros(b, t, 2) if u is None else u.reshape(b, t, 2) for u in inits])
    tgt = None if target is None else target.repeat(s)
    proj = None if methods is None else torch.tensor([m == "pnewton" for m in methods]).repeat_interleave(b)
    res = opt.optimize(Scene.cat([scene] * s) if s > 1 else scene, init, iterations, tgt, groups=s, projected=proj)
    cost = res.cost.reshape(s, b)
    best = cost.argmin(0)  # (B,)
    controls = res.controls.reshape(s, b, t, 2)[best, torch.arange(b)]
    history = res.history.reshape(-1, s, b).amin(1)
    return OptResult(controls, cost.amin(0), history, res.iterations)


def best_of(results: list[OptResult]) -> tuple[Tensor, Tensor]:
    """Per scene, the lowest-cost run of ``results`` (same scenes): ``(controls (B, T, 2), cost (B,))``;
    on ties the earlier run is kept."""
    u, c = results[0].controls, results[0].cost
    for r in results[1:]:
        better = r.cost < c
        u = torch.where(better[:, None, None], r.controls, u)
        c = torch.where(better, r.cost, c)
    return u, c


# the starts of :func:`mixed`: (which plan, method)
MIXED = (("network", "newton"), ("lattice", "newton"), ("network", "pnewton"))


def mixed(opt: ControlOptimizer, scene: Scene, network: Tensor, lattice: Tensor, iterations: int | None = None,
          target: Tensor | None = None) -> OptResult:
    """:func:`multistart` from the starts of :data:`MIXED`: the network's plan ``(B, T, 2)`` and the
    lattice planner's ``(B, T, 2)`` under Newton in ``tanh`` space, the network's also under projected
    Newton; ``opt`` a Newton method (its ``method`` is overridden per start), best with the continuation."""
    plans = {"network": network, "lattice": lattice}
    return multistart(opt, scene, [plans[p] for p, _ in MIXED], iterations, target, methods=[m for _, m in MIXED])


def reference_cost(scene: Scene, net: PlannerNet | None, cfg: PlannerConfig, iterations: int = 400,
                   methods: tuple[str, ...] = ("newton", "pnewton")) -> Tensor:
    """Per-scene reference: the lowest cost of a cold-started and a network-warm-started
    ``iterations``-step control optimisation with each of ``methods``. ``-> (B,)``.

    Both Newton variants by default: neither finds the lower cost on every scene
    (projected Newton on 16 of 30 bench scenes, Newton in tanh space on the rest)."""
    inits = [None] + ([net.plan(scene)] if net is not None else [])
    costs = [ControlOptimizer(cfg, iterations=iterations, tol=1e-9, method=m).optimize(scene, init).cost
             for m in methods for init in inits]
    return torch.stack(costs).amin(0)


@dataclass
class FinetuneResult:
    controls: Tensor        # (1, T, 2)
    cost_history: list[float]
    iterations: int         # iterations until converged (or the cap)
    converged: bool


def finetune(net: PlannerNet, scene: Scene, max_iterations: int = 1000, lr: float = 1e-4,
             window: int = 20, rel_tol: float = 1e-3) -> FinetuneResult:
    """The paper's per-scene mode: Adam on a *copy* of the network's weights, one scene.

    Converged when the best cost of the last ``window`` iterations improves on
    the best before them by less than ``rel_tol`` (relative).
    """
    if scene.batch != 1:
        raise ValueError(f"finetune takes one scene, got a batch of {scene.batch}")
    work = copy.deepcopy(net).train()
    opt = torch.optim.Adam(work.parameters(), lr=lr)
    hist: list[float] = []
    best_u, best = None, math.inf
    converged = False
    for it in range(max_iterations):
        u = work(scene)
        c = plan_cost(scene, u, net.cfg)["total"].sum()
        val = float(c.detach())
        hist.append(val)
        if val < best:
            best, best_u = val, u.detach().clone()
        if it >= 2 * window:
            before = min(hist[: -window])
            recent = min(hist[-window:])
            if before - recent < rel_tol * abs(before):
                converged = True
                break
        opt.zero_grad(set_to_none=True)
        c.backward()
        opt.step()
    return FinetuneResult(best_u, hist, len(hist), converged)
