"""The closed loop (SPEC section 5): SUMO <-> planner, one SUMO step at a time.

Per step (``step_length``, 0.1 s by default), :func:`rollout`:

1. advance: the ego moves and SUMO steps (:meth:`sim.backend.SumoBackend.advance`:
   placed where our state says, or moved by SUMO's own driver for the ``sumo`` baseline);
2. observe: Scene from the ego state and the cached route geometry;
   a red/yellow signal ahead adds the stop-line row (:func:`red_stop`);
3. check the current state: our oriented-box collision test against every
   frozen vehicle (in moving traffic: every vehicle near the ego where it is
   now, :meth:`sim.backend.SumoBackend.traffic_boxes`, which is also what the
   planner sees, each vehicle a standing box), the off-road test (an ego footprint corner more than
   ``OFFROAD_TOL`` outside a boundary), route end, time limit;
4. plan ``T`` controls and apply the **first** to our kinematic state with
   ``planner.dynamics.step`` and ``dt = step_length`` (:class:`Act`), record the step.

The ego state is ours (rear-axle ``[x, y, yaw, v]`` in the network's frame);
SUMO only mirrors it, for other tools (FCD, GUI, its collision cross-check),
except where SUMO's driver moves it. Everything that speaks to SUMO is
:mod:`sim.backend`.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from planner import geometry
from planner.config import PlannerConfig
from planner.cost import TERMS, evaluate as cost_evaluate
from planner.dynamics import MAX_STEER, initial_state, rollout as plan_rollout, step_floats
from planner.model import OBJECT_RANGE
from planner.protocol import Planner
from sim.backend import State, SumoBackend
from sim.boxes import axes as box_axes, axes_one, corners as box_corners, corners_one, sat_gap_into
from sim.errors import SimError
from sim.metrics import ROUTE_END_MARGIN
from sim.network import RouteGeometry, StopLine, load_network
from sim.observe import (OFFROAD_TOL, VEHICLE_HALF_WIDTH, Observation, ObserveConfig, Observer, stop_in_view,
                         vehicle_points)
from sim.scenario import Scenario


# ---- collision / clearance -------------------------------------------------------
class BoxChecker:
    """Our oriented-box collision test and box-to-box clearance, against frozen boxes.

    ``boxes: (N, 5)`` rows ``[cx m, cy m, yaw rad, length m, width m]``.

    The exact test is :func:`planner.geometry.box_box_distance` (0 on overlap,
    SAT). It costs ~0.5 ms per call in torch, too much for every step, so a
    numpy lower bound screens first: the largest gap between the two boxes'
    projections on the four box axes (SAT). That bound is exact for parallel
    boxes beside or behind each other (the usual case on a road) and never
    above the true distance. Boxes with a bound below ``exact_within`` [m] get
    the exact distance; the clearance recorded is therefore exact whenever it
    is below ``exact_within`` and a lower bound (>= ``exact_within``) above.
    """

    # 0.6 m: above the 0.5 m clearance the avoid-object criterion tests, so every
    # pass/fail decision uses exact distances; beside parallel boxes the bound is exact anyway
    def __init__(self, boxes: np.ndarray, ego_length: float, ego_width: float, exact_within: float = 0.6):
        self.boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
        self.el, self.ew = ego_length, ego_width
        self.exact_within = exact_within
        b = self.boxes
        self._corners = box_corners(b[:, 0], b[:, 1], b[:, 2], b[:, 3], b[:, 4])  # (N, 4, 2)
        self._axes = box_axes(b[:, 2])  # (N, 2, 2)
        self._t = torch.from_numpy(b.astype(np.float32))

    def lower_bound(self, cx: float, cy: float, yaw: float, ego: np.ndarray | None = None) -> np.ndarray:
        """SAT lower bound on the ego-to-box distances ``(N,) [m]`` (<= 0: the boxes overlap).

        ``ego``: the ego's :func:`sim.boxes.corners_one` when the caller has them already."""
        ego = corners_one(cx, cy, yaw, self.el, self.ew) if ego is None else ego
        out = np.empty(len(self.boxes))
        sat_gap_into(ego, axes_one(yaw), self._corners, self._axes, out)
        return out

    def check(self, cx: float, cy: float, yaw: float, ego: np.ndarray | None = None) -> tuple[bool, float, int]:
        """Ego box centre ``(cx, cy) [m]``, heading ``yaw`` -> ``(overlap, clearance [m], nearest box or -1)``."""
        if len(self.boxes) == 0:
            return False, math.inf, -1
        bound = self.lower_bound(cx, cy, yaw, ego)
        j = int(bound.argmin())
        if bound[j] >= self.exact_within:  # the usual step: no box near enough for the exact distance
            return False, float(bound[j]), j
        near = np.nonzero(bound < self.exact_within)[0]
        b = self._t[torch.from_numpy(near)]
        dist = geometry.box_box_distance(torch.tensor([cx, cy], dtype=torch.float32),
                                         torch.tensor(yaw, dtype=torch.float32), self.el, self.ew,
                                         b[:, :2], b[:, 2], b[:, 3], b[:, 4])
        j = int(torch.argmin(dist))
        d = float(dist[j])
        return d <= 0.0, d, int(near[j])


