"""Route-ahead geometry from a SUMO ``.net.xml``.

For a route (list of edge ids) and a target lane index this builds, once, in
the world frame of the network:

- the target-lane **centerline**, chained lane -> junction-internal lane(s)
  (``via``; an internal lane may be split in several, each pointing ``via``
  to the next) -> lane, continuous through every junction;
- the **left** and **right road boundaries**: the chained centerline offset
  by the road's half-widths beside it. On a normal edge these are the
  distances from the followed lane to the outer edges of the leftmost and
  rightmost passenger lanes (sums of SUMO lane widths, so the offset
  reproduces the outer lane edges); across a junction they are interpolated
  linearly in arc length from the incoming to the outgoing edge. The
  boundaries therefore follow the centerline through every junction, never
  cross it, and never jump across the road where the lane counts of the two
  edges differ (turning lanes); on the inside of turns tighter than the
  half-width the offset's loops are cut out (:func:`remove_loops`);
- where the followed lane has no connection onward (missing link), the
  centerline changes lane gradually along the edge (a blend of the two lane
  shapes), not by a sideways jump at the edge's end;
- the arc length of every polyline (never SUMO lane positions, which are
  scaled on curves), the lane under every stretch of centerline, and the stop
  lines of signalised junctions along the route.

Networks are parsed once per file (cache keyed on path and mtime) and lane
lane shapes are cached per lane. Everything is numpy; nothing here touches a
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
from numba import njit

from sim.errors import SimError

VCLASS = "passenger"
BOUNDARY_STEP = 1.0  # [m] largest spacing of the boundary polylines' vertices
TANGENT_SPAN = 2.0  # [m] the boundaries' normals: centerline tangent over +- this


def remove_loops(poly: np.ndarray, along: np.ndarray, span: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cut the small loops out of an offset polyline ``poly (N, 2) [m]``.

    On the inside of a bend tighter than the offset (or at a sideways jog
    where two lane shapes meet) the offset polyline crosses itself; the part
    between the crossing segments is replaced by the crossing point. Only
    loops whose vertices ``i..k`` satisfy ``along[k] - along[i] <= span[i]``
    are cut (``along (N,) [m]``: the source polyline's arc length; ``span (N,)
    [m]``: a bend of radius below the offset ``w`` turns back within ``pi w``),
    so that two stretches of a route that run beside each other further on
    (there and back around a median) are left alone. Returns the new
    polyline ``(N, 2)`` (same vertex count: the cut vertices all move onto
    the crossing point, so the vertex-to-vertex correspondence with the
    source polyline is kept) and ``(N,)`` bool, which vertices were moved.
    """
    pts = np.array(poly, dtype=np.float64)
    moved = np.zeros(len(pts), dtype=bool)
    n = len(pts)
    i = 0
    while i < n - 3:
        j = np.arange(i + 2, max(int(np.searchsorted(along, along[i] + span[i], side="right")), i + 2))
        j = j[j < n - 1]
        p, r = pts[i], pts[i + 1] - pts[i]
        q, sv = pts[j], pts[j + 1] - pts[j]
        den = r[0] * sv[:, 1] - r[1] * sv[:, 0]
        qp = q - p
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (qp[:, 0] * sv[:, 1] - qp[:, 1] * sv[:, 0]) / den
            u = (qp[:, 0] * r[1] - qp[:, 1] * r[0]) / den
        hit = np.flatnonzero((np.abs(den) > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1))
        if len(hit):
            k = int(j[hit[-1]])  # the farthest crossing: cut the whole loop
            pts[i + 1:k + 1] = p + t[hit[-1]] * r
            moved[i + 1:k + 1] = True
            i = k
        else:
            i += 1
    return pts, moved


