"""The ``default`` planner: the network proposes one plan per explicit mode, an exact judge chooses.

Why: the network alone plans in one basin of the cost. Where a car stands in
its lane inside the stopping distance it brakes into it or off the road, while
passing left or right is right; 74 % of its excess cost over the optimum and 6
of its 7 contact plans in 100 open-loop scenes were such wrong manoeuvre
choices (``docs/history.md``). So the manoeuvre is made explicit and the
network only drives it:

- **Modes.** A mode is a lateral target and a speed: the target centerline
  shifted by one of ``offsets`` [m] (blended in from the ego's own offset), or
  shifted out and back past what blocks the lane (pass-and-return), at a
  fraction of ``vd``. The paths are the lattice's (:meth:`LatticePlanner._paths`,
  the same geometry). The mode enters the network as its inputs: the mode's
  path resampled as the centerline and the mode's speed as ``vd``; the road
  boundaries and objects stay the real ones. All modes are one batched forward.
  The network was trained on the cost alone over random centerlines and
  speeds, which is each mode's own problem: no demonstrations.
- **Tracked plans.** For the modes of :data:`TRACKED` (the lane at ``vd``),
  also the lattice's own plan along the mode's path: pure pursuit and speed
  control (:meth:`LatticePlanner._rollout`), judged like the network's. It
  shares its mode's hold, so the loop may move between the two plans of
  one mode without the hysteresis margin, but not to another mode's.
- **Emergency stop.** For every offset a full-braking candidate, analytic:
  braking at the acceleration limit to standstill, steering as that offset's
  slowest network mode (:meth:`ModePlanner.emergency_stop`).
- **Comfort.** Every candidate's acceleration while driving forwards is
  capped at ``comfort_accel`` (2.3 m/s^2, under nuPlan's comfort limit of 2.4; the
  network's limit is the paper's 3) before it is judged.
- **Judge.** Every candidate rolled out once, exactly: hard contact (the ego
  box within ``object_radius + margin`` of an object point, or a time to
  collision under ``ttc``, nuPlan's 0.95 s) and every box corner inside the
  road at every step; the cheapest clean candidate by the
  planner's cost on the *real* Scene plus a cost-to-go (the plan's end speed
  and steering held 2 s more, charged the cost's speed and contact terms)
  wins; the mode chosen at the last plan is
  kept unless another clean one costs ``side_hysteresis`` (20 %) less (without
  it the loop alternated between two near-equal modes and their steering
  until it left the road); where none is clean, the emergency stop whose
  first violation comes latest.

Pure PyTorch on :class:`~planner.scene.Scene` batches; no simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from planner import cost as cost_mod
from planner import geometry
from planner.config import PlannerConfig
from planner.dynamics import box_center
from planner.lattice import _BACK, Candidates, LatticeConfig, LatticePlanner
from planner.model import repeated, trajectory
from planner.scene import BACK, Scene

# The modes of the shipped default planner: 5 lateral targets x 3 speeds, the 4 off-centre ones also
# as pass-and-return at 2 speeds, plus 5 emergency stops and one tracked plan: 29 candidates, 23 of them
# network plans.
# steps (of dynamics.dt) beyond the horizon whose speed error a candidate's end speed is charged for (2 s)
TO_GO_STEPS = 10
# the cost terms charged on those steps: the speed to make up and the contact the held end state drives into
TO_GO_TERMS = ("ve", "col")
# [s] the judge counts a time to collision under this as contact: nuPlan's TTC limit (0.95 s), the ego carried
# straight on at its speed and heading; without it the loop passed parked cars on spreewaldring's bends heading
# into them, clean by the box check (tuning seed 1: TTC met in 72 % of 50 episodes, 94 % with it)
TTC_S = 0.95
TTC_MOVING = 0.1  # [m/s] slower than this nothing is judged by its TTC (the metric's own threshold)
# [m/s^2] the most forward acceleration a candidate may plan: under nuPlan's comfort limit of 2.4, which the
# network's 3 m/s^2 starts broke in three of four episodes (held-out seed 3: 152 of 200)
COMFORT_ACCEL = 2.3
MODES = LatticeConfig(speeds=(0.0, 0.5, 1.0), offsets=(0.0, 1.75, -1.75, 3.5, -3.5), return_speeds=(0.75, 1.0))
# (offset [m], speed fraction) of the modes that also get the lattice's own tracked plan (pure pursuit and
# speed control along the mode's path) as a candidate beside the network's: on tight ramp loops every
# network plan brakes for the bend and, from a stand, backs up first, so the loop never got going there
# (held-out seed 3: 8 of spreewaldring's 50 episodes under 20 % of the reference progress; README)
TRACKED = ((0.0, 1.0),)


def judge(scene: Scene, traj: Tensor, planner: "ModePlanner") -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Every candidate of every scene rated exactly: ``traj (B * C, T, 4)`` (scene b's candidates in rows
    ``b * C ..``) -> ``cost (B, C)`` (the planner's cost on the real Scene), ``collision``/``offroad (B, C)``
    bool (the lattice's hard checks at any step: box within ``object_radius + margin`` of an object
    point; a corner outside a boundary and further out than at the start) and ``first (B, C)``, the step
    of each candidate's first violation (``T``: clean). One rollout, batched; no data-dependent shapes."""
    b, t = scene.batch, traj.shape[1]
    c = traj.shape[0] // b
    cfg = planner.cfg
    cost = cost_mod.evaluate(repeated(scene, c), traj, cfg.cost, cfg.vehicle)["total"].view(b, c)
    coll, off = (v.view(b, c, t) for v in planner._violations(scene, traj.reshape(b, c * t, 4)))
    viol = coll | off
    first = torch.where(viol.any(-1), viol.float().argmax(-1), t)
    return cost, coll.any(-1), off.any(-1), first