def offroad_excess(route: RouteGeometry, s: float, cx: float, cy: float, yaw: float, length: float,
                   width: float, ego: np.ndarray | None = None) -> float:
    """How far [m] the ego footprint's worst corner is outside the road boundaries (<= 0: inside).

    ``(cx, cy)``: ego box centre [m], ``yaw`` [rad]; ``s``: the ego's
    centerline arc length (to window the boundary search); ``ego``: its
    corners ``(1, 4, 2)`` if already computed.
    """
    corners = corners_one(cx, cy, yaw, length, width) if ego is None else ego
    return float(route.outside(corners[0], s).max())


# ---- the episode -------------------------------------------------------------------
COLUMNS = ("step", "t", "x", "y", "yaw", "v", "a", "u", "accel", "steer", "vd", "s", "s_front", "lateral",
           "heading_err", "clearance", "nearest", "collision", "offroad", "offroad_excess", "sumo_collision",
           "red", "stop_s", "lane", "reversed",
           "cost_total", "cost_cte", "cost_he", "cost_ve", "cost_col", "cost_bnd")
# wall-clock timings of a step [ms]: they differ between two runs of the same episode, so sim.record writes
# them to timing.csv (with the step), never to trajectory.csv, which is byte-identical run to run
TIMING_COLUMNS = ("plan_ms", "observe_ms", "sumo_ms")
# moving traffic, per step and vehicle near the ego (traffic.csv): ``object`` its row of meta["objects"],
# its box [m, rad] and speed [m/s] after the step's SUMO step, as the planner and the checks saw it
TRAFFIC_COLUMNS = ("step", "object", "x", "y", "yaw", "length", "width", "v")


COST_TERMS = ("total",) + TERMS
NAN_COSTS = {f"cost_{n}": math.nan for n in COST_TERMS}  # a step whose plan's cost is not recorded

# the columns a step without a plan (the last one, or SUMO's driver) leaves NaN
PLAN_COLUMNS = ("a", "u", "accel", "steer", "plan_ms", "cost_total", "cost_cte", "cost_he", "cost_ve", "cost_col",
                "cost_bnd")


@dataclass
class EpisodeRecord:
    """Everything an episode produced; :mod:`sim.record` writes it to files.

    ``rows``: one dict per step (keys :data:`COLUMNS`, :data:`TIMING_COLUMNS`
    and the planner's ``info_*``); ``meta``: the resolved scenario, planner
    config, route geometry (world polylines), frozen boxes, end reason (all
    of it the same run to run); ``plans``: a few planned horizons in the world
    frame; ``timing``: wall-clock figures of the whole episode (``loop_wall_s``); ``traffic``: moving
    traffic's vehicles near the ego per step, rows :data:`TRAFFIC_COLUMNS` (``traffic.csv``; empty
    in frozen traffic, whose boxes are ``meta["objects"]``).
    """

    rows: list[dict] = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    plans: list[dict] = field(default_factory=list)
    timing: dict = field(default_factory=dict)
    traffic: list[tuple] = field(default_factory=list)

    def info_columns(self) -> list[str]:
        """The planner's per-step ``info_*`` columns (:meth:`planner.protocol.Planner.info`), in order."""
        return sorted({k for r in self.rows for k in r if k.startswith("info_")})

    def columns(self) -> dict[str, np.ndarray]:
        cols = {c: np.array([r[c] for r in self.rows]) for c in COLUMNS + TIMING_COLUMNS}
        for c in self.info_columns():
            cols[c] = np.array([r.get(c, math.nan) for r in self.rows])
        return cols