def _turned_back(moved: np.ndarray, tangent: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: the points of runs of ``moved (N,)`` across which ``tangent (N, 2)`` turns by more than 90 deg."""
    out = np.zeros(len(moved), dtype=bool)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], moved.astype(np.int8), [0]))))
    for a, b in zip(edges[::2], edges[1::2]):  # run moved[a:b]
        if np.dot(tangent[max(a - 1, 0)], tangent[min(b, len(moved) - 1)]) < 0:
            out[a:b] = True
    return out


def arclength(poly: np.ndarray) -> np.ndarray:
    """Cumulative arc length ``(N, 2) -> (N,) [m]``."""
    return np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))))


def _chain_keep(pts: np.ndarray, eps: float = 1e-3) -> list[int]:
    """Indices of the points of concatenated polylines ``pts (N, 2)`` that are more than ``eps`` [m]
    from their kept predecessor."""
    keep = [0]
    for i in range(1, len(pts)):
        if np.linalg.norm(pts[i] - pts[keep[-1]]) > eps:
            keep.append(i)
    return keep


def _clean_keep(pts: np.ndarray, min_seg: float = 0.1, protect: np.ndarray | None = None) -> list[int]:
    """Indices of the points of a chained polyline ``pts (N, 2)`` kept once near-duplicates and backward
    spikes are removed.

    Where two lane shapes meet, SUMO's geometry can overlap by centimetres,
    producing a tiny segment that points backwards; its flipped normal would
    put points on the wrong side of the boundary. Drops points closer than
    ``min_seg`` [m] to the previous kept one (never the last point) and every
    interior point where the path reverses (> 90 deg), except those with
    ``protect (N,)`` set (a cusp that belongs there).
    """
    keep = [0]
    for i in range(1, len(pts)):
        if np.linalg.norm(pts[i] - pts[keep[-1]]) >= min_seg or i == len(pts) - 1:
            keep.append(i)
    if len(keep) > 2 and np.linalg.norm(pts[keep[-1]] - pts[keep[-2]]) < min_seg:
        del keep[-2]
    changed = True
    while changed and len(keep) > 2:
        changed = False
        for i in range(1, len(keep) - 1):
            if (protect is None or not protect[keep[i]]) \
                    and np.dot(pts[keep[i]] - pts[keep[i - 1]], pts[keep[i + 1]] - pts[keep[i]]) < 0:
                del keep[i]
                changed = True
                break
    return keep


def blend(a: np.ndarray, b: np.ndarray, step: float = 2.0) -> np.ndarray:
    """A path ``(M, 2) [m]`` that starts on polyline ``a (N, 2)`` and ends on ``b (K, 2)`` (two lanes of one edge).

    Both are sampled at the same fractions of their lengths (their vertices'
    and every ``step`` metres) and mixed with a smoothstep weight, so the
    path leaves ``a`` and joins ``b`` tangentially.
    """
    ca, cb = arclength(a), arclength(b)
    if ca[-1] <= 0 or cb[-1] <= 0:
        return b
    n = int(max(ca[-1], cb[-1]) / step) + 2
    f = np.unique(np.concatenate((ca / ca[-1], cb / cb[-1], np.linspace(0.0, 1.0, n))))
    w = (f * f * (3.0 - 2.0 * f))[:, None]
    return (1.0 - w) * sample(a, ca, f * ca[-1]) + w * sample(b, cb, f * cb[-1])


def sample(poly: np.ndarray, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``s (M,) [m]`` along ``poly (N, 2)`` with cumulative length ``cum (N,)``.

    Beyond either end the end segment is extended linearly. -> ``(M, 2)``.
    """
    out = np.empty((len(s), 2))
    _sample_into(_f64(poly), _f64(cum), _f64(s), out)
    return out


def _f64(a: np.ndarray) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (one compiled signature per kernel, no copy when it is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


@njit(cache=True)
def _segment_at(cum: np.ndarray, s: float) -> int:
    """The segment of arc length ``s`` [m]: the last ``i`` with ``cum[i] <= s``, clamped to ``0..N-2``
    (so the end segments extend beyond the polyline's ends)."""
    i = np.searchsorted(cum, s, side="right") - 1
    return min(max(i, 0), len(cum) - 2)


@njit(cache=True)
def _point_at(poly: np.ndarray, cum: np.ndarray, s: float) -> tuple[float, float]:
    """The point at arc length ``s`` [m]: ``a + f (b - a)`` on its segment (:func:`_segment_at`)."""
    i = _segment_at(cum, s)
    f = (s - cum[i]) / (cum[i + 1] - cum[i])
    return poly[i, 0] + f * (poly[i + 1, 0] - poly[i, 0]), poly[i, 1] + f * (poly[i + 1, 1] - poly[i, 1])


@njit(cache=True)
def _sample_into(poly: np.ndarray, cum: np.ndarray, s: np.ndarray, out: np.ndarray) -> None:
    """:func:`sample` written into ``out (M, 2)``."""
    for m in range(len(s)):
        out[m, 0], out[m, 1] = _point_at(poly, cum, s[m])


def project_many(poly: np.ndarray, cum: np.ndarray, pts: np.ndarray, lo: int = 0, hi: int | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Feet of points ``pts (P, 2)`` on segments ``lo..hi`` of ``poly (N, 2)`` (cumulative length ``cum (N,)``).

    Returns ``(s (P,) [m], signed offset (P,) [m, +left], segment (P,) int)``;
    each point uses its nearest segment (the first of equally near ones). The
    first and last segments of the whole polyline are extended, so points
    before the start or past the end still project -- but only for points
    whose nearest segment they already are: an extension line of a curving
    road may pass close to a point far along it. A window past the end
    (extrapolated arc length) keeps the last segment.
    """
    pts = _f64(pts).reshape(-1, 2)
    s, off, seg = np.empty(len(pts)), np.empty(len(pts)), np.empty(len(pts), dtype=np.int64)
    _project_into(_f64(poly), _f64(cum), pts, lo, len(poly) - 1 if hi is None else hi, s, off, seg)
    return s, off, seg


def project(poly: np.ndarray, cum: np.ndarray, p: np.ndarray, lo: int = 0, hi: int | None = None
            ) -> tuple[float, float, int]:
    """:func:`project_many` for one point ``p (2,)``: ``(s [m], signed offset [m, +left], segment)``."""
    p = np.asarray(p, dtype=np.float64).reshape(2)
    return _project_point(_f64(poly), _f64(cum), float(p[0]), float(p[1]), lo, len(poly) - 1 if hi is None else hi)


@njit(cache=True)
def _project_into(poly: np.ndarray, cum: np.ndarray, pts: np.ndarray, lo: int, hi: int,
                  s_out: np.ndarray, off_out: np.ndarray, seg_out: np.ndarray) -> None:
    """:func:`project_many` written into ``s_out, off_out, seg_out (P,)`` (``hi``: an int, not None)."""
    for p in range(len(pts)):
        s_out[p], off_out[p], seg_out[p] = _project_point(poly, cum, pts[p, 0], pts[p, 1], lo, hi)


@njit(cache=True)
def _project_point(poly: np.ndarray, cum: np.ndarray, px: float, py: float, lo: int, hi: int
                   ) -> tuple[float, float, int]:
    """:func:`project` of the point ``(px, py) [m]``: ``(s [m], signed offset [m, +left], segment)``."""
    hi = min(hi, len(poly) - 1)
    lo = max(min(lo, hi - 1), 0)
    best, j = np.inf, lo
    for i in range(lo, hi):  # the nearest segment, each clamped to its ends
        abx, aby = poly[i + 1, 0] - poly[i, 0], poly[i + 1, 1] - poly[i, 1]
        apx, apy = px - poly[i, 0], py - poly[i, 1]
        t = (apx * abx + apy * aby) / max(abx * abx + aby * aby, 1e-12)
        tc = min(max(t, 0.0), 1.0)
        rx, ry = apx - tc * abx, apy - tc * aby
        d2 = rx * rx + ry * ry
        if d2 < best:
            best, j = d2, i
    abx, aby = poly[j + 1, 0] - poly[j, 0], poly[j + 1, 1] - poly[j, 1]
    apx, apy = px - poly[j, 0], py - poly[j, 1]
    t = (apx * abx + apy * aby) / max(abx * abx + aby * aby, 1e-12)
    t = max(t, -np.inf if j == 0 else 0.0)  # the polyline's own first and last segments extend
    t = min(t, np.inf if j == len(poly) - 2 else 1.0)
    rx, ry = apx - t * abx, apy - t * aby
    return (cum[j] + t * (cum[j + 1] - cum[j]),
            math.copysign(math.sqrt(rx * rx + ry * ry), abx * apy - aby * apx), j)


@njit(cache=True)
def _outside_into(center: np.ndarray, center_s: np.ndarray, grid: np.ndarray, widths: np.ndarray,
                  pts: np.ndarray, lo: int, hi: int, out: np.ndarray) -> None:
    """:meth:`RouteGeometry.outside` written into ``out (P,)``: each point's offset from the centerline
    against the road's half-widths at its foot."""
    for p in range(len(pts)):
        s, lat, _ = _project_point(center, center_s, pts[p, 0], pts[p, 1], lo, hi)
        out[p] = max(lat - np.interp(s, grid, widths[:, 0]), -lat - np.interp(s, grid, widths[:, 1]))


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
    ``edge_s`` the centerline arc length at the start of each route edge;
    ``grid: (M,) [m]`` centerline arc lengths at which the boundaries were
    built, ``widths: (M, 2) [m]`` the road's left and right half-widths
    there (the boundaries are the centerline offset by them) and ``beside:
    (M, 2) [m]`` the arc lengths on the left and right boundaries of the
    boundary points beside them; ``seg_heading: (N-1,) [rad]`` the heading of
    every centerline segment (derived, like ``*_s``).
    """

    edges: tuple[str, ...]
    target_lane: int
    center: np.ndarray
    left: np.ndarray
    right: np.ndarray
    pieces: list[Piece]
    stop_lines: list[StopLine]
    edge_s: dict[str, float]
    grid: np.ndarray
    widths: np.ndarray
    beside: np.ndarray
    center_s: np.ndarray = field(init=False)
    left_s: np.ndarray = field(init=False)
    right_s: np.ndarray = field(init=False)
    seg_heading: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        # C-contiguous float64 throughout: the compiled kernels take them as they are
        for name in ("center", "left", "right", "grid", "widths", "beside"):
            setattr(self, name, _f64(getattr(self, name)))
        self.center_s = arclength(self.center)
        self.left_s = arclength(self.left)
        self.right_s = arclength(self.right)
        # once per route: the closed loop asks for one heading per step
        d = self.center[1:] - self.center[:-1]
        self.seg_heading = np.arctan2(d[:, 1], d[:, 0])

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
        """:meth:`boundary_s` for an array of centerline arc lengths ``s (B,) [m]`` -> two ``(B,)``.

        The boundaries are built from points of the centerline, so the
        correspondence is tabulated and monotone (no projection that could land
        on another stretch of a route that comes back near itself).
        """
        g = self.grid
        # s - clamp(s): the distance beyond either end, 0 inside (fewer numpy calls than np.where; the loop
        # calls this every step)
        extra = s - np.minimum(np.maximum(s, g[0]), g[-1])
        return np.interp(s, g, self.beside[:, 0]) + extra, np.interp(s, g, self.beside[:, 1]) + extra

    def half_widths(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Left and right half-widths ``(B,) [m]`` of the road at centerline arc lengths ``s (B,) [m]``."""
        return np.interp(s, self.grid, self.widths[:, 0]), np.interp(s, self.grid, self.widths[:, 1])

    def window(self, s_lo: float, s_hi: float) -> tuple[int, int]:
        """Segment range ``(lo, hi)`` covering centerline arc lengths ``s_lo..s_hi`` [m] (for :func:`project_many`)."""
        cum = self.center_s
        return max(int(cum.searchsorted(s_lo)) - 1, 0), int(cum.searchsorted(s_hi)) + 1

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

        Each point is projected on the centerline, searching only within
        ``window`` metres of centerline arc length ``s``, and its lateral
        offset compared with the road's half-widths there (the boundaries
        are the centerline offset by them). Through the centerline rather
        than the boundary polylines, so that where a route comes back beside
        itself (a U-turn around a median) a point cannot be measured against
        the other carriageway's boundary.
        """
        lo, hi = self.window(s - window, s + window)
        pts = _f64(pts).reshape(-1, 2)
        out = np.empty(len(pts))
        _outside_into(self.center, self.center_s, self.grid, self.widths, pts, lo, hi, out)
        return out

    def distance_outside(self, pts: np.ndarray) -> np.ndarray:
        """Like :meth:`outside` for points anywhere along the route (nearest boundary segments, no window): ``(P,) [m]``."""
        out = []
        for poly, cum, sign in ((self.left, self.left_s, 1.0), (self.right, self.right_s, -1.0)):
            out.append(sign * np.concatenate([project_many(poly, cum, pts[i:i + 256])[1]
                                              for i in range(0, len(pts), 256)] or [np.zeros(0)]))
        return np.maximum(out[0], out[1])

    def heading(self, seg: int) -> float:
        """Heading of centerline segment ``seg`` [rad]."""
        return float(self.seg_heading[seg])

    def headings(self, seg: np.ndarray) -> np.ndarray:
        """Headings ``(B,) [rad]`` of centerline segments ``seg (B,)`` (``0 <= seg < N - 1``; a table look-up)."""
        return self.seg_heading[seg]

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
        from sim.sumo import module

        sumolib = module("sumolib")  # lazy: SUMO is optional at import time; missing: one SimError line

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

    def half_widths(self, edge_id: str, lane_index: int) -> np.ndarray:
        """``(left, right) [m]``: from the centre of lane ``lane_index`` to the outer edges of the edge's
        leftmost and rightmost passenger lanes (every lane between counts, whatever its class)."""
        lanes = self.edge(edge_id).getLanes()
        car = [lane.getIndex() for lane in self.car_lanes(edge_id)]
        w = np.array([lane.getWidth() for lane in lanes])
        j = lane_index
        return np.array((w[j] / 2.0 + w[j + 1:max(car) + 1].sum(), w[j] / 2.0 + w[min(car):j].sum()))

    # ---- routes ------------------------------------------------------------
    def route(self, edges: Sequence[str], target_lane: int) -> RouteGeometry:
        """Geometry of ``edges`` with the centerline on lane index ``target_lane`` (0 = rightmost).

        The index is clamped to each edge's lanes (lane drops); where the lane
        followed so far has no connection to the next route edge the
        centerline changes, gradually along that edge, to the nearest lane
        of the edge that has one (missing links). Raises :class:`SimError`
        when consecutive edges do not connect.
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
        chosen_lane, chosen_conn = _choose_lanes(lanes_of, conns, int(target_lane))
        # the lane each edge is entered on (the previous connection's target; the start lane on the first)
        entered = [_nearest_lane(lanes_of[0], int(target_lane))] + [c.getToLane() for c in chosen_conn]
        pts, widths, pieces, stop_at, edge_s = self._centerline(edges, entered, chosen_lane, chosen_conn)
        keep = _chain_keep(pts)
        pts, widths = pts[keep], widths[keep]
        keep = _clean_keep(pts)
        center, widths = pts[keep], widths[keep]
        cs = arclength(center)
        grid, gw, bounds, beside = _boundaries(center, cs, widths)
        # stop lines: across the road at the end of the incoming lane, between the two boundaries
        stops = []
        for tls, s_stop, e in stop_at:
            j = min(max(int(np.searchsorted(cs, s_stop - 1e-6)), 1), len(center) - 1)
            c = sample(center, cs, np.array([s_stop]))[0]
            d = center[j] - center[j - 1]
            n = np.array((-d[1], d[0])) / max(float(np.linalg.norm(d)), 1e-12)
            wl, wr = np.interp(s_stop, grid, gw[:, 0]), np.interp(s_stop, grid, gw[:, 1])
            stops.append(StopLine(tls, s_stop, c - wr * n, c + wl * n, e))
        geom = RouteGeometry(edges=edges, target_lane=int(target_lane), center=center, left=bounds[0],
                             right=bounds[1], pieces=pieces, stop_lines=stops, edge_s=edge_s, grid=grid,
                             widths=gw, beside=beside)
        self._routes[key] = geom
        return geom

    def _centerline(self, edges: tuple[str, ...], entered: list, chosen_lane: list, chosen_conn: list
                    ) -> tuple[np.ndarray, np.ndarray, list, list, dict]:
        """The route's raw centerline ``(N, 2)`` [m] and half-widths ``(N, 2)`` (left, right) [m] through the
        chosen lanes and the junctions' internal lanes, its pieces, the signals passed ``(tls, s, edge)``
        and each edge's start arc length."""
        center_parts, width_parts, pieces, stop_at = [], [], [], []
        edge_s: dict[str, float] = {}
        s = 0.0

        def add(lane_id: str, edge_id: str, index: int, shp: np.ndarray, widths: np.ndarray) -> None:
            nonlocal s
            # the gap to the previous piece's end (shapes meet to ~cm) counts to this piece
            pts = np.vstack((center_parts[-1][-1:], shp)) if center_parts else shp
            length = float(arclength(pts)[-1])
            center_parts.append(shp)
            width_parts.append(widths)
            pieces.append(Piece(lane_id, edge_id, index, s, s + length))
            s += length

        for i, e in enumerate(edges):
            edge_s[e] = s
            a, b = entered[i], chosen_lane[i]
            wa, wb = self.half_widths(e, a.getIndex()), self.half_widths(e, b.getIndex())
            if a.getIndex() == b.getIndex():
                shp = self.lane_shape(b.getID())
                widths = np.tile(wb, (len(shp), 1))
            else:  # missing link: change lane along the edge
                shp = blend(self.lane_shape(a.getID()), self.lane_shape(b.getID()))
                f = arclength(shp) / max(float(arclength(shp)[-1]), 1e-9)
                f = (f * f * (3.0 - 2.0 * f))[:, None]
                widths = (1.0 - f) * wa + f * wb
            add(b.getID(), e, b.getIndex(), shp, widths)
            if i == len(edges) - 1:
                break
            tls = chosen_conn[i].getTLSID()
            if tls:
                stop_at.append((tls, s, e))
            # across the junction the half-widths go linearly from this edge's to the next edge's
            w_in, w_out = wb, self.half_widths(edges[i + 1], entered[i + 1].getIndex())
            vias = [(v, self.lane_shape(v)) for v in self.via_chain(chosen_conn[i])]
            total = sum(float(arclength(shp)[-1]) for _, shp in vias)
            done = 0.0
            for via, shp in vias:
                f = (done + arclength(shp)) / max(total, 1e-9)
                done += float(arclength(shp)[-1])
                add(via, via.rsplit("_", 1)[0], int(via.rsplit("_", 1)[1]), shp,
                    (1.0 - f)[:, None] * w_in + f[:, None] * w_out)
        return np.concatenate(center_parts), np.concatenate(width_parts), pieces, stop_at, edge_s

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


def allowed_classes(lane, most: int | None = None) -> str:
    """The vehicle classes a sumolib lane allows, short: ``all``, ``all but bus, tram``, ``bus, taxi`` or
    ``none`` (SUMO's current classes; the deprecated aliases left out); ``most``: name at most that many
    classes, then ``+N more``."""
    from sim.sumo import module

    net_lane = module("sumolib").net.lane
    every = net_lane.SUMO_VEHICLE_CLASSES - net_lane.SUMO_VEHICLE_CLASSES_DEPRECATED
    allowed = set(lane.getPermissions()) & every
    if allowed == every:
        return "all"
    if not allowed:
        return "none"
    closed = every - allowed
    names = sorted(closed if len(closed) < len(allowed) else allowed)
    shown = names if most is None or len(names) <= most else names[:most] + [f"+{len(names) - most} more"]
    return ("all but " if len(closed) < len(allowed) else "") + ", ".join(shown)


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


def _choose_lanes(lanes_of: list, conns: list, target_lane: int) -> tuple[list, list]:
    """The lane driven on each edge and the connection taken into the next one: the target index where
    the connections allow it, else the nearest lane that connects (missing links, lane drops)."""
    cur = _nearest_lane(lanes_of[0], target_lane).getIndex()
    chosen_lane, chosen_conn = [], []
    for i in range(len(lanes_of)):
        if i == len(lanes_of) - 1:
            chosen_lane.append(_nearest_lane(lanes_of[i], cur))
            break
        from_idx = sorted({c.getFromLane().getIndex() for c in conns[i]})
        if cur not in from_idx:
            cur = min(from_idx, key=lambda j: (abs(j - cur), j))
        want = _nearest_lane(lanes_of[i + 1], target_lane).getIndex()
        cands = [c for c in conns[i] if c.getFromLane().getIndex() == cur]
        c = min(cands, key=lambda c: (abs(c.getToLane().getIndex() - want), c.getToLane().getIndex()))
        chosen_lane.append(c.getFromLane())
        chosen_conn.append(c)
        cur = c.getToLane().getIndex()
    return chosen_lane, chosen_conn


def _boundaries(center: np.ndarray, cs: np.ndarray, widths: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], np.ndarray]:
    """The road's left and right boundaries of ``center (N, 2)`` (arc length ``cs``) at half-widths
    ``widths (N, 2)`` -> ``(grid, half-widths on the grid (G, 2), [left, right], beside (G, 2))``.

    The centerline is sampled at its vertices and every BOUNDARY_STEP metres and offset along normals of
    its tangent smoothed over +-TANGENT_SPAN: the centerline has sideways steps and S-bends of decimetres
    where lane shapes meet, which a plain offset by many metres would turn into zigzags."""
    grid = np.unique(np.concatenate((cs, np.arange(0.0, cs[-1], BOUNDARY_STEP))))
    mid = sample(center, cs, grid)
    tan = sample(center, cs, grid + TANGENT_SPAN) - sample(center, cs, grid - TANGENT_SPAN)
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
    normals = np.stack((-tan[:, 1], tan[:, 0]), 1)
    gw = np.stack((np.interp(grid, cs, widths[:, 0]), np.interp(grid, cs, widths[:, 1])), 1)
    beside, bounds = [], []
    for col, side in ((0, +1.0), (1, -1.0)):
        # on the inside of bends tighter than the half-width the offset would fold: cut its loops,
        # and narrow the road there to the distance from the centerline to the cut boundary
        raw, moved = remove_loops(mid + side * gw[:, col:col + 1] * normals, grid, np.pi * gw[:, col] + 1.0)
        gw[moved, col] = np.linalg.norm(raw[moved] - mid[moved], axis=1)
        # where the cut spans a U-turn the boundary has a cusp that belongs there: dropping it as a
        # reversal would make the next point one, and so on through the whole leg
        keep = _clean_keep(raw, protect=_turned_back(moved, tan))
        bounds.append(raw[keep])
        # arc length of the boundary beside every grid point (dropped ones interpolated)
        beside.append(np.interp(np.arange(len(grid)), keep, arclength(raw[keep])))
    return grid, gw, bounds, np.stack(beside, 1)
