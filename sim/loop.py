"""The closed loop (SPEC section 5): SUMO <-> planner, one SUMO step at a time.

Per step (``step_length``, 0.1 s by default):

1. observe: Scene from our own ego state and the cached route geometry;
   a red/yellow signal ahead (``vehicle.getNextTLS``) adds the stop-line row;
2. check the current state: our oriented-box collision test against every
   frozen vehicle, the off-road test (an ego footprint corner more than
   ``OFFROAD_TOL`` outside a boundary), route end, time limit;
3. plan ``T`` controls and apply the **first** to our kinematic state with
   ``planner.dynamics.step`` and ``dt = step_length``;
4. ``moveToXY(keepRoute=2)`` (front-bumper position, SUMO angle), step SUMO,
   ``setPreviousSpeed`` so SUMO reports the true speed.

The ego state is ours (rear-axle ``[x, y, yaw, v]`` in the network's frame);
SUMO only mirrors it, for other tools (FCD, GUI, its collision cross-check).
All other vehicles are inserted at the start and frozen with ``setSpeed(0)``
(``--time-to-teleport -1`` keeps SUMO from teleporting them).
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
from planner.dynamics import initial_state, rollout, step_floats
from planner.protocol import Planner
from sim import sumo
from sim.boxes import axes as box_axes, axes_one, corners as box_corners, corners_one, sat_gap_into
from sim.errors import SimError
from sim.metrics import ROUTE_END_MARGIN
from sim.network import RouteGeometry, load_network
from sim.observe import OFFROAD_TOL, VEHICLE_HALF_WIDTH, Observation, Observer, stop_in_view, vehicle_points
from sim.scenario import Scenario, signal_string

EGO = "ego"
STOP_STATES = set("ryu")  # SUMO link states that mean stop: red, yellow, red-yellow
EGO_TYPE, FROZEN_TYPE = "rnnplan_ego", "rnnplan_frozen"
# SUMO drives the ego itself (the ``sumo`` baseline): IDM car following; LC2013 is SUMO's default lane changer
SUMO_DRIVER_OPTIONS = ("--default.carfollowmodel", "IDM")


# ---- SUMO pose conversions ---------------------------------------------------------
def to_sumo_pose(x: float, y: float, yaw: float, front_offset: float) -> tuple[float, float, float]:
    """Rear-axle pose ``(x, y) [m], yaw [rad]`` -> SUMO ``(x_front, y_front) [m], angle [deg]``.

    SUMO positions vehicles by the front-bumper centre; its angle is degrees
    clockwise from north.
    """
    return (x + front_offset * math.cos(yaw), y + front_offset * math.sin(yaw),
            (90.0 - math.degrees(yaw)) % 360.0)


def from_sumo_pose(xf: float, yf: float, angle_deg: float, front_offset: float) -> tuple[float, float, float]:
    """Inverse of :func:`to_sumo_pose`: SUMO front-bumper pose -> rear-axle ``(x, y, yaw)``, yaw in [-pi, pi)."""
    yaw = (math.radians(90.0 - angle_deg) + math.pi) % (2 * math.pi) - math.pi
    return xf - front_offset * math.cos(yaw), yf - front_offset * math.sin(yaw), yaw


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
    frame; ``timing``: wall-clock figures of the whole episode (``loop_wall_s``).
    """

    rows: list[dict] = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    plans: list[dict] = field(default_factory=list)
    timing: dict = field(default_factory=dict)

    def info_columns(self) -> list[str]:
        """The planner's per-step ``info_*`` columns (:meth:`planner.protocol.Planner.info`), in order."""
        return sorted({k for r in self.rows for k in r if k.startswith("info_")})

    def columns(self) -> dict[str, np.ndarray]:
        cols = {c: np.array([r[c] for r in self.rows]) for c in COLUMNS + TIMING_COLUMNS}
        for c in self.info_columns():
            cols[c] = np.array([r.get(c, math.nan) for r in self.rows])
        return cols