@dataclass(frozen=True)
class ModeInfo:
    """What the judge chose at one plan (batch 1): ``offset [m]``, ``speed`` (fraction of vd; NaN: the
    emergency stop), ``returns`` (a pass-and-return mode), ``clean`` (no violation over the horizon),
    ``cost`` (on the real Scene)."""

    offset: float
    speed: float
    returns: bool
    clean: bool
    cost: float
    tracked: bool = False


class ModePlanner(LatticePlanner):
    """``plan(scene) -> (B, T, 2)`` controls in [-1, 1]: the judged best of the network's mode plans.

    ``net_plan``: runs the network on a batch of Scenes -> ``(B, T, 2)`` (the closed loop passes the
    network's TorchScript path); ``cfg``: the vehicle, dynamics and the cost that judges (the
    network's, or an ablation's); ``modes``: the candidate set (:data:`MODES`); ``step``: this
    planner's batch-1 rollout and judge compiled as one call, ``scene -> (controls (1, C, T, 2), cost (1, C),
    first (1, C))`` (:class:`ModeStep`, :func:`planner.runtime.compiled.load_step`), or None; ``to_go``: planned
    steps of :meth:`cost_to_go` (0: none)."""

    def __init__(self, net_plan: Callable[[Scene], Tensor], cfg: PlannerConfig, modes: LatticeConfig = MODES,
                 step: Callable[[Scene], tuple[Tensor, Tensor, Tensor]] | None = None, to_go: int = TO_GO_STEPS,
                 tracked: tuple[tuple[float, float], ...] = TRACKED, ttc: float = TTC_S,
                 comfort_accel: float = COMFORT_ACCEL):
        super().__init__(cfg, modes)
        self.to_go, self.ttc, self.comfort_accel = to_go, ttc, comfort_accel
        self.net_plan = net_plan
        self.step = step
        self._held: Tensor | None = None   # (B,) the candidate chosen at the last plan
        # the tracked candidates come last, one per tracked mode, with that mode's offset, speed and gain;
        # each shares its mode's hold (``_group``), so the loop may move between the two plans of one mode
        c = self.n_candidates
        of = torch.tensor([self._mode_index(o, sp) for o, sp in tracked], dtype=torch.long)
        self._speed, self._offset, self._gain = (torch.cat((a, a[of])) for a in (self._speed, self._offset, self._gain))
        self._returns, self._brake = (torch.cat((a, torch.zeros(len(of), dtype=torch.bool))) for a in
                                      (self._returns, self._brake))
        self._track = torch.arange(c, c + len(of))
        self._group = torch.cat((torch.arange(c), of))
        self._net = ((~self._brake) & (torch.arange(self.n_candidates) < c)).nonzero()[:, 0]
        self._stop = self._brake.nonzero()[:, 0]
        # each emergency stop steers as the slowest network mode of its offset (not pass-and-return)
        slowest = []
        for i in self._stop.tolist():
            same = [j for j, k in enumerate(self._net.tolist())
                    if self._offset[k] == self._offset[i] and not self._returns[k]]
            if not same:
                raise ValueError(f"modes: the emergency stop at offset {float(self._offset[i])} m needs a "
                                 f"network mode of that offset")
            slowest.append(min(same, key=lambda j: float(self._speed[self._net[j]])))
        self._steer_from = torch.tensor(slowest, dtype=torch.long)
        self.last: ModeInfo | None = None

    def _violations(self, scene: Scene, traj: Tensor) -> tuple[Tensor, Tensor]:
        """The lattice's hard checks, with a time to collision under :attr:`ttc` [s] counted as contact.

        The ego box carried straight on along its heading at its speed for ``ttc`` seconds sweeps the box
        lengthened by ``|v| ttc`` in its direction of travel (nuPlan's TTC, exactly, for a box); contact is
        that box within ``object_radius`` of an object point. ``traj (B, P, 4)`` -> ``(B, P)`` bool twice."""
        coll, off = super()._violations(scene, traj)
        if self.ttc <= 0:
            return coll, off
        veh, lc = self.cfg.vehicle, self.config
        yaw, v = traj[..., 2], traj[..., 3]
        reach = v.abs() * self.ttc
        ahead = (0.5 * reach * torch.sign(v))[..., None] * torch.stack((torch.cos(yaw), torch.sin(yaw)), -1)
        d = geometry.point_box_distance(scene.objects[:, None], box_center(traj, veh) + ahead, yaw,
                                        veh.length + reach, veh.width)
        close = ((d < lc.object_radius) & scene.object_mask[:, None]).any(-1) & (v.abs() > TTC_MOVING)
        return coll | close, off

    def mode_scenes(self, scene: Scene, paths: Tensor) -> Scene:
        """The network's input for each of the network modes: ``paths (B, C', M, 2)`` (the lattice's dense
        mode paths, from ``_BACK`` behind the ego's foot) -> a ``(B * C')`` Scene, scene b's modes in rows
        ``b * C' ..``: the path resampled as the centerline (``scene.n_points`` at ``scene.spacing``, from
        ``planner.scene.BACK`` behind the foot), ``vd`` times the mode's speed fraction; all else as in ``scene``."""
        b, c = paths.shape[:2]
        sc = self.cfg.scene
        cl = geometry.resample(paths.flatten(0, 1), sc.n_points, sc.spacing, start=_BACK - BACK)
        state = scene.state.repeat_interleave(c, 0).clone()
        state[:, 2] = state[:, 2] * self._speed[self._net].repeat(b)
        rep = (t.repeat_interleave(c, 0) for t in (scene.left, scene.right, scene.objects, scene.object_mask))
        return Scene.unchecked(state, cl, *rep)

    def _paths(self, scene: Scene, blend_in: bool = False) -> tuple[Tensor, Tensor]:
        """The lattice's mode paths at their offset from the start (``blend_in=False``): the network
        is trained to reach any centerline from where it stands, and a path that starts at the ego's
        own offset reads as "stay here" at every re-plan, so the loop never gets over."""
        return super()._paths(scene, blend_in)

    def _rollout(self, scene: Scene, paths: Tensor, s_stop: Tensor, which: Tensor | None = None
                 ) -> tuple[Tensor, Tensor]:
        """The network's plans for its modes and the analytic stops, in candidate order -> ``(B*C, T, 4)``
        states and ``(B*C, T, 2)`` controls (the lattice's ``_rollout`` contract)."""
        b, c, t = scene.batch, self.n_candidates, self.cfg.dynamics.horizon
        inputs = self.mode_scenes(scene, paths[:, self._net])
        u_net = self.net_plan(inputs)                                           # (B * C', T, 2)
        x_net = trajectory(inputs, u_net, self.cfg)
        u_stop = self.emergency_stop(scene, u_net.view(b, -1, t, 2)[:, self._steer_from])
        x_stop = trajectory(Scene.unchecked(*(x.repeat_interleave(u_stop.shape[1], 0)
                                              for x in scene.tensors().values())), u_stop.flatten(0, 1), self.cfg)
        states = torch.empty(b, c, t, 4, dtype=x_net.dtype)
        controls = torch.empty(b, c, t, 2, dtype=u_net.dtype)
        states[:, self._net], controls[:, self._net] = x_net.view(b, -1, t, 4), u_net.view(b, -1, t, 2)
        states[:, self._stop], controls[:, self._stop] = x_stop.view(b, -1, t, 4), u_stop.view(b, -1, t, 2)
        if len(self._track):
            k = self._track
            x_tr, u_tr = super()._rollout(scene, paths[:, k], s_stop[:, k], k)   # the lattice's pure pursuit
            states[:, k], controls[:, k] = x_tr.view(b, -1, t, 4), u_tr.view(b, -1, t, 2)
        limit = self.comfort_accel / self.cfg.dynamics.max_accel
        if limit >= 1.0:
            return states.flatten(0, 1), controls.flatten(0, 1)
        # every candidate's acceleration capped at the comfort limit where it speeds the car up forwards (not
        # where it brakes a reversing car: the reverse-then-forward plans then back out too far; which steps
        # those are is read from the plan as proposed), and rolled out again, so that the judge rates what
        # the loop would drive
        v_before = torch.cat((scene.state[:, None, None, 0].expand(b, c, 1), states[..., :-1, 3]), -1)
        a = controls[..., 0]
        controls[..., 0] = torch.where(v_before >= 0, a.clamp(max=limit), a)
        return trajectory(repeated(scene, c), controls.flatten(0, 1), self.cfg), controls.flatten(0, 1)

    def _choose(self, cost: Tensor, first: Tensor) -> Tensor:
        """The cheapest clean candidate; where none is clean, the emergency stop whose first violation
        comes latest (ties: the cheapest): with every manoeuvre unsafe, braking is the one to own."""
        t = self.cfg.dynamics.horizon
        clean = first == t
        inf = torch.full_like(cost, math.inf)
        best = torch.where(clean, cost, inf).argmin(1)
        stop_first = torch.where(self._brake[None], first, -1)
        latest = self._brake[None] & (stop_first == stop_first.max(1, keepdim=True).values)
        fallback = torch.where(latest, cost, inf).argmin(1)
        return torch.where(clean.any(1), best, fallback)

    def emergency_stop(self, scene: Scene, steer_like: Tensor) -> Tensor:
        """Braking at the limit to standstill (never past it, either gear), steering as ``steer_like
        (B, S, T, 2)`` (a bicycle's path curvature does not depend on its speed, so the braking car
        keeps to the curve of that plan's start) -> controls ``(B, S, T, 2)``."""
        dyn = self.cfg.dynamics
        t = torch.arange(dyn.horizon + 1, dtype=scene.state.dtype)
        v0 = scene.state[:, 0:1]
        v = v0.sign() * (v0.abs() - dyn.max_accel * dyn.dt * t).clamp_min(0.0)            # (B, T + 1)
        accel = ((v[:, 1:] - v[:, :-1]) / (dyn.max_accel * dyn.dt)).clamp(-1.0, 1.0)
        return torch.stack((accel[:, None].expand_as(steer_like[..., 0]), steer_like[..., 1]), -1)

    @torch.inference_mode()
    def candidates(self, scene: Scene, held: Tensor | None = None) -> Candidates:
        """Every candidate, judged; ``held (B,)`` long: the candidate chosen at the last plan (-1: none)."""
        r = self._candidates(scene)
        r.cost = r.cost + self.cost_to_go(scene, r.controls)
        r.best = self._choose(self.held_cost(r.cost, held), r.first_violation)
        return r

    def cost_to_go(self, scene: Scene, controls: Tensor) -> Tensor:
        """What each candidate's end state costs beyond the horizon -> ``(B, C)``: the plan held for
        :attr:`to_go` more steps (its end speed and steering, no acceleration) and charged the cost's own
        speed and contact terms there, weighted as the cost would weigh those steps.

        ``controls (B, C, T, 2)``. Why: within one 6 s horizon, crawling behind a parked car costs less
        than the pass that ends beside it, so the loop crawled until passing was cheaper by the held
        mode's margin; a plan that ends slow has that speed to make up after the horizon, and one that
        ends fast short of a car (crawl now, speed up at the end) drives into it."""
        cfg = self.cfg
        b, c, t, _ = controls.shape
        if self.to_go <= 0:
            return torch.zeros(b, c, dtype=controls.dtype)
        hold = torch.stack((torch.zeros_like(controls[..., -1, 1]), controls[..., -1, 1]), -1)
        held = torch.cat((controls, hold[:, :, None].expand(b, c, self.to_go, 2)), 2).flatten(0, 1)
        many = repeated(scene, c)
        beyond = trajectory(many, held, cfg)[:, t:]                            # only the held steps are charged
        steps = cost_mod.weighted_steps(cfg.cost, cost_mod.step_terms(many, beyond, cfg.cost, cfg.vehicle),
                                        t + self.to_go, controls, after=t)
        total = sum(steps[k].sum(-1) for k in TO_GO_TERMS)
        return total.view(b, c)

    def _mode_index(self, offset: float, speed: float) -> int:
        """The candidate of the (not pass-and-return) network mode at ``offset`` [m] and ``speed`` (fraction)."""
        for i in range(self.n_candidates):
            if float(self._offset[i]) == offset and float(self._speed[i]) == speed and not bool(self._returns[i]):
                return i
        raise ValueError(f"tracked mode ({offset}, {speed}): no such mode in the mode set")

    def held_cost(self, cost: Tensor, held: Tensor | None) -> Tensor:
        """``cost (B, C)`` as the choice sees it: every candidate of another mode than the ``held (B,)`` one's
        (-1: none) ``side_hysteresis`` dearer, so another mode must be that much cheaper to take over."""
        if held is None:
            return cost
        group = self._group[held.clamp_min(0)]
        other = (self._group[None] != group[:, None]) & (held[:, None] >= 0)
        return torch.where(other, cost * (1.0 + self.config.side_hysteresis), cost)

    def info(self) -> dict:
        """The last batch-1 choice (:class:`ModeInfo`) as the loop records it."""
        if self.last is None:
            return {}
        i = self.last
        return {"mode_offset": i.offset, "mode_speed": i.speed, "mode_return": int(i.returns),
                "mode_clean": int(i.clean), "mode_tracked": int(i.tracked)}

    def _candidates(self, scene: Scene) -> Candidates:
        """Every candidate rolled out and judged; ``best`` without a held mode."""
        b, c, t = scene.batch, self.n_candidates, self.cfg.dynamics.horizon
        paths, s_stop = self._paths(scene)                                      # (B, C, M, 2), (B, C)
        traj, ctrl = self._rollout(scene, paths, s_stop)                        # (B*C, T, 4), (B*C, T, 2)
        cost, coll, off, first = judge(scene, traj, self)
        best = self._choose(cost, first)
        return Candidates(traj.view(b, c, t, 4), ctrl.view(b, c, t, 2), paths, cost, coll, off, first, best,
                          self._speed, self._offset, self._brake)

    def reset(self) -> None:
        self._held = None
        self.last = None

    def plan(self, scene: Scene) -> Tensor:
        """Controls ``(B, T, 2)`` of the judged best candidates; at batch 1 :attr:`last` says which.

        Consecutive calls with the same batch size are one closed loop: the mode chosen last is held
        (:meth:`held_cost`); :meth:`reset` forgets it. Batch 1 runs :attr:`step` (the rollout and the
        judge compiled as one call) where given."""
        held = self._held if self._held is not None and len(self._held) == scene.batch else None
        if self.step is not None and scene.batch == 1:
            controls, cost, first = self.step(scene)
        else:
            with torch.inference_mode():
                r = self._candidates(scene)
            controls, cost, first = r.controls, r.cost, r.first_violation
        cost = cost + self.cost_to_go(scene, controls)
        best = self._choose(self.held_cost(cost, held), first)
        self._held = best
        if scene.batch == 1:
            i = int(best[0])
            self.last = ModeInfo(float(self._offset[i]), float(self._speed[i]), bool(self._returns[i]),
                                 int(first[0, i]) == self.cfg.dynamics.horizon, float(cost[0, i]),
                                 bool((self._track == i).any()))
        return controls[torch.arange(scene.batch), best]

class ModeStep(torch.nn.Module):
    """The batch-1 rollout and judge of :class:`ModePlanner` with the network run eagerly inside, tensors
    in and out, for ahead-of-time compilation as one call: the Scene's tensors -> ``(controls (1, C, T, 2),
    cost (1, C), first (1, C))`` of every candidate; the choice (a few ops on ``C`` numbers, with the
    held mode) stays in Python, so a change to it needs no new library."""

    def __init__(self, net: torch.nn.Module, cfg: PlannerConfig, modes: LatticeConfig = MODES):
        super().__init__()
        self.net = net
        self.planner = ModePlanner(net, cfg, modes)

    def forward(self, state: Tensor, centerline: Tensor, left: Tensor, right: Tensor, objects: Tensor,
                object_mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        r = self.planner._candidates(Scene.unchecked(state, centerline, left, right, objects, object_mask))
        return r.controls, r.cost, r.first_violation
