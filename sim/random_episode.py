"""Random closed-loop episodes on any SUMO network.

:func:`random_scenario` turns ``(network, seed)`` into an ordinary
:class:`sim.scenario.Scenario`, which :func:`sim.loop.run_episode` runs:

1. a start lane (passenger, drawn by length, as :mod:`sim.scenes`) and a
   random route from it through the network's connections
   (:meth:`sim.scenes.NetworkSampler.random_route`), long enough for the time
   limit at the desired speed;
2. traffic: ``vehicles`` cars on random routes depart over the first 70% of a
   ``warmup`` period (SUMO at 0.5 s steps, signals running their programs);
3. at the end of the warm-up every car on a normal lane becomes a frozen
   object where it stands (cars inside junctions are dropped: a frozen
   vehicle needs an edge to stand on), those near the ego's start box (1 m)
   or on its path within ``v0 + 8`` m ahead are removed (as training scenes
   leave that space free), and the ego is inserted with speed
   ``v0 = v0_fraction * vd``, ``vd`` = the start lane's speed limit, capped at
   ``vd_cap``; signals keep running their programs in the episode and a red
   or yellow one ahead becomes the loop's stop-line row.

Traffic (``traffic``): ``"frozen"`` as above, the paper's static obstacles; or
``"moving"``: the same episode (start, route, warm-up, the same cars where
they stand), but each car keeps its warm-up speed (a car behind the ego on its
path no faster than it can slow to the ego's in time, :func:`_no_closing_start`)
and the rest of its route and SUMO's drivers go on driving it
(:mod:`sim.backend`), the ego one of the vehicles they see; or ``"extrapolated"``: moving, and the planner sees each
car also where its speed and heading would take it over the horizon
(:func:`sim.loop.object_points`).

The episode passes (criterion ``progress``, see :mod:`sim.criteria`) with no
collision, no off-road, the route's end or the time limit reached, and
progress along the route unless blocked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.config import PlannerConfig
from sim.backend import run_traffic
from sim.errors import SimError
from sim.loop import offroad_excess
from sim.network import VCLASS, arclength
from sim.metrics import moving_traffic
from sim.scenario import Scenario, from_dict
from sim.scenes import GenConfig, NetworkSampler, check_network_path

WARMUP_STEP = 0.5  # [s] SUMO step during the warm-up (only the traffic's end positions matter)
MIN_START_LANE = 10.0  # [m]
MIN_ROUTE_AHEAD = 60.0  # [m] route needed ahead of the ego's start
MAX_TRIES = 50
START_INSIDE = 0.1  # [m] the start box stands at least this far inside the road
START_MAX_HEADING_DEG = 30.0  # [deg] the start lane's direction against the route centerline's
# moving traffic: a car behind the ego on its path starts no faster than it could slow to the ego's v0 in
# time, at SUMO's defaults for a passenger car (1 s reaction, 4.5 m/s^2), keeping CLOSING_MARGIN between
CLOSING_REACTION, CLOSING_DECEL, CLOSING_MARGIN = 1.0, 4.5, 2.0  # [s], [m/s^2], [m]


@dataclass(frozen=True)
class RandomEpisodeConfig:
    time_limit: float = 30.0  # [s] simulated time of the closed loop
    vd_cap: float = 15.0  # [m/s] desired speed = min(lane speed limit, vd_cap)
    warmup: float = 60.0  # [s] traffic warm-up before freezing
    vehicles_per_km: float = 25.0  # traffic: cars per km of passenger lane (capped by max_vehicles)
    max_vehicles: int = 150
    v0_fraction: float = 0.5  # ego's initial speed as a share of vd
    turnarounds: bool = False  # the ego's route may take U-turn connections (sim.scenes.NetworkSampler.random_route)
    traffic: str = "frozen"  # sim.scenario.TRAFFIC_MODES: the warm-up's cars frozen, or driving on


def random_scenario(net_path: str | Path, seed: int, cfg: PlannerConfig,
                    rc: RandomEpisodeConfig = RandomEpisodeConfig()) -> Scenario:
    """A random episode on ``net_path`` (see the module docstring); deterministic in ``seed``."""
    net = check_network_path(net_path)
    sampler = NetworkSampler(net, cfg, gen=GenConfig(turnarounds=rc.turnarounds))
    rng = np.random.default_rng(seed)
    starts = [i for i, s in enumerate(sampler.starts) if s[3] >= MIN_START_LANE]
    if not starts:
        raise SimError(f"{net.path}: no {VCLASS} lane of at least {MIN_START_LANE} m to start on")
    w = np.array([sampler.starts[i][3] for i in starts])
    veh = cfg.vehicle
    # a start whose route runs on for MIN_ROUTE_AHEAD (not into a dead end) and whose box is on that road
    for _ in range(MAX_TRIES):
        st = starts[int(rng.choice(len(starts), p=w / w.sum()))]
        edge_id, index, lane_id, length, _width, speed = sampler.starts[st]
        vd = float(min(speed, rc.vd_cap))
        route = sampler.random_route(edge_id, rng, length + vd * rc.time_limit + 30.0)
        pos = float(rng.uniform(0.0, max(length - veh.front_offset - 0.5, 0.0)))
        try:
            geom = net.route(route, index)
        except SimError:
            continue
        if geom.length - pos >= MIN_ROUTE_AHEAD and _starts_on_road(net, geom, route[0], index, pos, cfg):
            break
    else:
        raise SimError(f"{net.path}: no start found with {MIN_ROUTE_AHEAD:.0f} m of route ahead and the car "
                       f"on the road")

    objects = _warmup_traffic(net, sampler, rng, seed, rc)
    objects = _clear_start(net, geom, objects, route[0], index, pos, rc.v0_fraction * vd, cfg)
    if moving_traffic(rc.traffic):
        objects = _no_closing_start(net, geom, objects, route[0], index, pos, rc.v0_fraction * vd, cfg)
    data = {"name": episode_name(net_path, seed),
            "description": f"random episode on {net.path} (seed {seed})", "network": str(net.path),
            "route": list(route), "target_lane": index,
            "ego": {"lane": index, "pos": pos, "lateral": 0.0, "v0": rc.v0_fraction * vd, "h0_deg": 0.0},
            "vd": vd, "objects": objects, "time_limit": rc.time_limit, "criterion": {"kind": "progress"}}
    if moving_traffic(rc.traffic):
        data["traffic"] = rc.traffic
    else:  # frozen cars have no speed or route: the scenario (and its record) as before moving traffic
        for o in objects:
            o.pop("speed"), o.pop("route")
    return from_dict(data, name=data["name"], source=str(net.path))


def episode_name(net_path: str | Path, seed: int) -> str:
    """The name of :func:`random_scenario`'s episode (known before the episode is drawn)."""
    return f"random-{Path(net_path).name.split('.')[0]}-{seed}"


