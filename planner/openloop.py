"""Open-loop evaluation of a planner on fresh synthetic scenes.

The planner under test is a batched ``plan(scene) -> controls (B, T, 2)``: the
network alone (``rnn``), or any other (``rnnplan openloop --planner`` builds
``default`` and ``lattice``). Its figures, all printed by ``rnnplan openloop``
("the planner" below):

- ``cost_ratio_mean`` / ``cost_ratio_median`` / ``cost_ratio_p90``: the
  planner's plan cost / the reference cost, per scene. The reference
  (:func:`reference`) is the best of a 400-iteration projected Newton from
  three starts, zeros, the network's plan and the lattice's chosen plan, for
  every planner under test the same; it is not warm-started from the planner
  under test only (issue 40: a reference warm-started from the network
  rose with a better optimiser, and so did the network's ratio).
- ``plan_cost_mean``, ``net_cost_mean``, ``ref_cost_mean``: the mean costs of
  the planner's, the network's (always) and the reference's plans.
- ``keep_lane_final_cte_m`` / ``keep_lane_final_speed_err``: means over the
  lane-keeping subset (target lane = current lane, |h0| <= 15 deg, no object
  point in the target lane within 30 m ahead, |vd - v0| reachable at half the
  acceleration limit within the horizon) of the last step's cross-track error
  [m] and |v - vd| [m/s].
- ``keep_lane_ref_final_cte_m`` / ``keep_lane_ref_final_speed_err``: the
  same for the reference plan, since the subset's 30 m rule leaves vehicles
  in the lane beyond 30 m, which at 15 m/s lie inside the 90 m the horizon
  covers: the cost's own optimum brakes for them there.
- ``clear_lane_*``: the lane-keeping subset restricted to scenes whose target
  lane is free of objects for the whole horizon's reach
  (``max(v0, vd) * T * dt + 10 m``), the planner and the reference.
- ``contact_free_rate``: over scenes where the reference plan has no contact,
  the share where the planner's plan has none either. Contact: an object
  point within 1 m of the ego box (objects are points with a 1 m radius; the
  ego box is 4.5 x 1.8 m) at any planned step.
- ``inside_rate``: over scenes where the reference plan keeps all four box
  corners inside both boundaries at every step, the share where the
  planner's plan does too (exact corner-to-polyline test).
- ``steady_speed``: per desired speed ``vd`` (:data:`STEADY_VDS`), the speed
  the planner settles at on a free straight road (:func:`steady_speed`) [m/s]:
  a bias in how the network tracks ``vd`` that the cost ratio hides.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import torch
from torch import Tensor

from planner import geometry
from planner.config import PlannerConfig, SyntheticConfig
from planner.dynamics import box_center
from planner.model import PlannerNet, plan_cost, trajectory
from planner.lattice import LatticePlanner
from planner.optimize import ControlOptimizer, multistart
from planner.scene import Scene
from planner.synthetic import SceneInfo, generate

OBJECT_RADIUS = 1.0
STEADY_VDS = (2.0, 5.0, 8.0, 11.0, 14.0)  # [m/s] the desired speeds of the steady-speed probe
STEADY_SPAN, STEADY_N = 3.0, 61  # the probe's initial speeds: vd +- 3 m/s in 0.1 m/s steps


def clearance_steps(scene: Scene, states: Tensor, cfg: PlannerConfig) -> Tensor:
    """The least distance from a valid object point to the ego box at each of ``states (B, T, 4)``
    -> ``(B, T)`` [m] (inf without objects)."""
    veh = cfg.vehicle
    d = geometry.point_box_distance(scene.objects[:, None], box_center(states, veh), states[..., 2],
                                    veh.length, veh.width)
    return torch.where(scene.object_mask[:, None, :], d, torch.full_like(d, math.inf)).amin(-1)


def clearance(scene: Scene, states: Tensor, cfg: PlannerConfig) -> Tensor:
    """The least distance from a valid object point to the ego box over ``states (B, T, 4)`` -> ``(B,)`` [m]
    (inf without objects)."""
    return clearance_steps(scene, states, cfg).amin(-1)


def contact(scene: Scene, states: Tensor, cfg: PlannerConfig) -> Tensor:
    """Whether any object point comes within 1 m of the ego box. ``states (B, T, 4)`` -> ``(B,)`` bool."""
    return clearance(scene, states, cfg) < OBJECT_RADIUS


def inside_steps(scene: Scene, states: Tensor, cfg: PlannerConfig) -> Tensor:
    """Whether every box corner is inside both boundaries, at each of ``states (B, T, 4)`` -> ``(B, T)`` bool."""
    veh = cfg.vehicle
    corners = geometry.box_corners(box_center(states, veh), states[..., 2], veh.length, veh.width)
    flat = corners.flatten(1, 2)
    ok_left = geometry.signed_offset(flat, scene.left) <= 0
    ok_right = geometry.signed_offset(flat, scene.right) >= 0
    return (ok_left & ok_right).view(*corners.shape[:2], -1).all(-1)


def inside(scene: Scene, states: Tensor, cfg: PlannerConfig) -> Tensor:
    """Whether every box corner stays inside both boundaries at every step. ``-> (B,)`` bool."""
    return inside_steps(scene, states, cfg).all(-1)


def keep_lane_subset(scene: Scene, info: SceneInfo, cfg: PlannerConfig) -> Tensor:
    """The lane-keeping scenes (see module docstring). ``-> (B,)`` bool."""
    v0, h0, vd = scene.state.unbind(-1)
    reach = 0.5 * cfg.dynamics.max_accel * cfg.dynamics.dt * cfg.dynamics.horizon
    return ((info.target_lane == info.current_lane) & (h0.abs() <= math.radians(15)) & ~info.blocked_ahead
            & ((vd - v0).abs() <= reach))


def clear_lane_subset(scene: Scene, info: SceneInfo, cfg: PlannerConfig) -> Tensor:
    """Lane-keeping scenes whose target lane is free for the horizon's reach. ``-> (B,)`` bool."""
    v0, _, vd = scene.state.unbind(-1)
    reach = torch.maximum(v0.abs(), vd) * (cfg.dynamics.dt * cfg.dynamics.horizon) + 10.0
    return keep_lane_subset(scene, info, cfg) & (info.free_ahead > reach)