def _setup_sumo(api: Any, sc: Scenario, cfg: PlannerConfig, net, drop_uninsertable: bool = False,
                sumo_driver: bool = False) -> np.ndarray:
    """Add the ego and the frozen vehicles, set the signals; returns frozen boxes ``(N, 5)``.

    ``sumo_driver``: the ego departs at ``v0`` on its lane and SUMO drives it
    (see :data:`SUMO_DRIVER_OPTIONS`); otherwise SUMO never moves it itself.

    ``drop_uninsertable``: frozen vehicles SUMO refuses to insert (e.g. warm-up
    traffic standing closer than SUMO's insertion gap) are left out instead of
    failing the episode.
    """
    veh = cfg.vehicle
    api.vehicletype.copy("DEFAULT_VEHTYPE", EGO_TYPE)
    api.vehicletype.setLength(EGO_TYPE, veh.length)
    api.vehicletype.setWidth(EGO_TYPE, veh.width)
    api.vehicletype.setMinGap(EGO_TYPE, 0.0)
    if sumo_driver:  # the same limits as our dynamics, speed exactly vd
        api.vehicletype.setAccel(EGO_TYPE, cfg.dynamics.max_accel)
        api.vehicletype.setDecel(EGO_TYPE, cfg.dynamics.max_accel)
        api.vehicletype.setSpeedFactor(EGO_TYPE, 1.0)
        api.vehicletype.setSpeedDeviation(EGO_TYPE, 0.0)
    # one vehicle type per distinct frozen-vehicle size (not vehicle.setLength, which makes
    # per-vehicle types that an FCD replay cannot resolve)
    sizes = sorted({(o.length, o.width) for o in sc.objects})
    type_of = {}
    for j, (length, width) in enumerate(sizes):
        tid = f"{FROZEN_TYPE}{j}"
        api.vehicletype.copy("DEFAULT_VEHTYPE", tid)
        api.vehicletype.setMinGap(tid, 0.0)
        api.vehicletype.setLength(tid, length)
        api.vehicletype.setWidth(tid, width)
        type_of[(length, width)] = tid
    api.route.add("ego_route", list(sc.route))
    # insert the ego on its lane; moveToXY puts it at the exact start pose below
    front = sc.ego_pos + veh.front_offset
    lane_len = float(np.linalg.norm(np.diff(net.lane_shape(f"{sc.route[0]}_{sc.ego_lane}"), axis=0), axis=1).sum())
    depart = min(net.sumo_lane_pos(sc.route[0], sc.ego_lane, min(front, lane_len)),
                 net.edge(sc.route[0]).getLanes()[sc.ego_lane].getLength())
    api.vehicle.add(EGO, "ego_route", typeID=EGO_TYPE, depart="now", departLane=str(sc.ego_lane),
                    departPos=f"{depart:.3f}", departSpeed="0")
    for i, o in enumerate(sc.objects):
        vid = f"obj{i}"
        api.route.add(f"route_{vid}", [o.edge])
        # SUMO's departPos is the front bumper, in (scaled) lane coordinates
        pos = net.sumo_lane_pos(o.edge, o.lane, o.pos + o.length / 2)
        api.vehicle.add(vid, f"route_{vid}", typeID=type_of[(o.length, o.width)], depart="now",
                        departLane=str(o.lane), departPos=f"{pos:.3f}", departSpeed="0")
    for s in sc.signals:
        n_links = len(api.trafficlight.getRedYellowGreenState(s.tls))
        api.trafficlight.setRedYellowGreenState(s.tls, signal_string(s.state, n_links))
    api.simulationStep()
    present = set(api.vehicle.getIDList())
    missing = [f"obj{i}" for i in range(len(sc.objects)) if f"obj{i}" not in present]
    if drop_uninsertable:
        for vid in missing:
            api.vehicle.remove(vid)  # still waiting for insertion: withdraw it
        missing = []
    if EGO not in present:
        missing.insert(0, EGO)
    if missing:
        raise SimError(f"scenario {sc.name}: SUMO could not insert {', '.join(missing)} "
                       f"(overlapping vehicles or a position past the lane end?)")
    if sumo_driver:
        # SUMO's own driver: IDM (the --default.carfollowmodel option) with LC2013, aiming at vd.
        # Inserted at rest with no gap (SUMO refuses a fast insertion close behind a frozen car),
        # then given v0 and IDM's usual 2 m standstill gap: from there it is SUMO's to handle.
        api.vehicletype.setMaxSpeed(EGO_TYPE, max(sc.vd, 0.1))
        api.vehicle.setSpeed(EGO, -1)
        api.vehicletype.setMinGap(EGO_TYPE, 2.0)  # the type (only the ego has it), so FCD replays still resolve
        api.vehicle.setPreviousSpeed(EGO, max(sc.v0, 0.0))
    else:
        api.vehicle.setSpeedMode(EGO, 0)
        api.vehicle.setLaneChangeMode(EGO, 0)
    boxes = []
    for i, o in enumerate(sc.objects):
        vid = f"obj{i}"
        if vid not in present:
            continue
        api.vehicle.setSpeed(vid, 0.0)
        api.vehicle.setLaneChangeMode(vid, 0)
        xf, yf = api.vehicle.getPosition(vid)
        # box centre: half a length behind the front bumper
        cx, cy, yaw = from_sumo_pose(xf, yf, api.vehicle.getAngle(vid), o.length / 2)
        boxes.append((cx, cy, yaw, o.length, o.width))
    return np.array(boxes, dtype=np.float64).reshape(-1, 5)


