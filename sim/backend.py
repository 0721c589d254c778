"""The SUMO backend: the one module that speaks libsumo (traci for the GUI), besides :func:`sim.sumo.start`.

:class:`SumoBackend` owns one running co-simulation of a scenario (SPEC
section 5): it starts SUMO, inserts the ego and the frozen vehicles, sets the
signals, and then per step moves the ego and advances SUMO by one
``step_length``, and answers what the loop reads: the ego's state, SUMO's
collision flag, the signal ahead, the ego's lane. Closing it (also on errors)
flushes the FCD output.

Who moves the ego is decided once, at construction (``ego_driver``):

- ``"external"``: the loop's kinematic state is the truth (rear-axle
  ``[x, y, yaw, v]`` in the network's frame). Each step places the ego there
  (``moveToXY(keepRoute=2)``, front-bumper position, SUMO angle), steps SUMO
  and sets ``setPreviousSpeed`` so SUMO reports the true speed; SUMO only
  mirrors the ego, for other tools (FCD, GUI, its collision cross-check) and
  never moves it itself.
- ``"sumo"``: SUMO's own driver (the ``sumo`` baseline, IDM car following and
  LC2013 lane changes, :data:`SUMO_DRIVER_OPTIONS`) moves the ego; each step
  advances SUMO and reads the ego's state back.

The loop calls the same :meth:`SumoBackend.advance` and
:meth:`SumoBackend.ego_state` in both modes. All other vehicles are inserted
at the start and, in the scenario's ``traffic`` mode:

- ``"frozen"`` (the paper's static obstacles): frozen with ``setSpeed(0)``
  (``--time-to-teleport -1`` keeps SUMO from teleporting them);
- ``"moving"``: they keep driving under SUMO's own models (IDM car following,
  :data:`SUMO_DRIVER_OPTIONS`, and LC2013 lane changes), each from its
  object's ``speed`` along its ``route``; the ego is a vehicle on SUMO's
  lanes like any other, so they follow it and change lanes around it. Each
  step :meth:`SumoBackend.traffic_boxes` reads the vehicles within
  :data:`TRAFFIC_RADIUS` of the ego through a context subscription around it
  (SUMO answers for the nearby vehicles only, no scan of all of them).

:func:`run_traffic` is the other simulation: random traffic driving through a
warm-up (:mod:`sim.random_episode`), read back where it stands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from planner.config import PlannerConfig
from sim import sumo
from sim.errors import SimError
from sim.network import RouteGeometry, arclength
from sim.metrics import moving_traffic
from sim.scenario import Scenario, signal_string

EGO = "ego"
STOP_STATES = set("ryu")  # SUMO link states that mean stop: red, yellow, red-yellow
EGO_TYPE, FROZEN_TYPE = "rnnplan_ego", "rnnplan_frozen"
# SUMO drives the ego itself (the ``sumo`` baseline): IDM car following; LC2013 is SUMO's default lane changer
SUMO_DRIVER_OPTIONS = ("--default.carfollowmodel", "IDM")
EGO_DRIVERS = ("external", "sumo")
# [m] moving traffic: the context subscription's radius around the ego, beyond the planner's default
# object range (100 m, planner.model.OBJECT_RANGE) by a vehicle length and some
TRAFFIC_RADIUS = 110.0

State = tuple[float, float, float, float]  # rear axle x [m], y [m], yaw [rad], speed v [m/s]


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


# ---- one co-simulation of a scenario --------------------------------------------------
class SumoBackend:
    """One running SUMO simulation of scenario ``sc`` on ``net`` (its parsed network), the ego on ``route``.

    ``ego_driver``: ``"external"`` or ``"sumo"`` (module docstring).
    ``drop_uninsertable``: frozen vehicles SUMO refuses to insert (e.g.
    warm-up traffic standing closer than SUMO's insertion gap) are left out
    instead of failing the episode. ``boxes``: the frozen vehicles as SUMO
    placed them, ``(N, 5)`` rows ``[cx m, cy m, yaw rad, length m, width m]``;
    ``start_time`` [s]: SUMO's clock once they stand. ``ids``: their SUMO ids, row by row
    (``obj<i>``, ``i`` the scenario's object index). Use as a context manager, or call :meth:`close`.
    In moving traffic (``sc.traffic``) ``boxes`` is where they stood at the start and
    :meth:`traffic_boxes` where they are now.
    """

    def __init__(self, sc: Scenario, cfg: PlannerConfig, net, route: RouteGeometry, *,
                 ego_driver: str = "external", gui: bool = False, seed: int = 0,
                 fcd_file: str | Path | None = None, drop_uninsertable: bool = False):
        if ego_driver not in EGO_DRIVERS:
            raise ValueError(f"ego_driver {ego_driver!r}: expected one of {', '.join(EGO_DRIVERS)}")
        self.sc, self.cfg, self.route = sc, cfg, route
        self.fcd_file = None if fcd_file is None else Path(fcd_file)
        sumo_drives = ego_driver == "sumo"
        self.moving = moving_traffic(sc.traffic)
        self._api = sumo.start(sc.network, gui=gui, step_length=sc.step_length, fcd_file=fcd_file, seed=seed,
                               extra=SUMO_DRIVER_OPTIONS if sumo_drives or self.moving else ())
        try:
            self.ids: list[str] = []
            self.boxes = self._setup(net, drop_uninsertable, sumo_drives)
            if self.moving:
                tc = self._api.constants
                self._row = {vid: i for i, vid in enumerate(self.ids)}
                self._vars = (tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_LENGTH, tc.VAR_WIDTH, tc.VAR_SPEED)
                self._api.vehicle.subscribeContext(EGO, tc.CMD_GET_VEHICLE_VARIABLE, TRAFFIC_RADIUS,
                                                   list(self._vars))
            if gui:
                self._track_ego()
            self.start_time = self._api.simulation.getTime()
        except BaseException:
            self.close()
            raise
        self._move = self._let_sumo_drive if sumo_drives else self._place_ego
        # SUMO inserts on the lane (no lateral or heading offset, no reversing start); ours is the scenario's
        self._state = self._read_state() if sumo_drives else start_state(sc, net)
        self._stepped = False

    def __enter__(self) -> SumoBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close SUMO (flushes the FCD output and names it, :func:`_name_fcd_output`); safe to call twice."""
        sumo.close(self._api)
        if self.fcd_file is not None:
            _name_fcd_output(self.fcd_file)

    # ---- per step ------------------------------------------------------------------
    def ego_state(self) -> State:
        """The ego's rear-axle state: ours as last placed (external driver) or as SUMO's driver left it."""
        return self._state

    def advance(self, state: State, s: float) -> str | None:
        """One step: the ego moves (to ``state`` or by SUMO's driver) and SUMO advances ``step_length``.

        ``s`` [m]: the ego's arc length along the route at the last
        observation (it picks the edge and lane ``moveToXY`` is told). Returns
        None, or why the episode ends here: ``route_end`` (SUMO's driver left
        the network at its route's end) or ``sumo_error: <SUMO's message>``.
        """
        try:
            return self._move(state, s)
        finally:
            self._stepped = True

    def _place_ego(self, state: State, s: float) -> str | None:
        # placed every step: skip one and SUMO drives the ego itself
        piece = self.route.piece_at(s)
        xf, yf, ang = to_sumo_pose(*state[:3], self.cfg.vehicle.front_offset)
        try:
            self._api.vehicle.moveToXY(EGO, piece.edge_id, piece.index, xf, yf, ang, keepRoute=2)
            self._api.simulationStep()
            self._api.vehicle.setPreviousSpeed(EGO, abs(state[3]))
        except Exception as e:  # the ego left SUMO (e.g. reached its route's end)
            return _sumo_error(e)
        self._state = state
        return None

    def _let_sumo_drive(self, _state: State, _s: float) -> str | None:
        try:
            if self._stepped:  # the first state is the one SUMO's insertion step left
                self._api.simulationStep()
            if EGO not in self._api.vehicle.getIDList():
                return "route_end"
            self._state = self._read_state()
        except Exception as e:
            return _sumo_error(e)
        return None

    def _read_state(self) -> State:
        xf, yf = self._api.vehicle.getPosition(EGO)
        x, y, yaw = from_sumo_pose(xf, yf, self._api.vehicle.getAngle(EGO), self.cfg.vehicle.front_offset)
        return float(x), float(y), float(yaw), float(self._api.vehicle.getSpeed(EGO))

    def ego_collided(self) -> bool:
        """Whether SUMO's own collision check flagged the ego in the last step (a cross-check of ours).

        That check is lane-based: a vehicle SUMO has on the ego's lane is hit once their extents along the
        lane overlap, whatever the lateral gap, reported at the step the overlap begins (README, "Metrics")."""
        return EGO in self._api.simulation.getCollidingVehiclesIDList()

    def traffic_boxes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Moving traffic: the other vehicles within :data:`TRAFFIC_RADIUS` of the ego after the last step,
        from the context subscription: ``(boxes (N, 5) [cx, cy, yaw, length, width], rows (N,) int,
        speeds (N,) [m/s])``, ``rows`` each vehicle's row of :attr:`boxes` (its object), ordered by it."""
        got = self._api.vehicle.getContextSubscriptionResults(EGO) or {}
        pos, ang, ln, wd, sp = self._vars
        out, rows, speeds = [], [], []
        for vid, r in got.items():
            if vid == EGO or vid not in self._row:
                continue
            (xf, yf), length = r[pos], float(r[ln])
            out.append((*from_sumo_pose(xf, yf, r[ang], length / 2), length, float(r[wd])))
            rows.append(self._row[vid])
            speeds.append(float(r[sp]))
        order = np.argsort(rows, kind="stable")
        return (np.array(out, dtype=np.float64).reshape(-1, 5)[order], np.array(rows, dtype=np.int64)[order],
                np.array(speeds, dtype=np.float64)[order])

    def ego_lane(self) -> str:
        """The SUMO lane id the ego is on (``""`` while SUMO has it off any lane)."""
        return self._api.vehicle.getLaneID(EGO)

    def stop_signal_ahead(self) -> tuple[str, float] | None:
        """``(tls id, distance [m] from the ego's front bumper)`` of the ego's next signal if it shows
        red, yellow or red-yellow for the ego's link, else None."""
        tls = self._api.vehicle.getNextTLS(EGO)
        if not tls:
            return None
        tls_id, _link, dist, state = tls[0]
        return (tls_id, dist) if state.lower() in STOP_STATES else None

    # ---- set-up ----------------------------------------------------------------------
    def _setup(self, net, drop_uninsertable: bool, sumo_drives: bool) -> np.ndarray:
        """Add the ego and the frozen vehicles, set the signals; returns the frozen boxes ``(N, 5)``.

        ``sumo_drives``: the ego departs at ``v0`` on its lane and SUMO drives
        it; otherwise SUMO never moves it itself.
        """
        api, sc, veh = self._api, self.sc, self.cfg.vehicle
        type_of = self._vehicle_types(sumo_drives)
        api.route.add("ego_route", list(sc.route))
        # insert the ego on its lane; moveToXY puts it at the exact start pose
        front = sc.ego_pos + veh.front_offset
        lane_len = float(arclength(net.lane_shape(f"{sc.route[0]}_{sc.ego_lane}"))[-1])
        depart = min(net.sumo_lane_pos(sc.route[0], sc.ego_lane, min(front, lane_len)),
                     net.edge(sc.route[0]).getLanes()[sc.ego_lane].getLength())
        api.vehicle.add(EGO, "ego_route", typeID=EGO_TYPE, depart="now", departLane=str(sc.ego_lane),
                        departPos=f"{depart:.3f}", departSpeed="0")
        for i, o in enumerate(sc.objects):
            vid = f"obj{i}"
            api.route.add(f"route_{vid}", list(o.route) if self.moving and o.route else [o.edge])
            # SUMO's departPos is the front bumper, in (scaled) lane coordinates
            pos = net.sumo_lane_pos(o.edge, o.lane, o.pos + o.length / 2)
            api.vehicle.add(vid, f"route_{vid}", typeID=type_of[(o.length, o.width)], depart="now",
                            departLane=str(o.lane), departPos=f"{pos:.3f}", departSpeed="0")
        for s in sc.signals:
            n_links = len(api.trafficlight.getRedYellowGreenState(s.tls))
            api.trafficlight.setRedYellowGreenState(s.tls, signal_string(s.state, n_links))
        api.simulationStep()
        present = self._check_inserted(drop_uninsertable)
        if sumo_drives:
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
            if self.moving:  # inserted at rest (SUMO's insertion gap), then on at its speed: SUMO's to drive
                if o.speed:
                    api.vehicle.setPreviousSpeed(vid, o.speed)
            else:
                api.vehicle.setSpeed(vid, 0.0)
                api.vehicle.setLaneChangeMode(vid, 0)
            self.ids.append(vid)
            xf, yf = api.vehicle.getPosition(vid)
            # box centre: half a length behind the front bumper
            cx, cy, yaw = from_sumo_pose(xf, yf, api.vehicle.getAngle(vid), o.length / 2)
            boxes.append((cx, cy, yaw, o.length, o.width))
        return np.array(boxes, dtype=np.float64).reshape(-1, 5)

    def _vehicle_types(self, sumo_drives: bool) -> dict[tuple[float, float], str]:
        """The ego's type and one per distinct frozen-vehicle ``(length, width)`` [m]; returns size -> type id."""
        api, veh, dyn = self._api, self.cfg.vehicle, self.cfg.dynamics
        api.vehicletype.copy("DEFAULT_VEHTYPE", EGO_TYPE)
        api.vehicletype.setLength(EGO_TYPE, veh.length)
        api.vehicletype.setWidth(EGO_TYPE, veh.width)
        api.vehicletype.setMinGap(EGO_TYPE, 0.0)
        if sumo_drives:  # the same limits as our dynamics, speed exactly vd
            api.vehicletype.setAccel(EGO_TYPE, dyn.max_accel)
            api.vehicletype.setDecel(EGO_TYPE, dyn.max_accel)
            api.vehicletype.setSpeedFactor(EGO_TYPE, 1.0)
            api.vehicletype.setSpeedDeviation(EGO_TYPE, 0.0)
        # types, not vehicle.setLength, which makes per-vehicle types that an FCD replay cannot resolve
        type_of = {}
        for j, (length, width) in enumerate(sorted({(o.length, o.width) for o in self.sc.objects})):
            tid = f"{FROZEN_TYPE}{j}"
            api.vehicletype.copy("DEFAULT_VEHTYPE", tid)
            if not self.moving:  # moving traffic keeps SUMO's standstill gap (2.5 m), as in the warm-up
                api.vehicletype.setMinGap(tid, 0.0)
            api.vehicletype.setLength(tid, length)
            api.vehicletype.setWidth(tid, width)
            type_of[(length, width)] = tid
        return type_of

    def _check_inserted(self, drop_uninsertable: bool) -> set[str]:
        """The vehicle ids SUMO inserted; SimError naming those it could not (the uninsertable frozen
        vehicles are withdrawn instead with ``drop_uninsertable``)."""
        api, sc = self._api, self.sc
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
        return present

    def _track_ego(self) -> None:
        try:  # follow the ego in sumo-gui's main view
            self._api.gui.trackVehicle("View #0", EGO)
        except Exception:  # the view name differs in some setups; watching still works
            pass


def _sumo_error(e: Exception) -> str:
    """The end reason of an episode that SUMO broke off, its message on one line."""
    return f"sumo_error: {' '.join(str(e).split())}"


def start_state(sc: Scenario, net) -> State:
    """The scenario's start state: rear axle at ``ego.pos`` [m] along its lane, ``ego.lateral`` [m] off it,
    heading the lane's plus ``h0_deg``, speed ``v0`` [m/s]."""
    p0, lane_yaw = net.lane_point(sc.route[0], sc.ego_lane, sc.ego_pos, sc.ego_lateral)
    return float(p0[0]), float(p0[1]), float(lane_yaw + math.radians(sc.h0_deg)), float(sc.v0)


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


# ---- random traffic (the warm-up of sim.random_episode) -------------------------------------
@dataclass(frozen=True)
class Standing:
    """A vehicle where the traffic left it: ``lane`` id, ``pos`` its front bumper in SUMO's lane
    coordinate [m] (scaled to the lane's length attribute), ``length`` and ``width`` [m]."""

    lane: str
    pos: float
    length: float
    width: float
    speed: float = 0.0  # [m/s]
    route: tuple[str, ...] = ()  # its edges from the one it is on to its route's end


def run_traffic(net_path: str | Path, seed: int, step_length: float, trips: Sequence[tuple[Sequence[str], float]],
                until: float) -> list[Standing]:
    """Drive ``trips`` (each ``(edges, depart [s])``: best lane, random position, maximum speed) with
    SUMO's own drivers at ``step_length`` [s] until SUMO's clock reaches ``until`` [s]; where every
    vehicle then in the network stands."""
    api = sumo.start(net_path, step_length=step_length, seed=seed)
    try:
        for i, (edges, depart) in enumerate(trips):
            api.route.add(f"w{i}", list(edges))
            api.vehicle.add(f"t{i}", f"w{i}", depart=f"{depart:.1f}", departLane="best", departPos="random",
                            departSpeed="max")
        while api.simulation.getTime() < until:
            api.simulationStep()
        v = api.vehicle
        return [Standing(v.getLaneID(i), v.getLanePosition(i), v.getLength(i), v.getWidth(i), v.getSpeed(i),
                         tuple(v.getRoute(i)[v.getRouteIndex(i):])) for i in v.getIDList()]
    finally:
        sumo.close(api)