def run_episode(sc: Scenario, planner: Any, cfg: PlannerConfig | None = None, *, gui: bool = False,
                seed: int = 0, fcd_file: str | Path | None = None, record_cost: bool = True,
                plans_every: float = 1.0, controller: Callable[[Observation, int], Any] | None = None,
                max_steps: int | None = None, drop_uninsertable: bool = False,
                on_step: Callable[[int, int], None] | None = None,
                observe: ObserveConfig | None = None) -> EpisodeRecord:
    """Run one closed-loop episode of ``sc`` and return its record.

    ``planner.plan(scene) -> (1, T, 2)`` controls in [-1, 1]; ``cfg`` the
    planner's config (default ``planner.cfg``). ``controller(obs, step)``,
    when given, replaces the planner's first control (scripted tests); the
    plan is still computed unless ``planner`` is None. ``plans_every`` [s]:
    how often a planned horizon is kept for the plot. SUMO is closed on
    return (also on errors), which flushes ``fcd_file``. ``drop_uninsertable``:
    see :class:`sim.backend.SumoBackend`. ``on_step(steps done, step limit)`` after every step (a
    progress bar). ``observe``: the observation's rules (default: the planner's ``observe``, which
    :func:`sim.planners.make_planner` sets, else :class:`sim.observe.ObserveConfig`'s defaults).
    """
    if planner is not None and not isinstance(planner, Planner):
        raise TypeError(f"{type(planner).__name__} is not a planner.protocol.Planner")
    cfg = cfg if cfg is not None else planner.cfg if planner is not None else PlannerConfig()
    observe = observe or (planner.observe if planner is not None else None) or ObserveConfig()
    if planner is not None:  # a planner with memory (warm starts, a chosen side) starts afresh
        planner.reset()
    net = load_network(sc.network)
    route = net.route(sc.route, sc.target_lane)
    # the sumo baseline: SUMO's driver moves the ego, we only observe, check and record
    sumo_drives = planner is not None and planner.drives_itself
    act = no_plan if sumo_drives else Act(planner, controller, cfg, sc.step_length, record_cost, plans_every)
    with SumoBackend(sc, cfg, net, route, ego_driver="sumo" if sumo_drives else "external", gui=gui, seed=seed,
                     fcd_file=fcd_file, drop_uninsertable=drop_uninsertable) as sim:
        rec = EpisodeRecord(meta=episode_meta(sc, cfg, seed, planner, route, sim.boxes, observe))
        limit = int(round(sc.time_limit / sc.step_length))
        return rollout(sim, sc, cfg, route, act, rec, limit if max_steps is None else min(limit, max_steps),
                       on_step, observe)


def rollout(sim: SumoBackend, sc: Scenario, cfg: PlannerConfig, route: RouteGeometry, act: Callable,
            rec: EpisodeRecord, limit_steps: int, on_step: Callable[[int, int], None] | None = None,
            observe: ObserveConfig = ObserveConfig()) -> EpisodeRecord:
    """The closed loop of the module docstring until a check, the step limit or SUMO ends it.

    ``act(obs, state, k, t, plans) -> (plan columns, next state)`` (:class:`Act`
    or :func:`no_plan`); ``rec`` gains the rows, the kept plans, the end and
    the loop's wall time, and is returned. The steps are :class:`ClosedLoop`'s,
    which :mod:`sim.gym_env` drives one action at a time.
    """
    loop = ClosedLoop(sim, sc, cfg, route, rec, limit_steps, observe)
    while (step := loop.sense()) is not None:
        obs, row = step
        cols, state = act(obs, loop.state, loop.k, loop.k * sc.step_length, rec.plans)
        loop.record(row, cols, state)
        if on_step is not None:
            on_step(loop.k, limit_steps)
    return loop.finish()


