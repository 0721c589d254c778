"""Training scenes from real road geometry (any SUMO ``.net.xml``).

A scene is drawn as the closed loop would observe it, with the same code
(:mod:`sim.network` route geometry, :meth:`sim.observe.Observer.build`):

1. a start lane: any lane that allows passenger cars and is long enough to
   stand on (drawn with probability proportional to its length), a position
   along it, a lateral offset and a heading offset (as :mod:`planner.synthetic`);
2. a route: a random walk from the start edge through the network's passenger
   connections (no edge twice), long enough to cover the Scene's polylines;
   the target lane is the ego's own or (``p_lane_change``) another lane of the
   start edge, and :meth:`sim.network.Network.route` moves it to a lane that
   connects onward, so lane changes arise from the route itself;
3. static vehicles on the car lanes of the route's edges ahead of the ego
   (``POINTS_PER_VEHICLE`` points each, :func:`sim.observe.vehicle_points`);
4. a red-light row at a signalised stop line ahead, when one lies where a
   2.5 m/s^2 stop is possible (``p_red``), with ``vd = 0``.

Route geometry is built once per (route, target lane) and reused: each start
lane and target lane keep a pool of ``routes_per_lane`` random routes, drawn
from a seed of their own (not the caller's), so the pool is a function of the
network alone and is cached across calls without breaking reproducibility.
Scenes on one route are transformed into their ego frames in one batch.

Whatever cannot carry a car is skipped and counted in :class:`Skips` (never
an exception, never a non-finite Scene).
"""

from __future__ import annotations

import hashlib
import math
import re
import time
import weakref
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from planner.config import PlannerConfig, SyntheticConfig
from planner.scene import Scene
from planner.synthetic import MAX_HEADING_DEG, MAX_SPEED, MAX_VEHICLES, MIN_GAP, POINTS_PER_VEHICLE, VEHICLE_LENGTH
from sim.errors import SimError
from sim.network import VCLASS, Network, RouteGeometry, arclength, load_network, project_many
from sim.observe import Observer, stop_row, vehicle_points

MIN_START_LANE = 3.0  # [m] shortest lane the ego may start on
MIN_AHEAD = 20.0  # [m] route needed ahead of the ego; shorter (dead ends) is skipped
VEHICLE_GRID = 1.0  # [m] spacing of candidate static-vehicle positions along route lanes
MAX_ROUTE_EDGES = 40
ROUTE_SEED = 7_001  # seeds the pooled random routes (see the module docstring)

TURNAROUND = ("t", "T")  # sumolib connection directions of a U-turn
# Network -> {(scene config, vehicle length, routes per lane, turnarounds): {(start, slot, target): _Route | None}}
_POOLS: "weakref.WeakKeyDictionary[Network, dict]" = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class GenConfig:
    """Real-geometry sampling options (the rest comes from :class:`planner.config.SyntheticConfig`)."""

    p_lane_change: float = 0.3  # target lane drawn among the start edge's other lanes
    p_red: float = 0.5  # red-light row when a signalised stop line lies ahead in range
    routes_per_lane: int = 3  # random routes kept per start lane
    max_attempts: int = 20  # draws per requested scene before giving up
    turnarounds: bool = False  # random routes may take turnaround (U-turn) connections


class Skips(Counter):
    """Counts of skipped lanes / routes / scenes by reason (``reason -> count``)."""


