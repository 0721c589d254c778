"""Scenarios as data: one JSON file per scenario.

Format (all lengths metres, speeds m/s, angles degrees, times seconds)::

    {
      "name": "follow_lane",                       # defaults to the file name
      "description": "free text",
      "network": "straight",                       # see "Network paths" below
      "route": ["S0", "S1"],                       # edge ids, in driving order
      "target_lane": 1,                            # lane index the planner is asked to follow
                                                   #   (0 = rightmost; clamped at lane drops)
      "ego": {"lane": 1,                           # lane index on route[0]
              "pos": 20.0,                         # rear-axle arc length along that lane's shape
              "lateral": 0.0,                      # rear-axle offset from the lane centre (+left)
              "v0": 5.0, "h0_deg": 0.0},           # initial speed (required, >= 0); heading relative to the lane
      "vd": 5.0,                                   # desired speed, >= 0 (0 is forced while a light is red)
      "objects": [{"edge": "S0", "lane": 1, "pos": 60.0,   # box centre, arc length along the lane
                   "length": 5.0, "width": 1.8}],          # optional, these are the defaults
      "signals": [{"tls": "J", "state": "red"}],  # held for the whole episode: red, yellow, green,
                                                   #   or a full SUMO state string ("rrGG...")
      "time_limit": 12.0,                          # > 0
      "step_length": 0.1,                          # SUMO step (optional, > 0)
      "criterion": {"kind": "follow_lane", ...}    # see sim/criteria.py for kinds and thresholds;
                                                   #   a list of such objects: all must pass
    }

Every number must be finite (a JSON ``NaN`` or ``Infinity`` is refused with
the field's name, :func:`sim.checks.number`).

Network paths: an absolute path; or a path relative to the scenario file's
folder; or a name in the repository's ``networks/`` folder (``.net.xml`` may
be left off); or ``$SUMO_HOME/...`` (also ``${SUMO_HOME}/...``): relative to
the SUMO installation :func:`sim.sumo.sumo_home` finds (the variable, else
the eclipse-sumo wheel's ``sumo`` package), so a file that names a network
shipped with SUMO works on any machine. Objects are added to SUMO as
vehicles and frozen for the whole episode.

Moving traffic (``"traffic": "moving"`` or ``"extrapolated"``, written by random
episodes run with ``--traffic``, :mod:`sim.random_episode`; the default
``"frozen"`` is never written): the objects keep driving under SUMO's own models from the
start, each from ``speed`` [m/s] along ``route`` (its edges from ``edge`` on,
both optional object keys that random episodes write; without them an object
starts at rest and drives to the end of its edge). Scenario files keep frozen
objects.

Validation (:func:`from_dict`, every failure one :class:`SimError` line):
unknown keys anywhere (top level, ``ego``, each object and signal), lanes
that passenger cars may not use (the ego's and every object's), and a start
the loop would end at once: the ego's box (the default 4.5 x 1.8 m,
:class:`planner.config.VehicleConfig`) with a corner more than
:data:`sim.observe.OFFROAD_TOL` outside the road, or overlapping an object.

Positions are arc lengths along the lane *shape*, not SUMO lane positions
(which SUMO scales on curves); :mod:`sim.loop` converts.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sim.checks import number
from sim.criteria import check_criterion_spec
from sim.errors import SimError
from sim.network import VCLASS, load_network

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
NETWORK_DIR = Path(__file__).resolve().parents[1] / "networks"

PAPER_SUITE = (
    "follow_lane", "lane_change_left_to_right", "around_object", "lane_change_avoid_object",
    "lane_change_slow", "right_to_left_avoid_objects", "reverse_then_forward", "red_light_stop",
)

SIGNAL_WORDS = {"red": "r", "yellow": "y", "green": "G"}

# every key a scenario file may hold, in the order the messages list them
KEYS = ("name", "description", "network", "route", "target_lane", "ego", "vd", "objects", "signals",
        "time_limit", "step_length", "criterion", "traffic")
EGO_KEYS = ("lane", "pos", "lateral", "v0", "h0_deg")
OBJECT_KEYS = ("edge", "lane", "pos", "length", "width", "speed", "route")
# the other vehicles stand still (the paper's assumption); or SUMO drives them and the planner sees them standing
# where they are at each step (moving), or also where constant velocity takes them over its horizon (extrapolated)
TRAFFIC_MODES = ("frozen", "moving", "extrapolated")


SIGNAL_KEYS = ("tls", "state")
SUMO_HOME_PREFIXES = ("$SUMO_HOME/", "${SUMO_HOME}/")


@dataclass(frozen=True)
class ObjectSpec:
    """A frozen vehicle: box centre at arc length ``pos`` [m] along lane ``lane`` of ``edge``.

    In moving traffic it starts at ``speed`` [m/s] (None: at rest) on ``route`` (its edges, the first
    ``edge``; None: ``edge`` alone); frozen traffic ignores both."""

    edge: str
    lane: int
    pos: float
    length: float = 5.0
    width: float = 1.8
    speed: float | None = None
    route: tuple[str, ...] | None = None

    def to_dict(self) -> dict:
        """The file format: ``speed`` and ``route`` only where given (a frozen record stays as it was)."""
        d = {"edge": self.edge, "lane": self.lane, "pos": self.pos, "length": self.length, "width": self.width}
        if self.speed is not None:
            d["speed"] = self.speed
        if self.route is not None:
            d["route"] = list(self.route)
        return d


@dataclass(frozen=True)
class SignalSpec:
    tls: str
    state: str  # "red" | "yellow" | "green" | a SUMO state string


@dataclass(frozen=True)
class Scenario:
    """A loaded, validated scenario (see the module docstring for the file format)."""

    name: str
    network: str
    route: tuple[str, ...]
    target_lane: int
    ego_lane: int
    ego_pos: float
    ego_lateral: float
    v0: float
    h0_deg: float
    vd: float
    time_limit: float
    criterion: tuple[dict, ...]
    objects: tuple[ObjectSpec, ...] = ()
    signals: tuple[SignalSpec, ...] = ()
    step_length: float = 0.1
    description: str = ""
    source: str = ""
    traffic: str = "frozen"  # TRAFFIC_MODES

    def to_dict(self) -> dict:
        """The scenario in its file format (:func:`from_dict` reads it back: episode records rerun exactly)."""
        d = {"name": self.name, "description": self.description, "network": self.network,
             "route": list(self.route), "target_lane": self.target_lane,
             "ego": {"lane": self.ego_lane, "pos": self.ego_pos, "lateral": self.ego_lateral, "v0": self.v0,
                     "h0_deg": self.h0_deg},
             "vd": self.vd, "objects": [o.to_dict() for o in self.objects],
             "signals": [asdict(s) for s in self.signals], "time_limit": self.time_limit,
             "step_length": self.step_length, "criterion": list(self.criterion)}
        if self.traffic != "frozen":  # frozen, the default, is not written: frozen records stay as they were
            d["traffic"] = self.traffic
        return d


def shipped() -> list[str]:
    """Names of the scenarios shipped in ``sim/scenarios``."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.json"))