class ClosedLoop:
    """One episode's closed loop, a step at a time: :meth:`sense` (SUMO advances with the ego where
    :attr:`state` says, then observe and check), the caller's control, :meth:`record`; :meth:`finish`.

    :func:`rollout` runs it with a planner's :class:`Act`; :class:`sim.gym_env.RnnplanEnv` with the
    agent's action. ``k``: the step about to be sensed; ``obs``: the last step's observation (also
    of the step an episode ended at); ``reason``: why the episode ended (None while it runs);
    ``rec`` gains a row per step; ``observe``: the observation's rules.
    """

    def __init__(self, sim: SumoBackend, sc: Scenario, cfg: PlannerConfig, route: RouteGeometry,
                 rec: EpisodeRecord, limit_steps: int, observe: ObserveConfig = ObserveConfig()):
        self.sim, self.sc, self.cfg, self.route, self.rec, self.limit_steps = sim, sc, cfg, route, rec, limit_steps
        veh = cfg.vehicle
        self.moving = sim.moving
        self.observer = make_observer(route, cfg, sim.boxes, observe)
        self.checker = BoxChecker(sim.boxes, veh.length, veh.width)
        self.rows_of = None  # moving traffic: each current box's object row
        self.boxes_now = np.zeros((0, 5))  # moving traffic: the vehicles near the ego at the last step
        self.state = sim.ego_state()
        self.s = route.project(np.array(self.state[:2]))[0]
        self.stop = None  # the red light's stop line shown to the planner (kept from step to step)
        self.obs: Observation | None = None
        self.reason: str | None = None
        self.sumo_collisions, self.k = 0, 0
        self._start = time.perf_counter()

    def sense(self) -> tuple[Observation, dict] | None:
        """Step ``k``: SUMO advances with the ego at :attr:`state`, the ego is observed and checked.

        Returns ``(observation, row)`` to act on, or None where the episode
        ends at this step (:attr:`reason` says why; the step's row, if there
        is one, is recorded with NaN plan columns)."""
        sim, sc, veh, k = self.sim, self.sc, self.cfg.vehicle, self.k
        tic = time.perf_counter()
        ended = sim.advance(self.state, self.s)
        sumo_ms = (time.perf_counter() - tic) * 1e3
        if ended is not None:
            self.reason = ended
            return None
        self.state = state = sim.ego_state()
        sumo_hit = sim.ego_collided()
        self.sumo_collisions += int(sumo_hit)

        tic = time.perf_counter()
        if self.moving:  # the vehicles where they are now: the planner sees them standing there
            self._traffic_now(k, state)
        self.stop = red_stop(sim, self.route, self.s, veh.front_offset, state[3], OBJECT_RANGE,
                             self.stop)
        self.obs = obs = self.observer.observe(*state, sc.vd, self.stop)
        self.s = obs.s
        observe_ms = (time.perf_counter() - tic) * 1e3

        row = step_row(k, k * sc.step_length, state, obs, self.stop, self.checker, self.route, veh)
        if self.rows_of is not None and row["nearest"] >= 0:
            row["nearest"] = int(self.rows_of[row["nearest"]])
        row.update(sumo_collision=sumo_hit, lane=sim.ego_lane(), observe_ms=observe_ms, sumo_ms=sumo_ms)
        end = end_reason(row, self.route.length, k, self.limit_steps)
        if end == "route_end" and k == 0:
            raise SimError(nothing_to_drive(sc, row["s_front"], self.route.length))
        if end is not None:
            row.update(dict.fromkeys(PLAN_COLUMNS, math.nan))
            self.rec.rows.append(row)
            self.reason = end
            return None
        return obs, row

    def _traffic_now(self, k: int, state: State) -> None:
        """Moving traffic: step ``k``'s vehicles near the ego (at ``state``) to the observer, the checker and
        the record; extrapolated traffic (:func:`extrapolated_points`) shows the observer where they go too."""
        boxes, rows, speeds = self.sim.traffic_boxes()
        dyn = self.cfg.dynamics
        self.observer.set_objects(*(extrapolated_points(boxes, speeds, state, dyn.horizon * dyn.dt, self.cfg.vehicle)
                                    if self.sc.traffic == "extrapolated" else object_points(boxes)))
        self.checker = BoxChecker(boxes, self.cfg.vehicle.length, self.cfg.vehicle.width)
        self.rows_of = rows
        self.boxes_now = boxes
        self.rec.traffic.extend((k, int(r), *map(float, b), float(v)) for r, b, v in zip(rows, boxes, speeds))

    def record(self, row: dict, cols: dict, state: State) -> None:
        """The sensed step's ``row`` with its control's columns ``cols``; ``state``: where the ego goes next."""
        row.update(cols)
        self.rec.rows.append(row)
        self.state = state
        self.k += 1

    def finish(self) -> EpisodeRecord:
        """The record with the end, the step count, SUMO's collision count and the loop's wall time."""
        rec = self.rec
        rec.meta.update({"reason": self.reason or "time_limit", "steps": len(rec.rows),
                         "sumo_collisions": self.sumo_collisions, "sumo_start_time": self.sim.start_time})
        if self.moving:  # where the traffic near the ego stood at the last step (sim.metrics' progress reference)
            rec.meta["objects_end"] = object_entries(self.route, self.boxes_now)
        rec.timing["loop_wall_s"] = time.perf_counter() - self._start
        return rec


