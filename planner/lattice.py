"""The ``lattice`` baseline: a rule-based sampling planner in the spirit of PDM-Closed.

For every scene it builds ``C = (len(speeds) + emergency_brake) * len(offsets)``
shift candidates plus ``len(return_speeds) * (len(offsets) - 1)`` pass-and-return
ones, and executes the best:

- **Paths.** The target centerline, resampled densely from the ego's foot on
  it, shifted along its normals by each lateral offset [m]. The shift blends
  (smoothstep in arc length) from the ego's current signed offset to the
  target offset over ``blend_share`` of the distance the horizon covers at
  ``max(|v0|, vd)`` (at least ``blend_min``), so lane changes are smooth.
  A pass-and-return candidate blends back to the target centerline, over the
  same distance, from ``return_gap`` past the last object point that blocks
  the target lane (ahead, within the ego's half width plus the object radius
  and margin). Without them the lattice only ever compares "stay in the next
  lane for the whole horizon" with "stop behind it", and the t-weighted cost
  prefers stopping; a return before the horizon's heavily weighted end does not.
- **Tracking.** Pure pursuit on the rear axle: lookahead
  ``ld = lookahead_min + lookahead_time * |v|`` along the path beyond the
  nearest path point, steering ``atan(2 L sin(alpha) / d)`` (``d`` the distance
  to the lookahead point), clipped to ``MAX_STEER``. Speed: a P controller
  ``gain * (v_target - v)`` to ``fraction * vd`` (the emergency brake: full
  braking to standstill), clipped to ``max_accel``. With ``stop_decel > 0`` the
  speed command is also capped so the ego stops ``stop_buffer`` short of the
  hard-collision zone of the first object on the candidate's path (the IDM
  leading-agent role in PDM-Closed): ``v_cmd = min(v_target, sqrt(2 b gap))``,
  and it brakes at ``v^2 / (2 gap)`` once that exceeds ``b``.
- **Rollout.** :func:`planner.dynamics.step` with the configured model and
  ``dt``, batched over ``B * C``; a Python loop over the ``T`` steps only. The
  recorded controls are ``accel / max_accel`` and ``steer / MAX_STEER``, so
  :func:`planner.dynamics.rollout` of them reproduces the trajectory.
- **Scoring.** Hard collision: at some step the ego box is within
  ``object_radius + margin`` of a valid object point (object points stand for
  a vehicle's long axis, so the radius stands for its half width). Drivable
  area: a box corner more than ``offroad_tolerance`` outside the left or right
  boundary, measured exactly as :func:`planner.cost.boundary_term` measures it,
  and further out than at the start (an ego that starts with a corner off the
  road is judged by whether a candidate makes that worse). Then the training
  cost (the terms of :func:`planner.cost.evaluate` with ``cfg.cost``).
  Best: the lowest-cost candidate without a violation; if every candidate has
  one, the one whose first violation comes latest (ties: lowest cost).

Limitations: the lattice only drives forward (speeds >= 0, no reverse
candidates): a start pointing more than ~90 degrees away from the road can
only turn back forwards, which on a narrow road usually leaves it (every
candidate violates, and the latest first violation wins). The stop rule
measures progress by the nearest path point, so it is exact only while the ego
follows its path. Plan in one torch thread: the ops are small.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
from torch import Tensor

from planner import geometry
from planner.config import ConfigError, PlannerConfig, _positive, fld
from planner.cost import boundary_term, step_terms, weighted_steps
from planner.dynamics import MAX_SPEED, MAX_STEER, box_center, initial_state, step
from planner.protocol import BasePlanner
from planner.scene import Scene

_BACK = 1.0  # the dense path starts this far behind the ego's foot on the centerline [m]


@dataclass(frozen=True)
class LatticeConfig:
    speeds: tuple = fld((0.0, 0.25, 0.5, 0.75, 1.0), "target speeds as fractions of vd")
    emergency_brake: bool = fld(True, "add a full-braking candidate for every offset")
    offsets: tuple = fld((0.0, 0.5, -0.5, 1.0, -1.0, 1.75, -1.75, 3.5, -3.5, 5.25, -5.25),
                         "lateral offsets from the target centerline, positive to the left [m]")
    blend_share: float = fld(0.3, "share of the horizon's distance over which the lateral offset is blended in")
    return_speeds: tuple = fld((0.5, 0.75, 1.0),
                               "speeds (fractions of vd) of the pass-and-return candidates: every nonzero offset, "
                               "back to the target centerline once past the objects that block it")
    side_hysteresis: float = fld(0.2, "closed loop: the other side's candidates must be this much cheaper "
                                      "(relative) to switch sides")
    near_blend_min: float = fld(5.0, "shortest blend distance when a blocking object is close ahead [m]")
    return_gap: float = fld(6.0, "pass-and-return: start back this far past the last blocking object point [m]")
    blend_min: float = fld(10.0, "shortest blend distance (low speeds) [m]")
    lookahead_time: float = fld(0.8, "pure-pursuit lookahead per unit speed [s]")
    lookahead_min: float = fld(4.0, "pure-pursuit lookahead at standstill [m]")
    speed_gain: float = fld(1.0, "P gain of the speed controller [1/s]")
    stop_decel: float = fld(2.0, "deceleration for stopping before the first object on a candidate's path "
                                 "[m/s^2]; 0: no stopping, a plain P controller to the target speed")
    stop_buffer: float = fld(1.0, "stop this far before the hard-collision zone [m]")
    margin: float = fld(0.5, "hard collision: ego box closer than object_radius + margin to an object point [m]")
    object_radius: float = fld(1.0, "extent an object point stands for (half a vehicle's width) [m]")
    offroad_tolerance: float = fld(0.0, "a box corner may be this far outside a boundary [m]")
    path_spacing: float = fld(0.5, "spacing of the dense candidate paths [m]")

    def validate(self) -> None:
        if not self.speeds or any(not 0.0 <= f <= 2.0 for f in self.speeds):
            raise ConfigError(f"lattice.speeds={self.speeds}: need at least one fraction in [0, 2]")
        if not self.offsets or any(not math.isfinite(o) for o in self.offsets):
            raise ConfigError(f"lattice.offsets={self.offsets}: need at least one finite offset")
        if not 0.0 < self.blend_share <= 1.0:
            raise ConfigError(f"lattice.blend_share={self.blend_share} must be in (0, 1]")
        _positive(self, "blend_min", "lookahead_min", "speed_gain", "path_spacing")
        for name in ("lookahead_time", "stop_decel", "stop_buffer", "margin", "object_radius", "offroad_tolerance"):
            if getattr(self, name) < 0:
                raise ConfigError(f"lattice.{name}={getattr(self, name)} must be >= 0")


@dataclass
class Candidates:
    """All candidates of a batch (``C`` per scene) and the choice among them.

    ``states (B, C, T, 4)``, ``controls (B, C, T, 2)`` in [-1, 1], ``paths (B, C, M, 2)``
    (the tracked reference paths), ``cost (B, C)``, ``collision``/``offroad (B, C)``
    bool (at any step), ``first_violation (B, C)`` (step index of the first
    violation, ``T`` if none), ``best (B,)``; per candidate ``speed (C,)`` (fraction
    of vd, NaN for the emergency brake), ``offset (C,) [m]``, ``brake (C,)`` bool.
    """

    states: Tensor
    controls: Tensor
    paths: Tensor
    cost: Tensor
    collision: Tensor
    offroad: Tensor
    first_violation: Tensor
    best: Tensor
    speed: Tensor
    offset: Tensor
    brake: Tensor

    @property
    def chosen(self) -> Tensor:
        """Controls of the chosen candidates ``(B, T, 2)``."""
        return self.controls[torch.arange(self.best.shape[0]), self.best]


class LatticePlanner(BasePlanner):
    """``plan(scene) -> (B, T, 2)`` controls in [-1, 1]; ``candidates(scene)`` for diagnostics."""

    def __init__(self, cfg: PlannerConfig, config: LatticeConfig = LatticeConfig()):
        config.validate()
        self.cfg = cfg
        self.config = config
        lc = config
        fractions = list(lc.speeds) + ([math.nan] if lc.emergency_brake else [])
        n_off = len(lc.offsets)
        self._speed = torch.tensor(fractions, dtype=torch.float32).repeat_interleave(n_off)
        self._offset = torch.tensor(lc.offsets, dtype=torch.float32).repeat(len(fractions))
        # pass-and-return: out to the offset, back to 0 beyond what blocks the target lane
        back = [o for o in lc.offsets if o != 0.0]
        self._speed = torch.cat((self._speed, torch.tensor(lc.return_speeds, dtype=torch.float32)
                                 .repeat_interleave(len(back))))
        self._offset = torch.cat((self._offset, torch.tensor(back, dtype=torch.float32).repeat(len(lc.return_speeds))))
        self._returns = torch.arange(len(self._speed)) >= len(fractions) * n_off
        self._brake = torch.isnan(self._speed)
        dyn = cfg.dynamics
        if lc.speed_gain * dyn.dt > 1.0:
            raise ConfigError(f"lattice.speed_gain={lc.speed_gain} overshoots the target speed at dt={dyn.dt}: "
                              f"need speed_gain * dt <= 1")
        self._gain = torch.where(self._brake, 1.0 / dyn.dt, lc.speed_gain)  # the brake: full braking to 0
        self._window = torch.arange(-2, int(math.ceil(MAX_SPEED * dyn.dt / lc.path_spacing)) + 3)
        reach = MAX_SPEED * (dyn.horizon * dyn.dt + lc.lookahead_time) + lc.lookahead_min + 2 * _BACK
        self._m = int(math.ceil(reach / lc.path_spacing)) + 1
        self._side: Tensor | None = None

    @property
    def n_candidates(self) -> int:
        return self._speed.shape[0]

    def plan(self, scene: Scene) -> Tensor:
        """Controls ``(B, T, 2)`` of the best candidates.

        Consecutive calls with the same batch size are one closed loop: the
        side (sign of the lateral offset) chosen last time is kept unless the
        other side is ``side_hysteresis`` cheaper, since a symmetric choice
        (pass left or right) otherwise flips from step to step and the car
        goes neither way. :meth:`reset` forgets it (a new episode).
        """
        r = self.candidates(scene, self._side if self._side is not None and len(self._side) == scene.batch else None)
        self._side = torch.sign(r.offset[r.best])
        return r.chosen

    def reset(self) -> None:
        self._side = None

    @torch.inference_mode()
    def candidates(self, scene: Scene, side: Tensor | None = None) -> Candidates:
        """Every candidate, scored; ``side (B,)``: the side chosen before (see :meth:`plan`)."""
        b, c, t = scene.batch, self.n_candidates, self.cfg.dynamics.horizon
        paths, s_stop = self._paths(scene)                           # (B, C, M, 2), (B, C)
        traj, ctrl = self._rollout(scene, paths, s_stop)             # (B*C, T, 4), (B*C, T, 2)
        # score with the candidates as extra steps of each scene: (B, C*T) "steps"
        keep = scene.object_mask.any(0)                              # object slots used anywhere
        slim = Scene.unchecked(scene.state, scene.centerline, scene.left, scene.right,
                               scene.objects[:, keep], scene.object_mask[:, keep])
        flat = traj.reshape(b, c * t, 4)
        cost = self._cost(slim, flat).reshape(b, c, t).sum(-1)
        if side is not None:
            flip = (torch.sign(self._offset)[None] * side[:, None]) < 0
            cost = torch.where(flip, cost * (1.0 + self.config.side_hysteresis), cost)
        coll, off = (v.reshape(b, c, t) for v in self._violations(slim, flat))
        viol = coll | off
        first = torch.where(viol.any(-1), viol.float().argmax(-1), t)
        best = self._choose(cost, first)
        return Candidates(traj.reshape(b, c, t, 4), ctrl.reshape(b, c, t, 2), paths, cost, coll.any(-1),
                          off.any(-1), first, best, self._speed, self._offset, self._brake)

    def _choose(self, cost: Tensor, first: Tensor) -> Tensor:
        """The best candidate ``(B,)`` from ``cost (B, C)`` and the step of each one's first violation
        ``first (B, C)`` (``T``: clean): the cheapest of those whose first violation comes latest."""
        latest = first == first.max(1, keepdim=True).values
        return torch.where(latest, cost, torch.full_like(cost, math.inf)).argmin(1)

    def _rollout(self, scene: Scene, paths: Tensor, s_stop: Tensor, which: Tensor | None = None
                 ) -> tuple[Tensor, Tensor]:
        """Pure pursuit + speed control, one :func:`planner.dynamics.step` per planning step.

        ``which (C',)`` long: the candidates ``paths (B, C', M, 2)`` and ``s_stop (B, C')`` are
        (None: all). Per-candidate quantities are ``(B*C', 1)`` columns; path positions are
        indices into the dense paths (station ``index * path_spacing - _BACK``)."""
        lc, dyn, veh = self.config, self.cfg.dynamics, self.cfg.vehicle
        b, c, m, ds = scene.batch, paths.shape[1], self._m, lc.path_spacing
        speed, gain = (self._speed, self._gain) if which is None else (self._speed[which], self._gain[which])
        px, py = paths[..., 0].reshape(b * c, m), paths[..., 1].reshape(b * c, m)
        vd = scene.state[:, 2].clamp(0.0, MAX_SPEED)
        v_target = (speed[None] * vd[:, None]).nan_to_num(nan=0.0).clamp(max=MAX_SPEED).reshape(-1, 1)
        gain = gain.repeat(b)[:, None]
        s_stop = s_stop.reshape(-1, 1)
        # not skipped where no object is on a path (s_stop inf: the same controls): a data-dependent branch
        # would keep the default planner's step from compiling as one call
        stop_at = lc.stop_decel > 0
        # where the ego's index must stop: the first on-path object's hard-collision zone, minus the buffer
        limit = s_stop + _BACK - (veh.front_offset + lc.object_radius + lc.margin + lc.stop_buffer)
        two_b = 2.0 * lc.stop_decel
        x = initial_state(scene.state[:, 0], scene.state[:, 1]).repeat_interleave(c, 0)
        near = torch.full((b * c, 1), int(round(_BACK / ds)), dtype=torch.long)
        states, controls = [], []
        for _ in range(dyn.horizon):
            px0, py0, yaw, v = x[:, 0:1], x[:, 1:2], x[:, 2:3], x[:, 3:4]
            # nearest path point, searched in a window around the last one (the ego
            # moves at most max_speed * dt per step)
            idx = (near + self._window).clamp_(0, m - 1)
            d2 = (px.gather(1, idx) - px0).square_() + (py.gather(1, idx) - py0).square_()
            near = idx.gather(1, d2.argmin(-1, keepdim=True))
            ahead = (lc.lookahead_min / ds + (lc.lookahead_time / ds) * v.abs()).long()
            tgt = (near + ahead).clamp_(max=m - 1)
            dx, dy = px.gather(1, tgt) - px0, py.gather(1, tgt) - py0
            # 2 sin(alpha) / dist to the lookahead point, the pure-pursuit curvature
            curv = 2.0 * (torch.cos(yaw) * dy - torch.sin(yaw) * dx) / (dx * dx + dy * dy).clamp_min_(1e-2)
            if stop_at:
                gap = limit - near * ds
                a = gain * (torch.minimum(v_target, (two_b * gap.clamp_min(0.0)).sqrt_()) - v)
                # brake at v^2 / (2 gap) once that exceeds stop_decel, never past standstill
                need = torch.minimum(v.clamp_min(0.0).square() / (2.0 * gap.clamp_min(1e-3)), v / dyn.dt)
                a = torch.where(need > lc.stop_decel, torch.minimum(a, -need), a)
            else:
                a = gain * (v_target - v)
            a = a.clamp_(-dyn.max_accel, dyn.max_accel)
            steer = torch.atan(veh.wheelbase * curv)
            u = torch.cat((a / dyn.max_accel, (steer / MAX_STEER).clamp_(-1.0, 1.0)), 1)
            x = step(x, u, dyn, veh, dyn.dt)
            states.append(x)
            controls.append(u)
        return torch.stack(states, 1), torch.stack(controls, 1)

    def _cost(self, scene: Scene, states: Tensor) -> Tensor:
        """Weighted per-step cost ``(B, C*T)`` of the candidates laid end to end: the
        terms of :func:`planner.cost.evaluate`, each step weighted by its own t."""
        cc, t = self.cfg.cost, self.cfg.dynamics.horizon
        terms = step_terms(scene, states, cc, self.cfg.vehicle)
        return sum(weighted_steps(cc, terms, t, states, self.n_candidates).values())

    def _paths(self, scene: Scene, blend_in: bool = True) -> tuple[Tensor, Tensor]:
        """Offset paths ``(B, C, M, 2)`` and, per candidate, the station of the first
        object point on its path ``(B, C) [m]`` (from the ego's foot; inf if none).

        ``blend_in``: the offset blends in from the ego's own (what pure pursuit tracks);
        False: the path is at its offset from the start (a target for the network, which
        plans its own way there)."""
        lc, dyn, veh = self.config, self.cfg.dynamics, self.cfg.vehicle
        cl = scene.centerline
        pts = torch.cat((torch.zeros_like(scene.objects[:, :1]), scene.objects), 1)
        s, lat = geometry.stations(pts, cl)                                  # (B, 1 + k)
        s0, d0 = s[:, :1], lat[:, :1]                                # the ego's foot and offset
        dense = geometry.resample(cl, self._m, lc.path_spacing, start=s0[:, 0] - _BACK)   # (B, M, 2)
        tan = dense[:, 1:] - dense[:, :-1]
        tan = torch.cat((tan, tan[:, -1:]), 1)
        tan = tan / torch.linalg.vector_norm(tan, dim=-1, keepdim=True)
        normal = torch.stack((-tan[..., 1], tan[..., 0]), -1)
        reach = scene.state[:, 0].abs().maximum(scene.state[:, 2]) * (dyn.horizon * dyn.dt)
        blend = (lc.blend_share * reach).clamp_min(lc.blend_min)[:, None]           # (B, 1)

        s_obj = s[:, 1:] - s0                                        # (B, k)
        reach_lat = veh.width / 2 + lc.object_radius + lc.margin
        # the pass-and-return candidates head back once past every object point that blocks the target lane
        blocking = scene.object_mask & (lat[:, 1:].abs() < reach_lat) & (s_obj > 0)
        s_back = (s_obj.masked_fill(~blocking, -math.inf).max(-1).values + lc.return_gap).clamp_min(blend[:, 0])
        s_back = torch.where(self._returns[None], s_back[:, None], math.inf)[..., None]   # (B, C, 1)
        # out of the way before the first blocking point: a blend that is still under way
        # when the car gets there leaves every candidate on the object's path (all stop)
        first_block = s_obj.masked_fill(~blocking, math.inf).min(-1).values - veh.front_offset
        blend_out = torch.minimum(blend, first_block[:, None].clamp_min(lc.near_blend_min))

        def smooth(w: Tensor) -> Tensor:
            w = w.clamp(0.0, 1.0)
            return w * w * (3.0 - 2.0 * w)

        def offset_at(station: Tensor) -> Tensor:                   # (B, P) -> (B, C, P)
            out = smooth(station / blend_out)[:, None] if blend_in else 1.0
            home = smooth((station[:, None] - s_back) / blend[:, :, None])
            return (d0[:, :, None] + (self._offset[None, :, None] - d0[:, :, None]) * out
                    - self._offset[None, :, None] * home)

        station = torch.arange(self._m, dtype=cl.dtype) * lc.path_spacing - _BACK
        paths = dense[:, None] + offset_at(station[None].expand(scene.batch, -1))[..., None] * normal[:, None]
        on_path = (lat[:, None, 1:] - offset_at(s_obj)).abs() < reach_lat
        on_path = on_path & scene.object_mask[:, None] & (s_obj > 0)[:, None]
        return paths, s_obj[:, None].expand_as(on_path).masked_fill(~on_path, math.inf).min(-1).values

    def _violations(self, scene: Scene, traj: Tensor) -> tuple[Tensor, Tensor]:
        """Hard collision and drivable-area violation at each of the ``(B, P)`` states, bool.

        Off-road means a box corner more than ``offroad_tolerance`` outside a boundary
        *and* further out than at the start, so an ego that starts with a corner off
        the road is judged by whether a candidate makes it worse."""
        lc, veh = self.config, self.cfg.vehicle
        x0 = initial_state(scene.state[:, 0], scene.state[:, 1])[:, None]
        states = torch.cat((x0, traj), 1)                             # (B, 1 + P, 4)
        yaw = states[..., 2]
        d_obj = geometry.point_box_distance(scene.objects[:, None], box_center(traj, veh), yaw[:, 1:],
                                            veh.length, veh.width)
        coll = ((d_obj < lc.object_radius + lc.margin) & scene.object_mask[:, None]).any(-1)
        cl = scene.centerline
        lat, seg = geometry.project(states[..., :2], cl, extend_ends=True)
        rel_yaw = yaw - geometry.segment_headings(cl).gather(-1, seg)
        # the hinge boundary_term with margin -tol is > 0 exactly where a corner is more than tol outside,
        # and grows with how far
        edge = dataclasses.replace(self.cfg.cost, boundary_margin=-lc.offroad_tolerance)
        out = boundary_term(scene, lat, seg, rel_yaw, edge, veh)
        return coll, out[:, 1:] > out[:, :1] + 1e-6