@dataclass
class _Route:
    """A cached route: geometry, the window where its start edge projects, and candidate vehicle slots."""

    geom: RouteGeometry
    lo: int
    hi: int
    veh_s: np.ndarray  # (G,) route arc length of each candidate vehicle centre (approximate), sorted [m]
    veh_xy: np.ndarray  # (G, 2) [m]
    veh_yaw: np.ndarray  # (G,) [rad]
    observer: Observer
    rows: list[np.ndarray] = field(default_factory=list)  # stop-row points per stop line

    def locate(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centerline arc length ``(B,) [m]`` and segment ``(B,)`` of rear-axle points ``xy (B, 2)`` on the start edge."""
        s, _, seg = project_many(self.geom.center, self.geom.center_s, xy, self.lo, self.hi)
        return s, seg

    def observe(self, xy, yaw, v, vd, points, valid, stopped, located=None):
        """Scene arrays and finiteness ``(B,)`` for poses on this route (:meth:`sim.observe.Observer.build`)."""
        s, seg = located if located is not None else self.locate(xy)
        arrays, _, finite = self.observer.build(xy, yaw, v, vd, s, seg, points, valid, stopped)
        return arrays, finite


class NetworkSampler:
    """Draws Scenes from one network (see the module docstring)."""

    def __init__(self, net: Network, cfg: PlannerConfig, syn: SyntheticConfig = SyntheticConfig(),
                 gen: GenConfig = GenConfig(), skips: Skips | None = None):
        self.net, self.cfg, self.syn, self.gen = net, cfg, syn, gen
        self.skips = skips if skips is not None else Skips()
        self.need = cfg.scene.spacing * cfg.scene.n_points  # route length the polylines cover [m]
        self.starts: list[tuple[str, int, str, float, float, float]] = []  # edge, index, lane id, length, width, speed
        for e in net.net.getEdges(withInternal=False):
            for lane in e.getLanes():
                if not lane.allows(VCLASS):
                    self.skips["lane_not_for_cars"] += 1
                    continue
                shp = net.lane_shape(lane.getID())
                if len(shp) < 2:
                    self.skips["lane_degenerate_shape"] += 1
                    continue
                length = float(arclength(shp)[-1])
                if length < MIN_START_LANE:
                    self.skips["lane_too_short_to_start"] += 1
                    continue
                self.starts.append((e.getID(), lane.getIndex(), lane.getID(), length, lane.getWidth(),
                                    lane.getSpeed()))
        if not self.starts:
            raise SimError(f"{net.path}: no lane allows {VCLASS} vehicles over at least {MIN_START_LANE} m")
        w = np.array([s[3] for s in self.starts])
        self._p = w / w.sum()
        pools = _POOLS.setdefault(net, {})
        self._pool: dict[tuple[int, int, int], _Route | None] = pools.setdefault(
            (cfg.scene, gen.routes_per_lane, gen.turnarounds), {})
        self._slots: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    # ---- routes ----------------------------------------------------------------
    def random_route(self, edge_id: str, rng: np.random.Generator, length: float) -> tuple[str, ...]:
        """Edges of a random walk from ``edge_id`` along passenger connections, about ``length`` [m] long.

        Stops early at a dead end or where every onward edge is already on the
        route (loops). Turnaround connections (SUMO direction ``t``) are not
        taken unless ``GenConfig.turnarounds``: SUMO draws them between the
        two directions' inner lanes, a half circle of ~3.9 m radius on
        fokr_bs, whose road (3.2 m lanes) spans 2.3-5.5 m from the turning
        centre; the car's box at full lock (40 deg, wheelbase 2.7 m) sweeps
        2.3-5.5 m, the whole road with no margin.
        """
        edges = [edge_id]
        total = self.net.edge(edge_id).getLength()
        while total < length and len(edges) < MAX_ROUTE_EDGES:
            nxt = [t.getID() for t in self.net.edge(edges[-1]).getOutgoing()
                   if t.getID() not in edges and any(self.gen.turnarounds or c.getDirection() not in TURNAROUND
                                                     for c in self.net.connections(edges[-1], t.getID()))]
            if not nxt:
                break
            edges.append(nxt[int(rng.integers(len(nxt)))])
            total += self.net.edge(edges[-1]).getLength()
        return tuple(edges)

    def _lane_slots(self, lane) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Candidate vehicle centres on a lane every ``VEHICLE_GRID`` m: ``(pos (G,), xy (G, 2), yaw (G,))``."""
        lane_id = lane.getID()
        if lane_id not in self._slots:
            shp = self.net.lane_shape(lane_id)
            half = VEHICLE_LENGTH / 2
            pos = np.arange(half, float(arclength(shp)[-1]) - half + 1e-9, VEHICLE_GRID) if len(shp) > 1 \
                else np.zeros(0)
            xy, yaw = self.net.lane_points(lane_id, pos, np.zeros(len(pos))) if len(pos) else \
                (np.zeros((0, 2)), np.zeros(0))
            self._slots[lane_id] = (pos, xy, yaw)
        return self._slots[lane_id]

    def _route(self, start: int, slot: int, target: int) -> _Route | None:
        """Pooled route ``slot`` of start lane ``start`` with ``target`` lane; None (counted) if unusable."""
        key = (start, slot, target)
        if key in self._pool:
            return self._pool[key]
        edge_id, index, lane_id, length = self.starts[start][:4]
        rng = np.random.default_rng([ROUTE_SEED, start, slot, target])
        edges = self.random_route(edge_id, rng, length + self.need + MIN_AHEAD)
        try:
            geom = self.net.route(edges, target)
        except SimError:
            self.skips["route_error"] += 1
            self._pool[key] = None
            return None
        if not (np.isfinite(geom.center).all() and np.isfinite(geom.left).all() and np.isfinite(geom.right).all()) \
                or len(geom.center) < 2 or len(geom.left) < 2 or len(geom.right) < 2:
            self.skips["route_degenerate_geometry"] += 1
            self._pool[key] = None
            return None
        # the ego stands on the start edge: project only onto its stretch (a route passing near
        # itself later must not capture the projection)
        first_end = geom.edge_s[edges[1]] if len(edges) > 1 else geom.length
        lo, hi = geom.window(-1.0, first_end + 5.0)
        # vehicle slots on every car lane of the route's edges; their route arc length is the
        # edge's start plus the position along the lane (lanes of one edge run side by side:
        # close enough to pick "ahead of the ego", and no projection per slot)
        ss, xy, yaw = [np.zeros(0)], [np.zeros((0, 2))], [np.zeros(0)]
        for e in edges:
            for lane in self.net.edge(e).getLanes():
                if lane.allows(VCLASS):
                    pos, p, y = self._lane_slots(lane)
                    ss.append(geom.edge_s[e] + pos)
                    xy.append(p)
                    yaw.append(y)
        veh_s, veh_xy, veh_yaw = np.concatenate(ss), np.concatenate(xy), np.concatenate(yaw)
        order = np.argsort(veh_s, kind="stable")
        r = _Route(geom, lo, hi, veh_s[order], veh_xy[order], veh_yaw[order],
                   Observer(geom, self.cfg.scene, vehicle=self.cfg.vehicle),
                   [stop_row(sl) for sl in geom.stop_lines])
        self._pool[key] = r
        return r

    # ---- scenes ----------------------------------------------------------------
    def sample(self, count: int, rng: np.random.Generator) -> tuple[list[tuple[np.ndarray, ...]], list[dict]]:
        """Draw ``count`` scenes; returns per-route groups of Scene arrays and one meta dict per scene.

        Gives up (fewer scenes, counted as ``gave_up``) after ``max_attempts * count`` draws.
        """
        groups, metas = [], []
        got, attempts = 0, 0
        while got < count and attempts < self.gen.max_attempts * count:
            want = count - got
            n_draw = max(want + want // 4, 8)  # some draws are rejected: ask for a few more
            attempts += n_draw
            starts = rng.choice(len(self.starts), size=n_draw, p=self._p)
            slots = rng.integers(self.gen.routes_per_lane, size=n_draw)
            change = rng.random(n_draw) < self.gen.p_lane_change
            pick = rng.random(n_draw)
            targets = []
            for st, ch, pk in zip(starts, change, pick):
                edge_id, index = self.starts[st][:2]
                if ch:
                    car = [lane.getIndex() for lane in self.net.car_lanes(edge_id)]
                    index = car[int(pk * len(car))]
                targets.append(index)
            keys = np.stack((starts, slots, np.array(targets)), 1)
            uniq, inv = np.unique(keys, axis=0, return_inverse=True)
            for u, (st, slot, tgt) in enumerate(uniq):
                members = np.nonzero(inv.ravel() == u)[0][: count - got]
                if len(members) == 0:
                    continue
                route = self._route(int(st), int(slot), int(tgt))
                if route is None:
                    self.skips["scene_on_unusable_route"] += len(members)
                    continue
                arrays, meta = self._scenes_on(route, int(st), len(members), rng)
                if arrays is None:
                    continue
                groups.append(arrays)
                metas.extend(meta)
                got += len(meta)
        if got < count:
            self.skips["gave_up"] += count - got
        return groups, metas

    def _scenes_on(self, route: _Route, start: int, m: int, rng: np.random.Generator):
        """``m`` scenes with the ego on start lane ``start`` of ``route``: (arrays, metas) of the kept ones."""
        syn = self.syn
        edge_id, index, lane_id, length, width, speed = self.starts[start]
        pos = rng.uniform(0.0, length, m)
        lat = np.clip(0.15 * width * rng.standard_normal(m), -0.4, 0.4) * width  # as planner.synthetic
        large = rng.random(m) < syn.p_large_heading
        h_small = np.clip(rng.standard_normal(m) * math.radians(7), -math.radians(20), math.radians(20))
        h_large = rng.uniform(-1, 1, m) * math.radians(MAX_HEADING_DEG)
        dh = np.where(large, h_large, h_small)
        v0 = rng.uniform(0.0, MAX_SPEED, m)
        vmax = min(MAX_SPEED, speed)
        vd = np.where(rng.random(m) < 0.3, np.clip(v0 + rng.standard_normal(m), 0.0, vmax), rng.uniform(0.0, vmax, m))
        xy, lane_yaw = self.net.lane_points(lane_id, pos, lat)
        yaw = lane_yaw + dh
        g = route.geom
        s, seg = route.locate(xy)
        ok = g.length - s >= MIN_AHEAD
        self.skips["route_ends_ahead"] += int((~ok).sum())

        # static vehicles ahead on the route's lanes
        nv, ppv = MAX_VEHICLES, POINTS_PER_VEHICLE
        on = (rng.random((m, nv)) < 0.7) & (rng.random((m, 1)) < syn.p_objects)
        lo_s = s + np.maximum(v0 + MIN_GAP, MIN_GAP)  # no vehicle closer than the ego can react to (as synthetic)
        a = np.searchsorted(route.veh_s, lo_s)
        b = np.searchsorted(route.veh_s, lo_s + 55.0)
        span = b - a
        on &= (span > 0)[:, None]
        idx = np.minimum(a[:, None] + (rng.random((m, nv)) * span[:, None]).astype(int), max(len(route.veh_s) - 1, 0))
        if len(route.veh_s):
            pts = vehicle_points(route.veh_xy[idx.ravel()], route.veh_yaw[idx.ravel()],
                                 np.full(idx.size, VEHICLE_LENGTH), ppv).reshape(m, nv * ppv, 2)
        else:
            pts = np.zeros((m, nv * ppv, 2))
        valid = np.repeat(on, ppv, axis=1)

        # red-light rows at the first signalised stop line ahead, where a 2.5 m/s^2 stop is possible
        stopped = np.zeros(m, dtype=bool)
        if g.stop_lines:
            width_max = max(len(r) for r in route.rows)
            rows = np.zeros((m, width_max, 2))
            rvalid = np.zeros((m, width_max), dtype=bool)
            want = rng.random(m) < self.gen.p_red
            for sl, row in zip(g.stop_lines, route.rows):
                d = sl.s - s
                here = want & ~stopped & (d >= v0 * v0 / 5.0 + 6.0) & (d <= 70.0)
                rows[here, :len(row)] = row
                rvalid[here, :len(row)] = True
                stopped |= here
            pts = np.concatenate((pts, rows), 1)
            valid = np.concatenate((valid, rvalid), 1)

        arrays, finite = route.observe(xy, yaw, v0, vd, pts, valid, stopped, (s, seg))
        self.skips["non_finite_scene"] += int((ok & ~finite).sum())
        keep = ok & finite
        if not keep.any():
            return None, []
        arrays = tuple(x[keep] for x in arrays)
        metas = [{"edge": edge_id, "lane": int(index), "pos": float(pos[i]), "lateral": float(lat[i]),
                  "heading_offset": float(dh[i]), "route": list(g.edges), "target_lane": int(g.target_lane),
                  "red": bool(stopped[i])} for i in np.nonzero(keep)[0]]
        return arrays, metas


def scene_at(net: Network, edges: Sequence[str], target_lane: int, cfg: PlannerConfig, x: float, y: float,
             yaw: float, v: float, vd: float, object_points: np.ndarray | None = None, stop=None) -> Scene:
    """The generator's Scene for one given ego pose (rear axle ``(x, y) [m]``, ``yaw`` [rad], ``v, vd`` [m/s]).

    ``object_points (M, 2) [m]`` world points; ``stop``: a
    :class:`sim.network.StopLine` of the route shown as a red-light row.
    Goes through the same code as :meth:`NetworkSampler.sample` (and, below
    it, as the closed loop's :meth:`sim.observe.Observer.observe`). Raises
    SimError for an unusable route or a non-finite scene.
    """
    sampler = NetworkSampler(net, cfg)
    geom = net.route(tuple(edges), target_lane)
    first_end = geom.edge_s[edges[1]] if len(edges) > 1 else geom.length
    lo, hi = geom.window(-1.0, first_end + 5.0)
    observer = Observer(geom, sampler.cfg.scene, object_points, vehicle=cfg.vehicle)  # drops far off-road points
    r = _Route(geom, lo, hi, np.zeros(0), np.zeros((0, 2)), np.zeros(0), observer)
    pts = observer.points
    if stop is not None:
        pts = np.concatenate((pts, stop_row(stop)))
    arrays, finite = r.observe(np.array([[x, y]], dtype=np.float64), np.array([yaw]), np.array([v]), np.array([vd]),
                               pts[None], np.ones((1, len(pts)), dtype=bool), np.array([stop is not None]))
    if not finite[0]:
        raise SimError(f"non-finite scene at ego pose ({x}, {y}, {yaw})")
    return Scene(*(torch.from_numpy(a) for a in arrays))


def _scene_hashes(arrays: Sequence[np.ndarray]) -> list[str]:
    """SHA-256 (first 16 hex digits) of each scene's bytes, over all Scene fields in order."""
    flat = [np.ascontiguousarray(a).reshape(len(a), -1).view(np.uint8) for a in arrays]
    rows = np.concatenate(flat, 1)
    return [hashlib.sha256(r.tobytes()).hexdigest()[:16] for r in rows]


def generate(nets: Sequence[str | Path], count: int, seed: int, cfg: PlannerConfig,
             syn: SyntheticConfig = SyntheticConfig(), gen: GenConfig = GenConfig()
             ) -> tuple[Scene, dict]:
    """``count`` scenes spread evenly over the networks ``nets``, reproducible from ``seed``.

    Returns the validated Scene batch and its meta: ``networks`` (paths),
    ``scenes`` (per scene: ``net`` index, ``edge``, ``lane``, ``pos`` [m along
    the lane shape], ``lateral`` [m], ``heading_offset`` [rad], ``route``,
    ``target_lane``, ``red``, ``hash``), ``skips`` (per network: reason ->
    count), ``seconds`` and ``scenes_per_s``. Raises SimError for bad input.
    """
    if count <= 0:
        raise SimError(f"--count must be > 0, got {count}")
    if not nets:
        raise SimError("no network given (--net PATH)")
    t0 = time.perf_counter()
    networks = [check_network_path(p) for p in nets]
    rng = np.random.default_rng(seed)
    per = [count // len(nets) + (i < count % len(nets)) for i in range(len(nets))]
    groups, metas, skips = [], [], {}
    for i, (net, n) in enumerate(zip(networks, per)):
        if n == 0:
            continue
        sampler = NetworkSampler(net, cfg, syn, gen)
        g, m = sampler.sample(n, rng)
        groups += g
        metas += [{"net": i, **x} for x in m]
        skips[str(net.path)] = dict(sampler.skips)
    if not metas:
        raise SimError("no usable scene could be drawn from " + ", ".join(map(str, nets)))
    arrays = [np.concatenate([grp[j] for grp in groups]) for j in range(6)]
    for meta, h in zip(metas, _scene_hashes(arrays)):
        meta["hash"] = h
    scene = Scene(*(torch.from_numpy(a) for a in arrays))  # full validation (shapes, finiteness)
    secs = time.perf_counter() - t0
    return scene, {"networks": [str(n.path) for n in networks], "seed": seed, "scenes": metas, "skips": skips,
                   "seconds": secs, "scenes_per_s": len(metas) / secs}


def check_network_path(path: str | Path) -> Network:
    """Load a ``.net.xml`` for driving, with a helpful error for an OpenStreetMap file."""
    p = Path(path)
    if p.is_file() and (p.suffix == ".osm" or p.name.endswith((".osm.xml", ".osm.gz", ".osm.pbf"))
                        or _looks_like_osm(p)):
        raise SimError(f"{p} is an OpenStreetMap file, not a SUMO network: convert it first with "
                       f"'python networks/build.py --osm {p} --out DIR' (netconvert --osm-files)")
    return load_network(p)


def _looks_like_osm(p: Path) -> bool:
    try:
        with open(p, "rb") as f:
            head = f.read(512)
    except OSError:
        return False
    # an OSM file's root element is <osm ...>; a SUMO network's header comment may mention "osm-files"
    return re.search(rb"<osm[\s>]", head) is not None and b"<net" not in head