def resolve_network(ref: str, base: Path) -> Path:
    """The network file a scenario's ``network`` names (see "Network paths" in the module docstring)."""
    for prefix in SUMO_HOME_PREFIXES:
        if ref.startswith(prefix):
            from sim.sumo import sumo_home

            return (Path(sumo_home()) / ref[len(prefix):]).resolve()
    p = Path(ref)
    if p.is_absolute():
        return p
    for cand in (base / p, NETWORK_DIR / p, NETWORK_DIR / f"{ref}.net.xml"):
        if cand.is_file():
            return cand.resolve()
    return (base / p).resolve()


def load_scenario(ref: str | Path) -> Scenario:
    """A shipped scenario by name, or a scenario file by path; validated against its network.

    Raises :class:`SimError` with one line for: unknown name, unreadable or
    malformed file, missing/non-XML network, network without drivable
    lanes, unknown edges, a route that does not connect, bad positions.
    """
    ref = str(ref)
    path = Path(ref)
    if not (path.suffix == ".json" or path.is_file()):
        path = SCENARIO_DIR / f"{ref}.json"
        if not path.is_file():
            raise SimError(f"unknown scenario {ref!r}; shipped: {', '.join(shipped())} (or give a .json path)")
    if not path.is_file():
        raise SimError(f"scenario file not found: {ref}")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SimError(f"{path}: not a readable scenario file ({e})") from None
    return from_dict(data, base=path.parent, name=path.stem, source=str(path))


