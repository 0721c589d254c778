"""Route-ahead geometry from a SUMO ``.net.xml``.

For a route (list of edge ids) and a target lane index this builds, once, in
the world frame of the network:

- the target-lane **centerline**, chained lane -> junction-internal lane(s)
  (``via``; an internal lane may be split in several, each pointing ``via``
  to the next) -> lane, continuous through every junction;
- the **left** and **right road boundaries**: the outer edges of the leftmost
  and rightmost passenger lanes (lane shape offset by +-width/2), through
  junctions along the leftmost/rightmost connection between the two route
  edges;
- the arc length of every polyline (never SUMO lane positions, which are
  scaled on curves), the lane under every stretch of centerline, and the stop
  lines of signalised junctions along the route.

Networks are parsed once per file (cache keyed on path and mtime) and lane
offsets are cached per lane. Everything is numpy; nothing here touches a
running simulation.
"""

from __future__ import annotations

import functools
import math
import xml.sax
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from sim.errors import SimError

VCLASS = "passenger"


def offset_polyline(poly: np.ndarray, amount: float) -> np.ndarray:
    """Polyline shifted sideways by ``amount`` [m] (positive = left of travel), mitred joints.

    ``poly: (N, 2) [m]`` -> ``(M, 2) [m]``, ``M <= N`` (repeated points dropped; empty if degenerate).
    """
    poly = np.asarray(poly, dtype=np.float64)
    if len(poly):
        poly = poly[np.concatenate(([True], np.linalg.norm(np.diff(poly, axis=0), axis=1) > 1e-6))]
    if len(poly) < 2:  # degenerate (zero-length internal lane): contributes no boundary points
        return np.zeros((0, 2))
    d = np.diff(poly, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    nrm = np.stack((-d[:, 1], d[:, 0]), axis=1)  # left normals of the segments, (N-1, 2)
    vn = np.empty_like(poly)
    vn[0], vn[-1] = nrm[0], nrm[-1]
    if len(poly) > 2:
        m = nrm[:-1] + nrm[1:]
        m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-12)
        # mitre: scale so that the offset is `amount` from both adjacent segments
        cos_half = np.clip((m * nrm[1:]).sum(1, keepdims=True), 0.3, 1.0)
        vn[1:-1] = m / cos_half
    return poly + amount * vn


def arclength(poly: np.ndarray) -> np.ndarray:
    """Cumulative arc length ``(N, 2) -> (N,) [m]``."""
    return np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))))


def chain(pieces: Sequence[np.ndarray], eps: float = 1e-3) -> np.ndarray:
    """Concatenate polylines, dropping points closer than ``eps`` [m] to their predecessor."""
    pts = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in pieces])
    keep = [0]
    for i in range(1, len(pts)):
        if np.linalg.norm(pts[i] - pts[keep[-1]]) > eps:
            keep.append(i)
    return pts[keep]


def clean(poly: np.ndarray, min_seg: float = 0.1) -> np.ndarray:
    """Remove near-duplicate points and backward spikes from a chained polyline ``(N, 2)``.

    Where two lane shapes (or their offsets) meet, SUMO's geometry can
    overlap by centimetres, producing a tiny segment that points backwards;
    its flipped normal would put points on the wrong side of the boundary.
    Drops points closer than ``min_seg`` [m] to the previous kept one (never
    the last point) and every interior point where the path reverses (> 90 deg).
    """
    pts = [p for p in np.asarray(poly, dtype=np.float64)]
    keep = [pts[0]]
    for i, p in enumerate(pts[1:], 1):
        if np.linalg.norm(p - keep[-1]) >= min_seg or i == len(pts) - 1:
            keep.append(p)
    if len(keep) >= 2 and np.linalg.norm(keep[-1] - keep[-2]) < min_seg and len(keep) > 2:
        del keep[-2]
    changed = True
    while changed and len(keep) > 2:
        changed = False
        for i in range(1, len(keep) - 1):
            if np.dot(keep[i] - keep[i - 1], keep[i + 1] - keep[i]) < 0:
                del keep[i]
                changed = True
                break
    return np.array(keep)