REF_STARTS = ("cold", "network", "lattice")


def reference(scene: Scene, net: PlannerNet, iterations: int = 400) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
    """The open-loop reference of every scene: the best of an ``iterations``-step projected Newton
    (:class:`ControlOptimizer`, ``pnewton``, rows frozen once stuck) from each of :data:`REF_STARTS`:
    zeros, the network's plan and the lattice planner's chosen plan (:class:`LatticePlanner`, default
    config, no side kept), run as one batch. The same for every planner under test.
    ``-> (controls (B, T, 2), cost (B,), starts)``, ``starts`` the start plans by name."""
    cfg = net.cfg
    starts = {"cold": torch.zeros(scene.batch, cfg.dynamics.horizon, 2), "network": net.plan(scene),
              "lattice": LatticePlanner(cfg).plan(scene)}
    opt = ControlOptimizer(cfg, iterations=iterations, tol=0.0, method="pnewton", freeze=True)
    r = multistart(opt, scene, [starts[k] for k in REF_STARTS])
    return r.controls, r.cost, starts


def evaluate(net: PlannerNet, count: int, seed: int, syn: SyntheticConfig | None = None,
             ref_iterations: int = 400, batch: int = 50, plan: Callable[[Scene], Tensor] | None = None,
             planner: str = "rnn") -> dict:
    """All open-loop figures of the planner under test on ``count`` scenes from ``seed``; a JSON-ready dict.

    ``plan``: the planner under test, ``scene (B) -> controls (B, T, 2)``, called once per ``batch``
    scenes (None: ``net.plan``, the network alone); ``planner``: its name for the record. The
    reference (:func:`reference`) does not depend on it. ``net_cost_mean`` is always the network's.
    """
    cfg = net.cfg
    syn = syn or SyntheticConfig()
    plan = plan or net.plan
    scene_all, info_all = generate(count, seed, cfg, syn)
    cols: dict[str, list[Tensor]] = {k: [] for k in ("plan", "net", "ref", "cte", "verr", "cte_ref", "verr_ref",
                                                     "keep", "clear", "c_plan", "c_ref", "i_plan", "i_ref")}
    for lo in range(0, count, batch):
        sl = slice(lo, min(count, lo + batch))
        scene = scene_all[sl]
        info = SceneInfo(*[getattr(info_all, f)[sl] for f in info_all.__dataclass_fields__])
        u_ref, c_ref, starts = reference(scene, net, ref_iterations)
        u = plan(scene)
        c_plan = plan_cost(scene, u, cfg)["total"]
        s_net = trajectory(scene, u, cfg)
        s_ref = trajectory(scene, u_ref, cfg)
        for key, states in (("", s_net), ("_ref", s_ref)):
            cte, _ = geometry.cross_track_exact(states[:, -1:, :2], scene.centerline)
            cols["cte" + key].append(cte[:, 0])
            cols["verr" + key].append((states[:, -1, 3] - scene.state[:, 2]).abs())
        cols["plan"].append(c_plan)
        cols["net"].append(plan_cost(scene, starts["network"], cfg)["total"])
        cols["ref"].append(c_ref)
        cols["keep"].append(keep_lane_subset(scene, info, cfg))
        cols["clear"].append(clear_lane_subset(scene, info, cfg))
        cols["c_plan"].append(~contact(scene, s_net, cfg))
        cols["c_ref"].append(~contact(scene, s_ref, cfg))
        cols["i_plan"].append(inside(scene, s_net, cfg))
        cols["i_ref"].append(inside(scene, s_ref, cfg))
    c = {k: torch.cat(v) for k, v in cols.items()}
    ratio = c["plan"] / c["ref"].clamp_min(1e-6)
    keep, clear = c["keep"], c["clear"]
    return {
        "count": count,
        "seed": seed,
        "planner": planner,
        "reference": f"best of projected Newton from {', '.join(REF_STARTS)} starts, {ref_iterations} iterations",
        "ref_iterations": ref_iterations,
        "cost_ratio_mean": float(ratio.mean()),
        "cost_ratio_median": float(ratio.median()),
        "cost_ratio_p90": float(ratio.quantile(0.9)),
        "plan_cost_mean": float(c["plan"].mean()),
        "net_cost_mean": float(c["net"].mean()),
        "ref_cost_mean": float(c["ref"].mean()),
        "keep_lane_count": int(keep.sum()),
        "keep_lane_final_cte_m": _mean(c["cte"], keep),
        "keep_lane_final_speed_err": _mean(c["verr"], keep),
        "keep_lane_ref_final_cte_m": _mean(c["cte_ref"], keep),
        "keep_lane_ref_final_speed_err": _mean(c["verr_ref"], keep),
        "clear_lane_count": int(clear.sum()),
        "clear_lane_final_cte_m": _mean(c["cte"], clear),
        "clear_lane_final_speed_err": _mean(c["verr"], clear),
        "clear_lane_ref_final_speed_err": _mean(c["verr_ref"], clear),
        "contact_free_rate": _rate(c["c_plan"], c["c_ref"]),
        "contact_free_count": int(c["c_ref"].sum()),
        "inside_rate": _rate(c["i_plan"], c["i_ref"]),
        "inside_count": int(c["i_ref"].sum()),
        "objects_as": "points with 1 m radius vs the 4.5 x 1.8 m ego box",
        "steady_speed": {f"{vd:g}": v for vd, v in steady_speed(plan, cfg).items()},
    }