def from_dict(data: dict, base: Path = Path("."), name: str = "scenario", source: str = "") -> Scenario:
    """Build and validate a :class:`Scenario` from its JSON mapping."""
    where = source or name
    _check_keys(data, where)
    sc = _parse(data, base, name, source, where)
    _check_values(sc, where)
    _check_on_network(sc, where)
    return sc


def _check_keys(data: dict, where: str) -> None:
    """The mapping's shape: an object with the required keys and no unknown ones, lists of objects."""
    if not isinstance(data, dict):
        raise SimError(f"{where}: a scenario must be a JSON object")
    known_keys(data, KEYS, where)
    for key in ("network", "route", "ego", "vd", "time_limit", "criterion"):
        if key not in data:
            raise SimError(f"{where}: missing key {key!r}")
    ego = data["ego"]
    if not isinstance(ego, dict):
        raise SimError(f"{where}: 'ego' must be an object")
    known_keys(ego, EGO_KEYS, f"{where}: ego")
    for field_, keys in (("objects", OBJECT_KEYS), ("signals", SIGNAL_KEYS)):
        items = data.get(field_, [])
        if not isinstance(items, list):
            raise SimError(f"{where}: '{field_}' must be a list of objects")
        for i, item in enumerate(items):
            if not isinstance(item, dict):
                raise SimError(f"{where}: {field_}[{i}] must be an object ({{{', '.join(keys)}}}), got {item!r}")
            known_keys(item, keys, f"{where}: {field_}[{i}]")
    if "v0" not in ego:  # no silent default: a start at rest and one at speed are different scenarios
        raise SimError(f"{where}: missing key 'ego.v0' (the initial speed, m/s)")


def _parse(data: dict, base: Path, name: str, source: str, where: str) -> Scenario:
    """The Scenario of ``data`` (its keys checked), every number range-checked."""
    ego = data["ego"]

    def num(value, field: str, **bounds) -> float:
        return number(value, f"{where}: {field}", **bounds)

    def index(value, field: str) -> int:
        """A lane index: a whole number >= 0 (a JSON 1.0 is 1; 1.5, NaN, Infinity, true or "1" are refused)."""
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not (isinstance(value, int) or (math.isfinite(value) and value.is_integer())) or value < 0:
            raise SimError(f"{where}: {field} must be a lane index (a whole number >= 0), got {value!r}")
        return int(value)

    try:
        route = tuple(str(e) for e in data["route"])
        objects = tuple(ObjectSpec(str(o["edge"]), index(o["lane"], f"objects[{i}].lane"), num(o["pos"], f"objects[{i}].pos", unit="m"),
                                   num(o.get("length", 5.0), f"objects[{i}].length", above=0, unit="m"),
                                   num(o.get("width", 1.8), f"objects[{i}].width", above=0, unit="m"),
                                   None if o.get("speed") is None
                                   else num(o["speed"], f"objects[{i}].speed", at_least=0, unit="m/s"),
                                   None if o.get("route") is None else tuple(str(e) for e in o["route"]))
                        for i, o in enumerate(data.get("objects", [])))
        traffic = str(data.get("traffic", "frozen"))
        signals = tuple(SignalSpec(str(s["tls"]), str(s["state"])) for s in data.get("signals", []))
        sc = Scenario(
            name=str(data.get("name", name)), network=str(resolve_network(str(data["network"]), base)),
            route=route, target_lane=index(data.get("target_lane", ego.get("lane", 0)), "target_lane"),
            ego_lane=index(ego.get("lane", 0), "ego.lane"), ego_pos=num(ego.get("pos", 0.0), "ego.pos", unit="m"),
            ego_lateral=num(ego.get("lateral", 0.0), "ego.lateral", unit="m"),
            # SUMO inserts a vehicle moving forward only (a negative departSpeed is an error there)
            v0=num(ego["v0"], "ego.v0", at_least=0, unit="m/s"),
            h0_deg=num(ego.get("h0_deg", 0.0), "ego.h0_deg", unit="deg"),
            vd=num(data["vd"], "vd", at_least=0, unit="m/s"),
            time_limit=num(data["time_limit"], "time_limit", above=0, unit="s"),
            criterion=tuple(dict(c) for c in (data["criterion"] if isinstance(data["criterion"], list)
                                               else [data["criterion"]])), objects=objects, signals=signals,
            step_length=num(data.get("step_length", 0.1), "step_length", above=0, unit="s"),
            description=str(data.get("description", "")), source=source, traffic=traffic)
    except (KeyError, TypeError, ValueError) as e:
        raise SimError(f"{where}: malformed scenario ({type(e).__name__}: {e})") from None
    return sc