def sample(poly: np.ndarray, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``s (M,) [m]`` along ``poly (N, 2)`` with cumulative length ``cum (N,)``.

    Beyond either end the end segment is extended linearly. -> ``(M, 2)``.
    """
    i = np.searchsorted(cum, s, side="right") - 1
    np.minimum(np.maximum(i, 0, out=i), len(cum) - 2, out=i)  # clip without np.clip's overhead
    f = (s - cum[i]) / (cum[i + 1] - cum[i])
    return poly[i] + f[:, None] * (poly[i + 1] - poly[i])


def project_many(poly: np.ndarray, cum: np.ndarray, pts: np.ndarray, lo: int = 0, hi: int | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Feet of points ``pts (P, 2)`` on segments ``lo..hi`` of ``poly (N, 2)`` (cumulative length ``cum (N,)``).

    Returns ``(s (P,) [m], signed offset (P,) [m, +left], segment (P,) int)``;
    each point uses its nearest segment. The first and last segments of the
    whole polyline are extended, so points before the start or past the end
    still project. The closed loop (one point per step) and the scene
    generator (a batch) both project through here, so they agree bit for bit.
    """
    hi = len(poly) - 1 if hi is None else min(hi, len(poly) - 1)
    lo = max(min(lo, hi - 1), 0)  # a window past the end (extrapolated arc length) keeps the last segment
    a = poly[lo:hi]
    ab = poly[lo + 1:hi + 1] - a  # (S, 2)
    ap = pts[:, None, :] - a[None]  # (P, S, 2)
    t = (ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12)
    tmin = np.zeros(len(a))
    tmax = np.ones(len(a))
    if lo == 0:
        tmin[0] = -np.inf
    if hi == len(poly) - 1:
        tmax[-1] = np.inf
    t = np.minimum(np.maximum(t, tmin), tmax)
    rel = ap - t[..., None] * ab
    d2 = (rel * rel).sum(-1)  # (P, S)
    j = d2.argmin(1)
    rows = np.arange(len(pts))
    cross = ab[j, 0] * ap[rows, j, 1] - ab[j, 1] * ap[rows, j, 0]
    seg = lo + j
    s = cum[seg] + t[rows, j] * (cum[seg + 1] - cum[seg])
    return s, np.copysign(np.sqrt(d2[rows, j]), cross), seg


def project(poly: np.ndarray, cum: np.ndarray, p: np.ndarray, lo: int = 0, hi: int | None = None
            ) -> tuple[float, float, int]:
    """:func:`project_many` for one point ``p (2,)``: ``(s [m], signed offset [m, +left], segment)``."""
    s, off, seg = project_many(poly, cum, np.asarray(p, dtype=np.float64).reshape(1, 2), lo, hi)
    return float(s[0]), float(off[0]), int(seg[0])


def project_chunked(poly: np.ndarray, cum: np.ndarray, pts: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Arc lengths ``(P,) [m]`` of the feet of ``pts (P, 2)`` on the whole of ``poly``, in bounded-memory chunks."""
    return np.concatenate([project_many(poly, cum, pts[i:i + chunk])[0] for i in range(0, len(pts), chunk)]
                          or [np.zeros(0)])


@dataclass
class Piece:
    """One lane's stretch of the chained centerline, ``s0 <= s < s1`` [m]."""

    lane_id: str
    edge_id: str
    index: int
    s0: float
    s1: float


@dataclass
class StopLine:
    """Stop line of a signalised junction: at arc length ``s`` [m] of the centerline, from the right to the left boundary."""

    tls_id: str
    s: float
    right: np.ndarray  # (2,) [m]
    left: np.ndarray  # (2,) [m]
    edge_id: str


@dataclass
class RouteGeometry:
    """World-frame geometry of a route for one target lane (see module docstring).

    ``center/left/right: (N, 2) [m]`` polylines in the direction of travel;
    ``*_s: (N,) [m]`` their cumulative arc lengths; ``pieces`` the lanes under
    the centerline; ``stop_lines`` signalised stop lines in route order;
    ``edge_s`` the centerline arc length at the start of each route edge.
    """

    edges: tuple[str, ...]
    target_lane: int
    center: np.ndarray
    left: np.ndarray
    right: np.ndarray
    pieces: list[Piece]
    stop_lines: list[StopLine]
    edge_s: dict[str, float]
    center_s: np.ndarray = field(init=False)
    left_s: np.ndarray = field(init=False)
    right_s: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.center_s = arclength(self.center)
        self.left_s = arclength(self.left)
        self.right_s = arclength(self.right)
        # centerline arc length -> boundary arc length of the boundary point
        # beside it, tabulated once so that observations only interpolate
        grid = np.arange(0.0, self.length + 0.5, 0.5)
        pts = sample(self.center, self.center_s, grid)
        self._grid = grid
        self._left_at = project_chunked(self.left, self.left_s, pts)
        self._right_at = project_chunked(self.right, self.right_s, pts)

    @property
    def length(self) -> float:
        """Centerline length [m]."""
        return float(self.center_s[-1])

    def boundary_s(self, s: float) -> tuple[float, float]:
        """Arc lengths on the left and right boundaries beside centerline arc length ``s`` [m].

        Extrapolated with slope 1 beyond the route's ends.
        """
        sl, sr = self.boundary_s_many(np.array([s], dtype=np.float64))
        return float(sl[0]), float(sr[0])

    def boundary_s_many(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`boundary_s` for an array of centerline arc lengths ``s (B,) [m]`` -> two ``(B,)``."""
        g = self._grid
        extra = np.where(s < g[0], s - g[0], np.where(s > g[-1], s - g[-1], 0.0))
        return np.interp(s, g, self._left_at) + extra, np.interp(s, g, self._right_at) + extra

    def window(self, s_lo: float, s_hi: float) -> tuple[int, int]:
        """Segment range ``(lo, hi)`` covering centerline arc lengths ``s_lo..s_hi`` [m] (for :func:`project_many`)."""
        return (max(int(np.searchsorted(self.center_s, s_lo)) - 1, 0),
                int(np.searchsorted(self.center_s, s_hi)) + 1)

    def project(self, xy: np.ndarray, s_hint: float | None = None, window: float = 60.0
                ) -> tuple[float, float, int]:
        """``(s [m], signed lateral offset [m, +left], segment)`` of ``xy (2,)`` on the centerline.

        With ``s_hint`` only segments within ``window`` metres of it are
        searched, so a route that comes back near itself cannot make the
        projection jump.
        """
        if s_hint is None:
            return project(self.center, self.center_s, np.asarray(xy, dtype=np.float64))
        lo, hi = self.window(s_hint - window, s_hint + window)
        return project(self.center, self.center_s, np.asarray(xy, dtype=np.float64), lo, hi)

    def outside(self, pts: np.ndarray, s: float, window: float = 30.0) -> np.ndarray:
        """How far [m] each point ``(P, 2)`` lies outside the road (> 0: beyond the left or right boundary).

        Only boundary stretches within ``window`` metres of centerline arc
        length ``s`` are searched.
        """
        sl, sr = self.boundary_s(s)
        out = []
        for poly, cum, sb, sign in ((self.left, self.left_s, sl, 1.0), (self.right, self.right_s, sr, -1.0)):
            lo = max(int(np.searchsorted(cum, sb - window)) - 1, 0)
            hi = int(np.searchsorted(cum, sb + window)) + 1
            out.append(sign * project_many(poly, cum, pts, lo, hi)[1])
        return np.maximum(out[0], out[1])

    def distance_outside(self, pts: np.ndarray) -> np.ndarray:
        """Like :meth:`outside` for points anywhere along the route (nearest boundary segments, no window): ``(P,) [m]``."""
        out = []
        for poly, cum, sign in ((self.left, self.left_s, 1.0), (self.right, self.right_s, -1.0)):
            out.append(sign * np.concatenate([project_many(poly, cum, pts[i:i + 256])[1]
                                              for i in range(0, len(pts), 256)] or [np.zeros(0)]))
        return np.maximum(out[0], out[1])

    def heading(self, seg: int) -> float:
        """Heading of centerline segment ``seg`` [rad]."""
        return float(self.headings(np.array([seg]))[0])

    def headings(self, seg: np.ndarray) -> np.ndarray:
        """Headings ``(B,) [rad]`` of centerline segments ``seg (B,)``."""
        d = self.center[seg + 1] - self.center[seg]
        return np.arctan2(d[:, 1], d[:, 0])

    def point(self, s: float) -> np.ndarray:
        """Centerline point at arc length ``s`` [m] -> ``(2,)``."""
        return sample(self.center, self.center_s, np.array([s]))[0]

    def piece_at(self, s: float) -> Piece:
        """The lane under centerline arc length ``s`` [m] (clamped to the route)."""
        for p in self.pieces:
            if s < p.s1:
                return p
        return self.pieces[-1]


class Network:
    """A parsed SUMO network (use :func:`load_network`, which caches)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise SimError(f"network file not found: {self.path}")
        import sumolib  # lazy: SUMO is optional at import time

        try:
            self.net = sumolib.net.readNet(str(self.path), withInternal=True)
        except xml.sax.SAXParseException as e:
            raise SimError(f"{self.path} is not a SUMO network: XML error at line {e.getLineNumber()}: "
                           f"{e.getMessage()}") from None
        except Exception as e:  # sumolib raises assorted errors on foreign XML
            raise SimError(f"{self.path} is not a readable SUMO network ({type(e).__name__}: {e})") from None
        self.drivable = [e for e in self.net.getEdges(withInternal=False)
                         if any(lane.allows(VCLASS) for lane in e.getLanes())]
        if not self.drivable:
            raise SimError(f"{self.path} has no lanes that allow {VCLASS} vehicles")
        self._offsets: dict[tuple[str, float], np.ndarray] = {}
        self._shapes: dict[str, np.ndarray] = {}
        self._routes: dict[tuple[tuple[str, ...], int], RouteGeometry] = {}

    # ---- lanes -------------------------------------------------------------
    def edge(self, edge_id: str):
        if not self.net.hasEdge(edge_id):
            raise SimError(f"{self.path.name}: no edge {edge_id!r} in the network")
        return self.net.getEdge(edge_id)

    def car_lanes(self, edge_id: str) -> list:
        """Passenger lanes of an edge, rightmost first (SUMO index order)."""
        lanes = [lane for lane in self.edge(edge_id).getLanes() if lane.allows(VCLASS)]
        if not lanes:
            raise SimError(f"{self.path.name}: edge {edge_id!r} has no {VCLASS} lanes")
        return lanes

    def lane_shape(self, lane_id: str) -> np.ndarray:
        """A lane's shape ``(N, 2) [m]`` (cached; do not modify)."""
        shp = self._shapes.get(lane_id)
        if shp is None:
            shp = np.asarray(self.net.getLane(lane_id).getShape(), dtype=np.float64).reshape(-1, 2)
            if len(shp) > 1:  # repeated shape points would give zero-length segments (division by zero)
                shp = shp[np.concatenate(([True], np.linalg.norm(np.diff(shp, axis=0), axis=1) > 1e-6))]
            self._shapes[lane_id] = shp
        return shp

    def lane_side(self, lane_id: str, side: float) -> np.ndarray:
        """Left (side=+1) or right (side=-1) edge of a lane, ``(N, 2) [m]``, cached per lane."""
        key = (lane_id, side)
        if key not in self._offsets:
            lane = self.net.getLane(lane_id)
            self._offsets[key] = offset_polyline(self.lane_shape(lane_id), side * lane.getWidth() / 2.0)
        return self._offsets[key]

    def via_chain(self, conn) -> list[str]:
        """Internal lanes of a connection in driving order (internal lanes can be split)."""
        out = []
        via = conn.getViaLaneID()
        while via:
            out.append(via)
            lane = self.net.getLane(via)
            nxt = [c for c in lane.getOutgoing() if c.getViaLaneID()]
            via = nxt[0].getViaLaneID() if nxt else ""
            if via in out:  # defensive: malformed network
                break
        return out

    def connections(self, from_edge: str, to_edge: str) -> list:
        """Connections between passenger lanes of two consecutive route edges."""
        e_from, e_to = self.edge(from_edge), self.edge(to_edge)
        conns = e_from.getOutgoing().get(e_to, [])
        return [c for c in conns if c.getFromLane().allows(VCLASS) and c.getToLane().allows(VCLASS)]

    # ---- routes ------------------------------------------------------------
    def route(self, edges: Sequence[str], target_lane: int) -> RouteGeometry:
        """Geometry of ``edges`` with the centerline on lane index ``target_lane`` (0 = rightmost).

        The index is clamped to each edge's lanes (lane drops); where the lane
        followed so far has no connection to the next route edge the
        centerline moves to the nearest lane of the edge that has one
        (missing links). Raises :class:`SimError` when consecutive edges do
        not connect.
        """
        edges = tuple(edges)
        key = (edges, int(target_lane))
        if key in self._routes:
            return self._routes[key]
        if not edges:
            raise SimError("empty route")
        lanes_of = [self.car_lanes(e) for e in edges]
        conns = []
        for a, b in zip(edges[:-1], edges[1:]):
            c = self.connections(a, b)
            if not c:
                raise SimError(f"route does not connect: no {VCLASS} connection from edge {a!r} to {b!r}")
            conns.append(c)

        # choose the lane on each edge and the connection into the next one
        cur = _nearest_lane(lanes_of[0], int(target_lane)).getIndex()
        chosen_lane, chosen_conn = [], []
        for i in range(len(edges)):
            if i == len(edges) - 1:
                chosen_lane.append(_nearest_lane(lanes_of[i], cur))
                break
            from_idx = sorted({c.getFromLane().getIndex() for c in conns[i]})
            if cur not in from_idx:
                cur = min(from_idx, key=lambda j: (abs(j - cur), j))
            want = _nearest_lane(lanes_of[i + 1], int(target_lane)).getIndex()
            cands = [c for c in conns[i] if c.getFromLane().getIndex() == cur]
            c = min(cands, key=lambda c: (abs(c.getToLane().getIndex() - want), c.getToLane().getIndex()))
            chosen_lane.append(c.getFromLane())
            chosen_conn.append(c)
            cur = c.getToLane().getIndex()

        center_parts, left_parts, right_parts, pieces, stops = [], [], [], [], []
        edge_s: dict[str, float] = {}
        s = 0.0

        def add(lane_id: str, edge_id: str, index: int) -> None:
            nonlocal s
            shp = self.lane_shape(lane_id)
            # the gap to the previous piece's end (shapes meet to ~cm) counts to this piece
            pts = np.vstack((center_parts[-1][-1:], shp)) if center_parts else shp
            length = float(arclength(pts)[-1])
            center_parts.append(shp)
            pieces.append(Piece(lane_id, edge_id, index, s, s + length))
            s += length

        for i, e in enumerate(edges):
            lanes = lanes_of[i]
            edge_s[e] = s
            lane = chosen_lane[i]
            add(lane.getID(), e, lane.getIndex())
            left_parts.append(self.lane_side(lanes[-1].getID(), +1.0))
            right_parts.append(self.lane_side(lanes[0].getID(), -1.0))
            if i == len(edges) - 1:
                break
            tls = chosen_conn[i].getTLSID()
            if tls:
                stops.append(StopLine(tls, s, right_parts[-1][-1].copy(), left_parts[-1][-1].copy(), e))
            for via in self.via_chain(chosen_conn[i]):
                add(via, via.rsplit("_", 1)[0], int(via.rsplit("_", 1)[1]))
            # junction boundaries: outer edges of the outermost connections between the two edges
            order = sorted(conns[i], key=lambda c: (c.getFromLane().getIndex(), c.getToLane().getIndex()))
            for c, side, parts in ((order[-1], +1.0, left_parts), (order[0], -1.0, right_parts)):
                for via in self.via_chain(c):
                    parts.append(self.lane_side(via, side))

        geom = RouteGeometry(edges=edges, target_lane=int(target_lane), center=clean(chain(center_parts)),
                             left=clean(chain(left_parts)), right=clean(chain(right_parts)), pieces=pieces, stop_lines=stops,
                             edge_s=edge_s)
        self._routes[key] = geom
        return geom

    def lane_point(self, edge_id: str, lane_index: int, pos: float, lateral: float = 0.0
                   ) -> tuple[np.ndarray, float]:
        """World point ``(2,) [m]`` and heading [rad] at arc length ``pos`` [m] along a lane's shape,
        shifted ``lateral`` [m] to the left. Raises SimError for a missing lane."""
        lanes = self.edge(edge_id).getLanes()
        if not 0 <= lane_index < len(lanes):
            raise SimError(f"{self.path.name}: edge {edge_id!r} has no lane {lane_index} "
                           f"(it has {len(lanes)})")
        length = float(arclength(self.lane_shape(lanes[lane_index].getID()))[-1])
        if not 0.0 <= pos <= length:
            raise SimError(f"position {pos} m is outside lane {edge_id}_{lane_index} (length {length:.1f} m)")
        p, yaw = self.lane_points(lanes[lane_index].getID(), np.array([pos]), np.array([lateral]))
        return p[0], float(yaw[0])

    def lane_points(self, lane_id: str, pos: np.ndarray, lateral: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Batched :meth:`lane_point` without range checks: ``pos, lateral (B,) [m]`` -> ``xy (B, 2) [m]``, ``yaw (B,) [rad]``.

        ``yaw`` is the heading of the shape segment holding ``pos``; the
        lateral shift is along that segment's left normal.
        """
        shp = self.lane_shape(lane_id)
        cum = arclength(shp)
        i = np.clip(np.searchsorted(cum, pos, side="right") - 1, 0, len(cum) - 2)
        d = shp[i + 1] - shp[i]
        yaw = np.arctan2(d[:, 1], d[:, 0])
        p = sample(shp, cum, pos) + lateral[:, None] * np.stack((-np.sin(yaw), np.cos(yaw)), -1)
        return p, yaw

    def sumo_lane_pos(self, edge_id: str, lane_index: int, pos: float) -> float:
        """SUMO lane position for arc length ``pos`` [m] along the lane's shape (SUMO scales on curves)."""
        lane = self.edge(edge_id).getLanes()[lane_index]
        shape_len = float(arclength(self.lane_shape(lane.getID()))[-1])
        return pos * lane.getLength() / shape_len if shape_len > 0 else pos


def _nearest_lane(lanes: list, index: int):
    """The lane of ``lanes`` whose SUMO index is nearest ``index`` (ties: the lower index).

    Route edges may have lanes closed to cars (bus, bicycle), so the car
    lanes' indices need not be ``0..n-1``.
    """
    return min(lanes, key=lambda lane: (abs(lane.getIndex() - index), lane.getIndex()))


@functools.lru_cache(maxsize=16)
def _load(path: str, mtime: float) -> Network:
    return Network(path)


def load_network(path: str | Path) -> Network:
    """Parse a ``.net.xml`` once per (path, modification time)."""
    p = Path(path).resolve()
    if not p.is_file():
        raise SimError(f"network file not found: {path}")
    return _load(str(p), p.stat().st_mtime)