def steady_speed(plan: Callable[[Scene], Tensor], cfg: PlannerConfig,
                 vds: tuple[float, ...] = STEADY_VDS) -> dict[float, float | None]:
    """The speed ``plan`` holds on a free straight road, per desired speed in ``vds`` [m/s].

    On one straight three-lane road without objects, heading along the lane,
    the plans from ``STEADY_N`` initial speeds ``v0`` in ``vd +- STEADY_SPAN``:
    the closed loop executes the first control, so it settles where the first
    acceleration changes sign. Returns, per ``vd``, the lowest ``v0`` whose
    first acceleration is negative (None: none is, within the span).
    """
    syn = SyntheticConfig(max_curvature=0.0, p_turn=0.0, p_stop_row=0.0, p_objects=0.0, p_large_heading=0.0,
                          lanes_min=3, lanes_max=3)
    road, _ = generate(1, 5, cfg, syn)
    out: dict[float, float | None] = {}
    for vd in vds:
        v0 = torch.linspace(max(vd - STEADY_SPAN, 0.0), vd + STEADY_SPAN, STEADY_N)
        state = torch.stack((v0, torch.zeros_like(v0), torch.full_like(v0, vd)), 1)
        with torch.no_grad():
            accel = plan(dataclasses.replace(road[[0] * STEADY_N], state=state))[:, 0, 0]
        below = (accel < 0).nonzero()
        out[vd] = round(float(v0[below[0, 0]]), 2) if len(below) else None
    return out


def _mean(x: Tensor, subset: Tensor) -> float | None:
    return float(x[subset].mean()) if subset.any() else None


def _rate(net_ok: Tensor, ref_ok: Tensor) -> float | None:
    return float(net_ok[ref_ok].float().mean()) if ref_ok.any() else None