def _check_values(sc: Scenario, where: str) -> None:
    """What the file alone can get wrong: an empty route, an unknown traffic mode, object routes,
    criteria, signal states."""
    route, objects, signals, traffic = sc.route, sc.objects, sc.signals, sc.traffic
    if not route:
        raise SimError(f"{where}: empty route")
    if traffic not in TRAFFIC_MODES:
        raise SimError(f"{where}: traffic {traffic!r}: expected one of {', '.join(TRAFFIC_MODES)}")
    for i, o in enumerate(objects):
        if o.route is not None and (not o.route or o.route[0] != o.edge):
            raise SimError(f"{where}: objects[{i}].route must start at its edge {o.edge!r}, got {list(o.route)}")
    if not sc.criterion:
        raise SimError(f"{where}: empty criterion list")
    for spec in sc.criterion:
        check_criterion_spec(spec, where)
    for s in signals:
        if s.state not in SIGNAL_WORDS and not set(s.state) <= set("rRyYgGsuoO"):
            raise SimError(f"{where}: signal state {s.state!r} is not red/yellow/green or a SUMO state string")


def _check_on_network(sc: Scenario, where: str) -> None:
    """The scenario against its network: edges, lanes, the route's connections, positions, signals, a
    start on the road and clear of objects."""
    route, objects, signals = sc.route, sc.objects, sc.signals
    net = load_network(sc.network)  # SimError for missing / non-XML / no drivable lanes
    for e in route:
        net.edge(e)
    top = max(lane.getIndex() for e in route for lane in net.car_lanes(e))
    if sc.target_lane > top:  # clamped at a lane drop, but a lane that no route edge has is a typo
        raise SimError(f"{where}: target_lane {sc.target_lane} is on no edge of the route (its {VCLASS} "
                       f"lanes' indices are at most {top})")
    geom = net.route(route, sc.target_lane)  # SimError if the route does not connect
    net.lane_point(route[0], sc.ego_lane, sc.ego_pos, sc.ego_lateral)
    car_lane(net, route[0], sc.ego_lane, f"{where}: ego")
    for i, o in enumerate(objects):
        net.lane_point(o.edge, o.lane, o.pos)
        car_lane(net, o.edge, o.lane, f"{where}: objects[{i}]")
    for s in signals:
        if s.tls not in {t.getID() for t in net.net.getTrafficLights()}:
            raise SimError(f"{where}: no traffic light {s.tls!r} in {Path(sc.network).name}")
    check_start(sc, net, geom, where)


def known_keys(mapping: dict, keys: tuple[str, ...], where: str) -> None:
    """SimError naming the first key of ``mapping`` that is not one of ``keys`` (and listing those)."""
    unknown = [k for k in mapping if k not in keys]
    if unknown:
        raise SimError(f"{where}: unknown key {unknown[0]!r} (expected: {', '.join(keys)})")


def car_lane(net, edge_id: str, index: int, where: str) -> None:
    """SimError where lane ``index`` of ``edge_id`` is closed to passenger cars (the ego and the frozen
    vehicles are passenger cars), naming the lane, the classes it allows and the edge's car lanes."""
    from sim.network import allowed_classes

    lane = net.edge(edge_id).getLanes()[index]
    if lane.allows(VCLASS):
        return
    cars = [str(la.getIndex()) for la in net.edge(edge_id).getLanes() if la.allows(VCLASS)]
    raise SimError(f"{where}: lane {lane.getID()} is closed to {VCLASS} cars (it allows: "
                   f"{allowed_classes(lane)}); {VCLASS} lanes of edge {edge_id!r}: "
                   f"{', '.join(cars) or 'none'}")