def run_episode(sc: Scenario, planner: Any, cfg: PlannerConfig | None = None, *, gui: bool = False,
                seed: int = 0, fcd_file: str | Path | None = None, record_cost: bool = True,
                plans_every: float = 1.0, controller: Callable[[Observation, int], Any] | None = None,
                max_steps: int | None = None, drop_uninsertable: bool = False) -> EpisodeRecord:
    """Run one closed-loop episode of ``sc`` and return its record.

    ``planner.plan(scene) -> (1, T, 2)`` controls in [-1, 1]; ``cfg`` the
    planner's config (default ``planner.cfg``). ``controller(obs, step)``,
    when given, replaces the planner's first control (scripted tests); the
    plan is still computed unless ``planner`` is None. ``plans_every`` [s]:
    how often a planned horizon is kept for the plot. SUMO is closed on
    return (also on errors), which flushes ``fcd_file``. ``drop_uninsertable``: see :func:`_setup_sumo`.
    """
    if planner is not None and not isinstance(planner, Planner):
        raise TypeError(f"{type(planner).__name__} is not a planner.protocol.Planner")
    cfg = cfg if cfg is not None else planner.cfg if planner is not None else PlannerConfig()
    veh, dyn = cfg.vehicle, cfg.dynamics
    # the sumo baseline: SUMO's driver moves the ego, we only observe, check and record
    sumo_driver = planner is not None and planner.drives_itself
    if planner is not None:  # a planner with memory (warm starts, a chosen side) starts afresh
        planner.reset()
    net = load_network(sc.network)
    route = net.route(sc.route, sc.target_lane)
    dt = sc.step_length
    api = sumo.start(sc.network, gui=gui, step_length=dt, fcd_file=fcd_file, seed=seed,
                     extra=SUMO_DRIVER_OPTIONS if sumo_driver else ())
    try:
        boxes = _setup_sumo(api, sc, cfg, net, drop_uninsertable, sumo_driver)
        if gui:
            try:  # follow the ego in sumo-gui's main view
                api.gui.trackVehicle("View #0", EGO)
            except Exception:  # the view name differs in some setups; watching still works
                pass
        pts = vehicle_points(boxes[:, :2], boxes[:, 2], boxes[:, 3]) if len(boxes) else None
        observer = Observer(route, cfg.scene, pts, np.repeat(boxes[:, 4] / 2, len(pts) // len(boxes))
                            if len(boxes) else VEHICLE_HALF_WIDTH, vehicle=veh)
        checker = BoxChecker(boxes, veh.length, veh.width)

        p0, lane_yaw = net.lane_point(sc.route[0], sc.ego_lane, sc.ego_pos, sc.ego_lateral)
        state = (float(p0[0]), float(p0[1]), float(lane_yaw + math.radians(sc.h0_deg)), float(sc.v0))
        if sumo_driver:  # SUMO inserts on the lane: no lateral or heading offset, no reversing start
            state = _sumo_state(api, veh)
        rec = EpisodeRecord()
        objects_meta = []
        for (cx, cy, yaw, length, width) in boxes:
            s_o, lat_o, _ = route.project(np.array((cx, cy)))
            on_route = -2.0 < s_o < route.length + 2.0 and abs(lat_o) < 15.0
            objects_meta.append({"x": cx, "y": cy, "yaw": yaw, "length": length, "width": width,
                                 "s": s_o if on_route else None, "lateral": lat_o})
        rec.meta = {
            "scenario": sc.to_dict(), "planner_config": asdict(cfg), "seed": seed, "step_length": dt,
            "vd": sc.vd, "plan_runtime": planner.runtime if planner is not None else None, "vehicle": {"length": veh.length, "width": veh.width, "rear_overhang": veh.rear_overhang,
                                     "wheelbase": veh.wheelbase},
            "objects": objects_meta, "stop_lines": [s.s for s in route.stop_lines],
            "route": {"center": route.center.tolist(), "left": route.left.tolist(), "right": route.right.tolist(),
                      "length": route.length},
        }
        sumo_collisions = 0
        reason = "time_limit"
        next_plan_keep = 0.0
        t0 = api.simulation.getTime()
        k = 0
        s_prev = route.project(p0)[0]
        limit_steps = int(round(sc.time_limit / dt))
        stop = None  # the red light's stop line shown to the planner (kept from step to step)
        loop_start = time.perf_counter()
        while True:
            x, y, yaw, v = state
            # place the ego where our state says (every step: skip one and SUMO drives it)
            xf, yf, ang = to_sumo_pose(x, y, yaw, veh.front_offset)
            piece = route.piece_at(s_prev)
            tic = time.perf_counter()
            try:
                if sumo_driver:
                    if k > 0:
                        api.simulationStep()
                    if EGO not in api.vehicle.getIDList():  # SUMO's driver arrived at its route's end
                        reason = "route_end"
                        break
                    state = _sumo_state(api, veh)
                    x, y, yaw, v = state
                else:
                    api.vehicle.moveToXY(EGO, piece.edge_id, piece.index, xf, yf, ang, keepRoute=2)
                    api.simulationStep()
                    api.vehicle.setPreviousSpeed(EGO, abs(v))
            except Exception as e:  # the ego left SUMO (e.g. reached its route's end)
                reason = f"sumo_error: {' '.join(str(e).split())}"
                break
            sumo_ms = (time.perf_counter() - tic) * 1e3
            coll_ids = api.simulation.getCollidingVehiclesIDList()
            sumo_hit = EGO in coll_ids
            sumo_collisions += int(sumo_hit)

            tic = time.perf_counter()
            stop = _red_stop(api, route, s_prev, veh.front_offset, v, cfg.model.object_range, stop)
            obs = observer.observe(x, y, yaw, v, sc.vd, stop)
            s_prev = obs.s
            observe_ms = (time.perf_counter() - tic) * 1e3

            h0 = obs.h0
            cx, cy = x + veh.center_offset * math.cos(yaw), y + veh.center_offset * math.sin(yaw)
            ego = corners_one(cx, cy, yaw, veh.length, veh.width)
            hit, clearance, nearest = checker.check(cx, cy, yaw, ego)
            excess = offroad_excess(route, obs.s, cx, cy, yaw, veh.length, veh.width, ego)
            off = excess > OFFROAD_TOL
            s_front = obs.s + veh.front_offset * math.cos(h0)
            t = k * dt
            row = {"step": k, "t": t, "x": x, "y": y, "yaw": yaw, "v": v, "vd": obs.vd,
                   "s": obs.s, "s_front": s_front, "lateral": obs.lateral, "heading_err": h0,
                   "clearance": clearance, "nearest": nearest, "collision": hit, "offroad": off,
                   "offroad_excess": excess, "sumo_collision": sumo_hit, "red": stop is not None,
                   "stop_s": stop.s if stop is not None else math.nan, "lane": api.vehicle.getLaneID(EGO),
                   "reversed": v < -1e-3, "observe_ms": observe_ms, "sumo_ms": sumo_ms}
            end = None
            if hit:
                end = "collision"
            elif off:
                end = "offroad"
            elif s_front >= route.length - ROUTE_END_MARGIN:
                end = "route_end"
            elif k >= limit_steps or (max_steps is not None and k >= max_steps):
                end = "time_limit"
            if end == "route_end" and k == 0:
                # nothing to drive: refused rather than a one-step record that scores 100 at distance 0
                raise SimError(f"scenario {sc.name!r}: the ego's front starts at {s_front:.1f} m of its "
                               f"{route.length:.1f} m route ({' '.join(sc.route)}), within {ROUTE_END_MARGIN:g} m "
                               f"of its end, where an episode ends: nothing to drive; start earlier (ego.pos) "
                               f"or give a longer route")
            if end is not None:
                row.update(dict.fromkeys(PLAN_COLUMNS, math.nan))
                rec.rows.append(row)
                reason = end
                break

            if sumo_driver:
                row.update(dict.fromkeys(PLAN_COLUMNS, math.nan))
                rec.rows.append(row)
                k += 1
                continue
            tic = time.perf_counter()
            controls = planner.plan(obs.scene) if planner is not None else None
            plan_ms = (time.perf_counter() - tic) * 1e3
            if planner is not None:
                row.update({f"info_{key}": val for key, val in planner.info().items()})
            if controller is not None:
                a0, s0 = torch.as_tensor(controller(obs, k), dtype=torch.float32).reshape(2).tolist()
            else:
                a0, s0 = controls[0, 0].tolist()
            row.update(NAN_COSTS)
            row.update({"a": a0, "u": s0, "accel": a0 * dyn.max_accel, "steer": s0 * dyn.max_steer, "plan_ms": plan_ms if planner is not None else math.nan})
            if controls is not None and (record_cost or t >= next_plan_keep):
                traj = rollout(initial_state(obs.scene.state[:, 0], obs.scene.state[:, 1]), controls, dyn, veh)
                if record_cost:
                    with torch.no_grad():
                        terms = cost_evaluate(obs.scene, traj, cfg.cost, veh)
                    row.update({f"cost_{n}": float(terms[n][0]) for n in COST_TERMS})
                if t >= next_plan_keep:
                    c, s_ = math.cos(obs.frame_yaw), math.sin(obs.frame_yaw)
                    local = traj[0, :, :2].numpy().astype(np.float64)
                    world = local @ np.array(((c, s_), (-s_, c))) + obs.origin
                    rec.plans.append({"t": t, "xy": world.tolist()})
                    next_plan_keep = t + plans_every
            rec.rows.append(row)

            state = step_floats(state, (a0, s0), dyn, veh, dt)
            k += 1
        rec.meta.update({"reason": reason, "steps": len(rec.rows), "sumo_collisions": sumo_collisions,
                         "sumo_start_time": t0})
        rec.timing["loop_wall_s"] = time.perf_counter() - loop_start
        return rec
    finally:
        sumo.close(api)
        if fcd_file is not None:
            _name_fcd_output(Path(fcd_file))


def _name_fcd_output(path: Path) -> None:
    """SUMO's header comment in ``fcd.xml`` names the file by the path it was written to, a temporary
    folder deleted once the record is in place: name it by its file name (where it lies beside the record)."""
    if not path.is_file():
        return
    data = path.read_bytes()
    key = b'<fcd-output value="'
    i = data.find(key, 0, 1 << 16)  # in the header comment, before the first timestep
    if i < 0:
        return
    j = data.find(b'"', i + len(key))
    if j < 0:
        return
    path.write_bytes(data[:i + len(key)] + path.name.encode() + data[j:])


def _sumo_state(api: Any, veh) -> tuple[float, float, float, float]:
    """The ego's rear-axle state ``(x, y, yaw, v)`` as SUMO's driver left it."""
    xf, yf = api.vehicle.getPosition(EGO)
    x, y, yaw = from_sumo_pose(xf, yf, api.vehicle.getAngle(EGO), veh.front_offset)
    return float(x), float(y), float(yaw), float(api.vehicle.getSpeed(EGO))


def _red_stop(api: Any, route: RouteGeometry, s: float, front_offset: float, v: float = 0.0,
              reach: float = math.inf, shown: Any = None):
    """The route's stop line ahead if SUMO reports a red/yellow signal for the ego's link and the
    line is in view, else None.

    In view: :func:`sim.observe.stop_in_view` for the ego at rear-axle arc length ``s`` [m] and
    speed ``v`` [m/s], objects seen to ``reach`` [m] -- or ``shown``, the line of the step before:
    once shown, a line stays while its signal is red, since braking shrinks the speed-dependent
    view faster than the distance and would otherwise hide the light again mid-stop."""
    if not route.stop_lines:
        return None
    tls = api.vehicle.getNextTLS(EGO)
    if not tls:
        return None
    tls_id, _link, dist, state = tls[0]
    if state.lower() not in STOP_STATES:
        return None
    # pick the route's stop line that SUMO means: nearest to (front bumper + reported distance)
    s_front = s + front_offset
    cands = [sl for sl in route.stop_lines if sl.tls_id == tls_id]
    if not cands:
        return None
    line = min(cands, key=lambda sl: abs(sl.s - (s_front + dist)))
    return line if line is shown or stop_in_view(line.s - s, v, reach) else None