# ---- the parts of a step -----------------------------------------------------------------
def make_observer(route: RouteGeometry, cfg: PlannerConfig, boxes: np.ndarray,
                  observe: ObserveConfig = ObserveConfig()) -> Observer:
    """The episode's :class:`sim.observe.Observer`: the frozen ``boxes`` ``(N, 5)`` as object points."""
    return Observer(route, cfg.scene, *object_points(boxes), vehicle=cfg.vehicle, rules=observe)


def object_points(boxes: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | float]:
    """Vehicle ``boxes (N, 5)`` -> ``(object points (3N, 2), their half widths (3N,))`` for the Observer."""
    if not len(boxes):
        return None, VEHICLE_HALF_WIDTH
    pts = vehicle_points(boxes[:, :2], boxes[:, 2], boxes[:, 3])
    return pts, np.repeat(boxes[:, 4] / 2, len(pts) // len(boxes))


# [s] extrapolated traffic: each vehicle ahead is also shown where its speed takes it after every this many
# seconds of the planner's horizon (the paper's next step for dynamic objects: constant velocity)
EXTRAPOLATE_EVERY = 1.0
EXTRAPOLATE_AHEAD = 1.0  # [m] ... those points only beyond this far ahead of the ego's front bumper


def extrapolated_points(boxes: np.ndarray, speeds: np.ndarray, ego: State, horizon_s: float, veh
                        ) -> tuple[np.ndarray | None, np.ndarray | float]:
    """:func:`object_points` of ``boxes (N, 5)`` now, and of each box ahead of the ego's front bumper moved
    ``speed * t`` along its heading for t = :data:`EXTRAPOLATE_EVERY`, ... up to ``horizon_s`` [s], keeping the
    moved points more than :data:`EXTRAPOLATE_AHEAD` ahead of that bumper.

    ``speeds (N,)`` [m/s]; ``ego``: its ``(x, y, yaw, v)``; ``veh``: its :class:`VehicleConfig`. Why only
    ahead: a car closing from behind, extrapolated, lands on the ego itself, and every plan would then
    collide at its first step; a planner for static objects cannot keep clear of a car behind anyway."""
    pts, half = object_points(boxes)
    if pts is None:
        return pts, half
    x, y, yaw = ego[0], ego[1], ego[2]
    heading = np.array([math.cos(yaw), math.sin(yaw)])
    ahead = (boxes[:, :2] - (x, y)) @ heading > veh.front_offset
    times = np.arange(1, int(horizon_s / EXTRAPOLATE_EVERY + 1e-9) + 1) * EXTRAPOLATE_EVERY
    if not ahead.any() or not len(times):
        return pts, half
    b = boxes[ahead]
    d = np.stack((np.cos(b[:, 2]), np.sin(b[:, 2])), -1) * speeds[ahead, None]               # (A, 2) [m/s]
    moved = (b[None, :, :2] + times[:, None, None] * d[None]).reshape(-1, 2)                  # (len(times) * A, 2)
    more = np.concatenate((moved, np.tile(b[:, 2:], (len(times), 1))), 1)
    mp, mh = object_points(more)
    keep = (mp - (x, y)) @ heading > veh.front_offset + EXTRAPOLATE_AHEAD
    return np.concatenate((pts, mp[keep])), np.concatenate((half, mh[keep]))


def step_row(k: int, t: float, state: State, obs: Observation, stop: StopLine | None, checker: BoxChecker,
             route: RouteGeometry, veh) -> dict:
    """Step ``k`` at ``t`` [s]: the ego's state, its observation and our checks of it (collision with a
    frozen box, off-road); the row of :data:`COLUMNS` less the plan's and SUMO's columns."""
    x, y, yaw, v = state
    cx, cy = x + veh.center_offset * math.cos(yaw), y + veh.center_offset * math.sin(yaw)
    ego = corners_one(cx, cy, yaw, veh.length, veh.width)
    hit, clearance, nearest = checker.check(cx, cy, yaw, ego)
    excess = offroad_excess(route, obs.s, cx, cy, yaw, veh.length, veh.width, ego)
    return {"step": k, "t": t, "x": x, "y": y, "yaw": yaw, "v": v, "vd": obs.vd,
            "s": obs.s, "s_front": obs.s + veh.front_offset * math.cos(obs.h0), "lateral": obs.lateral,
            "heading_err": obs.h0, "clearance": clearance, "nearest": nearest, "collision": hit,
            "offroad": excess > OFFROAD_TOL, "offroad_excess": excess, "red": stop is not None,
            "stop_s": stop.s if stop is not None else math.nan, "reversed": v < -1e-3}


def end_reason(row: dict, route_length: float, k: int, limit_steps: int) -> str | None:
    """Why the episode ends at this step's ``row`` (collision, offroad, route_end, time_limit), or None."""
    if row["collision"]:
        return "collision"
    if row["offroad"]:
        return "offroad"
    if row["s_front"] >= route_length - ROUTE_END_MARGIN:
        return "route_end"
    return "time_limit" if k >= limit_steps else None


def nothing_to_drive(sc: Scenario, s_front: float, route_length: float) -> str:
    """A start at the route's end is refused rather than a one-step record that scores 100 at distance 0."""
    return (f"scenario {sc.name!r}: the ego's front starts at {s_front:.1f} m of its "
            f"{route_length:.1f} m route ({' '.join(sc.route)}), within {ROUTE_END_MARGIN:g} m "
            f"of its end, where an episode ends: nothing to drive; start earlier (ego.pos) "
            f"or give a longer route")


class Act:
    """After the checks: plan, take the first control (or the scripted ``controller``'s), step our state.

    Returns the step's plan columns (controls, ``plan_ms``, the plan's cost
    terms unless ``record_cost`` is off, the planner's ``info_*``) and the
    next state after ``dt`` [s]; every ``plans_every`` [s] a planned horizon
    goes to ``plans`` in the world frame.
    """

    def __init__(self, planner: Planner | None, controller: Callable[[Observation, int], Any] | None,
                 cfg: PlannerConfig, dt: float, record_cost: bool, plans_every: float):
        self.planner, self.controller, self.cfg, self.dt = planner, controller, cfg, dt
        self.record_cost, self.plans_every = record_cost, plans_every
        self.next_keep = 0.0  # [s] when the next plan is kept

    def __call__(self, obs: Observation, state: State, k: int, t: float, plans: list) -> tuple[dict, State]:
        dyn, veh = self.cfg.dynamics, self.cfg.vehicle
        tic = time.perf_counter()
        controls = self.planner.plan(obs.scene) if self.planner is not None else None
        plan_ms = (time.perf_counter() - tic) * 1e3 if self.planner is not None else math.nan
        cols = dict(NAN_COSTS)
        if self.planner is not None:
            cols.update({f"info_{key}": val for key, val in self.planner.info().items()})
        if self.controller is not None:
            a0, s0 = torch.as_tensor(self.controller(obs, k), dtype=torch.float32).reshape(2).tolist()
        else:
            a0, s0 = controls[0, 0].tolist()
        cols.update({"a": a0, "u": s0, "accel": a0 * dyn.max_accel, "steer": s0 * MAX_STEER, "plan_ms": plan_ms})
        if controls is not None and (self.record_cost or t >= self.next_keep):
            traj = plan_rollout(initial_state(obs.scene.state[:, 0], obs.scene.state[:, 1]), controls, dyn, veh)
            if self.record_cost:
                cols.update(plan_cost(obs, traj, self.cfg))
            if t >= self.next_keep:
                plans.append({"t": t, "xy": world_plan(obs, traj).tolist()})
                self.next_keep = t + self.plans_every
        return cols, step_floats(state, (a0, s0), dyn, veh, self.dt)


def no_plan(obs: Observation, state: State, k: int, t: float, plans: list) -> tuple[dict, State]:
    """SUMO's driver moves the ego: no plan, the plan's columns NaN, the state SUMO's (left to the backend)."""
    return dict.fromkeys(PLAN_COLUMNS, math.nan), state


def plan_cost(obs: Observation, traj: torch.Tensor, cfg: PlannerConfig) -> dict[str, float]:
    """The planner cost's terms of the planned trajectory ``traj`` in ``obs``'s scene, as ``cost_*`` columns."""
    with torch.no_grad():
        terms = cost_evaluate(obs.scene, traj, cfg.cost, cfg.vehicle)
    return {f"cost_{n}": float(terms[n][0]) for n in COST_TERMS}


def world_plan(obs: Observation, traj: torch.Tensor) -> np.ndarray:
    """The planned rear-axle positions ``(T, 2) [m]`` of ``traj`` (ego frame) in the network's frame."""
    c, s = math.cos(obs.frame_yaw), math.sin(obs.frame_yaw)
    local = traj[0, :, :2].numpy().astype(np.float64)
    return local @ np.array(((c, s), (-s, c))) + obs.origin


def episode_meta(sc: Scenario, cfg: PlannerConfig, seed: int, planner: Planner | None, route: RouteGeometry,
                 boxes: np.ndarray, observe: ObserveConfig = ObserveConfig()) -> dict:
    """The record's ``meta`` before the loop runs: scenario, configs (the planner's, the observation's),
    vehicle, frozen boxes (with their route arc length ``s`` [m] where they stand on the route), stop lines
    and route geometry."""
    veh = cfg.vehicle
    objects = object_entries(route, boxes)
    return {
        "scenario": sc.to_dict(), "planner_config": asdict(cfg), "observe_config": asdict(observe), "seed": seed,
        "step_length": sc.step_length,
        "vd": sc.vd, "plan_runtime": planner.runtime if planner is not None else None,
        "vehicle": {"length": veh.length, "width": veh.width, "rear_overhang": veh.rear_overhang,
                    "wheelbase": veh.wheelbase},
        "objects": objects, "stop_lines": [s.s for s in route.stop_lines],
        "route": {"center": route.center.tolist(), "left": route.left.tolist(), "right": route.right.tolist(),
                  "length": route.length},
    }


def object_entries(route: RouteGeometry, boxes: np.ndarray) -> list[dict]:
    """``meta["objects"]``' entries of ``boxes (N, 5)``: the box and, near the route, its arc length ``s``."""
    objects = []
    for (cx, cy, yaw, length, width) in boxes:
        s_o, lat_o, _ = route.project(np.array((cx, cy)))
        on_route = -2.0 < s_o < route.length + 2.0 and abs(lat_o) < 15.0
        objects.append({"x": cx, "y": cy, "yaw": yaw, "length": length, "width": width,
                        "s": s_o if on_route else None, "lateral": lat_o})
    return objects


def red_stop(sim: SumoBackend, route: RouteGeometry, s: float, front_offset: float, v: float = 0.0,
             reach: float = math.inf, shown: StopLine | None = None) -> StopLine | None:
    """The route's stop line ahead if SUMO reports a red/yellow signal for the ego's link and the
    line is in view, else None.

    In view: :func:`sim.observe.stop_in_view` for the ego at rear-axle arc length ``s`` [m] and
    speed ``v`` [m/s], objects seen to ``reach`` [m] -- or ``shown``, the line of the step before:
    once shown, a line stays while its signal is red, since braking shrinks the speed-dependent
    view faster than the distance and would otherwise hide the light again mid-stop."""
    if not route.stop_lines:
        return None
    signal = sim.stop_signal_ahead()
    if signal is None:
        return None
    tls_id, dist = signal
    cands = [sl for sl in route.stop_lines if sl.tls_id == tls_id]
    if not cands:
        return None
    # the route's stop line that SUMO means: nearest to (front bumper + reported distance)
    line = min(cands, key=lambda sl: abs(sl.s - (s + front_offset + dist)))
    return line if line is shown or stop_in_view(line.s - s, v, reach) else None