def start_boxes(sc: Scenario, net) -> tuple[np.ndarray, np.ndarray, float]:
    """The start's boxes ``[cx, cy, yaw, length, width]``: the ego's ``(5,)`` (rear axle at ``ego.pos``
    along its lane's shape, ``ego.lateral`` off it, the lane's heading + ``h0_deg``; the default vehicle
    size) and the objects' ``(N, 5)`` (box centre at ``pos`` along its lane's shape, the lane's heading);
    and the ego's rear overhang [m]. The loop's are SUMO's placements of the same; on a curve an object's
    may differ from these by centimetres."""
    from planner.config import VehicleConfig

    veh = VehicleConfig()
    p0, lane_yaw = net.lane_point(sc.route[0], sc.ego_lane, sc.ego_pos, sc.ego_lateral)
    yaw = lane_yaw + math.radians(sc.h0_deg)
    ego = np.array([p0[0] + veh.center_offset * math.cos(yaw), p0[1] + veh.center_offset * math.sin(yaw), yaw,
                    veh.length, veh.width])
    objs = []
    for o in sc.objects:
        c, o_yaw = net.lane_point(o.edge, o.lane, o.pos)
        objs.append((c[0], c[1], o_yaw, o.length, o.width))
    return ego, np.array(objs, dtype=np.float64).reshape(-1, 5), veh.rear_overhang


def check_start(sc: Scenario, net, geom, where: str) -> None:
    """SimError for a start the loop would end at its first step: the ego's box off the road (a corner
    more than ``OFFROAD_TOL`` outside the route's boundaries, the loop's test) or overlapping an object's.
    (Objects overlapping each other are left to SUMO, which refuses to insert them, one SimError line at
    set-up: a random episode's frozen traffic, clamped onto its lanes, may touch, and its episode drops
    what SUMO cannot insert, ``drop_uninsertable``.)"""
    from sim.boxes import axes, corners, sat_gap
    from sim.observe import OFFROAD_TOL

    ego, objs, overhang = start_boxes(sc, net)
    ec = corners(*ego)  # (1, 4, 2)
    rear_axle = np.array(ego[:2]) - (ego[3] / 2 - overhang) * np.array([math.cos(ego[2]), math.sin(ego[2])])
    excess = float(geom.outside(ec[0], geom.project(rear_axle)[0]).max())
    if excess > OFFROAD_TOL:
        raise SimError(f"{where}: the ego's start is off the road: a corner of its {ego[3]:g} x {ego[4]:g} m box "
                       f"lies {excess:.2f} m outside the road (more than {OFFROAD_TOL:g} m; ego lane {sc.ego_lane}, "
                       f"pos {sc.ego_pos:g}, lateral {sc.ego_lateral:g}, h0_deg {sc.h0_deg:g})")
    if not len(objs):
        return
    gap = sat_gap(ec, axes(ego[2]), corners(*objs.T), axes(objs[:, 2]))  # <= 0: the boxes overlap
    hit = np.flatnonzero(gap <= 0.0)
    if len(hit):
        i = int(hit[0])
        o = sc.objects[i]
        raise SimError(f"{where}: the ego's start overlaps objects[{i}] (the ego's box spans "
                       f"{sc.ego_pos - overhang:g} to {sc.ego_pos - overhang + ego[3]:g} m along "
                       f"{sc.route[0]}_{sc.ego_lane}, the object's {o.pos - o.length / 2:g} to "
                       f"{o.pos + o.length / 2:g} m along {o.edge}_{o.lane}): move one of them")


def signal_string(state: str, n_links: int) -> str:
    """A full SUMO state string for a word (all links the same) or a string given as is."""
    if state in SIGNAL_WORDS:
        return SIGNAL_WORDS[state] * n_links
    if len(state) != n_links:
        raise SimError(f"signal state {state!r} has {len(state)} links, the traffic light has {n_links}")
    return state