def _starts_on_road(net, geom, edge: str, index: int, pos: float, cfg: PlannerConfig) -> bool:
    """Whether the ego's start box lies inside the route's road and along its centerline.

    Not so at a lane whose shape folds back on itself (OSM artefacts such as a
    14 m edge drawn as a hairpin loop on spreewaldring): there the loop's
    own off-road test would end the episode at its first step.
    """
    veh = cfg.vehicle
    p0, yaw = net.lane_point(edge, index, pos)
    s, _, seg = geom.project(p0)
    centre = p0 + veh.center_offset * np.array((math.cos(yaw), math.sin(yaw)))
    excess = offroad_excess(geom, s, float(centre[0]), float(centre[1]), yaw, veh.length, veh.width)
    heading_err = (yaw - geom.heading(seg) + math.pi) % (2 * math.pi) - math.pi
    return excess <= -START_INSIDE and abs(heading_err) <= math.radians(START_MAX_HEADING_DEG)


def _warmup_traffic(net, sampler: NetworkSampler, rng: np.random.Generator, seed: int,
                    rc: RandomEpisodeConfig) -> list[dict]:
    """Run random traffic for ``rc.warmup`` s; the cars on normal lanes at its end as object specs."""
    lane_km = sum(s[3] for s in sampler.starts) / 1000.0
    n = int(min(rc.max_vehicles, max(3, round(rc.vehicles_per_km * lane_km))))
    w = np.array([s[3] for s in sampler.starts])
    trips = []
    for _ in range(n):
        edge_id = sampler.starts[int(rng.choice(len(sampler.starts), p=w / w.sum()))][0]
        edges = sampler.random_route(edge_id, rng, 2000.0)
        trips.append((edges, float(rng.uniform(0.0, 0.7 * rc.warmup))))
    out = []
    for car in run_traffic(net.path, seed, WARMUP_STEP, trips, rc.warmup):
        if not car.lane or car.lane.startswith(":"):
            continue
        e, idx = car.lane.rsplit("_", 1)
        shape_len = float(arclength(net.lane_shape(car.lane))[-1])
        sumo_len = net.edge(e).getLanes()[int(idx)].getLength()
        # SUMO's lane position is the front bumper in (scaled) lane coordinates; objects are box centres
        front = car.pos * (shape_len / sumo_len if sumo_len > 0 else 1.0)
        centre = min(max(front - car.length / 2, car.length / 2), shape_len - car.length / 2)
        if centre < car.length / 2:  # lane shorter than the car
            continue
        out.append({"edge": e, "lane": int(idx), "pos": float(centre), "length": float(car.length),
                    "width": float(car.width), "speed": float(car.speed), "route": list(car.route) or [e]})
    return out


ON_PATH = 2.5  # [m] an object whose centre lies this close to the route's centerline stands on the ego's path


def _on_route(net, geom, o: dict, s0: float) -> tuple[np.ndarray, float, float, float]:
    """Object ``o``'s world centre ``(2,)`` [m], heading [rad], and its arc length and signed lateral offset
    on the route's centerline ``geom`` [m], projected near the ego's ``s0``."""
    p, yaw = net.lane_point(o["edge"], o["lane"], o["pos"])
    s, lat, _ = geom.project(p, s0)
    return p, yaw, s, lat


def _clear_start(net, geom, objects: list[dict], edge: str, index: int, pos: float, v0: float,
                 cfg: PlannerConfig) -> list[dict]:
    """Make room for the ego (starting on ``edge``'s lane ``index`` at ``pos``, on route ``geom``): drop the
    objects on its path from 8 m behind its rear axle to ``v0 + 8`` m ahead of its front bumper (the free
    space that training scenes leave, :mod:`planner.synthetic`), and any other whose box comes within 1 m
    of the ego's start box."""
    from sim.loop import BoxChecker

    if not objects:
        return objects
    veh = cfg.vehicle
    p0, yaw0 = net.lane_point(edge, index, pos)
    s0 = geom.project(p0)[0]
    c = p0 + veh.center_offset * np.array((math.cos(yaw0), math.sin(yaw0)))
    placed = [_on_route(net, geom, o, s0) for o in objects]
    boxes = np.array([(p[0], p[1], yaw, o["length"], o["width"]) for o, (p, yaw, _, _) in zip(objects, placed)])
    gap = BoxChecker(boxes, veh.length + 2.0, veh.width + 2.0).lower_bound(c[0], c[1], yaw0)
    keep = []
    for o, (_, _, s, lat), g in zip(objects, placed, gap):
        on_path = abs(lat) < ON_PATH and s0 - 8.0 < s - o["length"] / 2 < s0 + veh.front_offset + v0 + 8.0
        if g > 0.0 and not on_path:
            keep.append(o)
    return keep


def _no_closing_start(net, geom, objects: list[dict], edge: str, index: int, pos: float, v0: float,
                      cfg: PlannerConfig) -> list[dict]:
    """Moving traffic: the cars on the ego's path (route ``geom``, the ego on ``edge``'s lane ``index`` at
    ``pos``) behind it start at most at the speed from which a driver reacting after ``CLOSING_REACTION``
    and braking at ``CLOSING_DECEL`` still slows to ``v0`` [m/s] ``CLOSING_MARGIN`` behind the ego's rear
    bumper (their places unchanged). Why: the ego starts at half the desired speed among cars driving at
    theirs; one closing fast from a few metres behind hits it whatever it plans (14 of the default
    planner's 25 moving-traffic collisions on seed 2 came in the first 2 s, most of them from behind)."""
    veh = cfg.vehicle
    s0 = geom.project(net.lane_point(edge, index, pos)[0])[0]
    b, tau = CLOSING_DECEL, CLOSING_REACTION
    out = []
    for o in objects:
        _, _, s, lat = _on_route(net, geom, o, s0)
        if abs(lat) < ON_PATH and s < s0 and o["speed"] > v0:
            gap = (s0 - veh.rear_overhang) - (s + o["length"] / 2) - CLOSING_MARGIN   # its front to our rear [m]
            # the largest closing speed x with x * tau + x^2 / (2 b) <= gap
            x = b * (math.sqrt(tau * tau + 2.0 * max(gap, 0.0) / b) - tau)
            o = {**o, "speed": float(min(o["speed"], v0 + x))}
        out.append(o)
    return out
