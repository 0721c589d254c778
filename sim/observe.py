"""Observation: the ego's world pose + cached route geometry -> a planner Scene.

The Scene is in the ego frame (``planner.scene``): origin at the ego's
rear-axle centre, +x along the target centerline's tangent at the centerline
point nearest the ego (smoothed, below), +y left.

Everything that does not change during an episode (route polylines and their
arc lengths, the frozen vehicles' object points) is computed once; a step only
interpolates ~120 points, rotates them and picks the nearest objects, in
one compiled pass (numba, :func:`_scene_into`), then hands the arrays to
torch without copying.

Object points. A frozen vehicle becomes ``n`` = 3 points (``planner.synthetic.POINTS_PER_VEHICLE``) on its
long axis, at ``centre + linspace(-1, 1, n) * (L/2 - 1 m)`` - the same layout
as the planner's synthetic training scenes, so the planner sees in SUMO what
it was trained on. One centre point (the paper) lets the ego's box cut the
ends of a 5 m vehicle, since the cost only sees the point; three points put
every part of the box within ~1.3 m of a point. A red or yellow signal ahead
adds a row of points across the road at the stop line, from 0.5 m inside the
right boundary to 0.5 m inside the left one at ``ROW_SPACING``, and sets
``vd = 0`` (again as in training).

The two driving rules below are named parts with their values, :class:`ObserveConfig`; an
ablation turns either off (``no_smoothing``, ``no_blocked_cap``: :data:`sim.planners.ABLATIONS`).

Smoothed centerline. With ``center_smoothing`` h > 0 each centerline
point is the mean of the route's centerline at ``s - h``, ``s`` and ``s + h``
and the frame's +x is the chord from ``s - h`` to ``s + h``: SUMO lanes jog
sideways across junctions (1.6 m over 3.5 m on fokr_bs), and the frame of the
raw segment under the ego turned with every jog. The boundaries stay exact.

Blocked road. Frozen vehicles never move, so a vehicle that leaves no gap
for the ego beside it -- between the road boundaries and the other vehicles
level with it -- is a wall like a red light: with ``blocked_decel`` b
> 0 the desired speed becomes ``min(vd, sqrt(2 b max(0, gap)))``, ``gap`` the
distance from the ego's front bumper to the first such vehicle point less
``BLOCKED_BUFFER`` (:func:`blocked_speed`). A vehicle the ego can pass leaves
``vd`` alone, so the planner still decides to go around it.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
import torch
from numba import njit

from planner.config import SceneConfig, VehicleConfig
from planner.scene import BACK, Scene
from sim.errors import SimError
from sim.network import RouteGeometry, StopLine, _f64, _point_at, project_many

ROW_SPACING = 1.5  # [m] red-light row point spacing; matches planner.synthetic
ROW_INSET = 0.5  # [m] first/last row point inside the boundaries; matches planner.synthetic
OFFROAD_TOL = 0.3  # [m] a footprint corner this far outside a boundary is off-road (the loop's test)
VEHICLE_HALF_WIDTH = 0.9  # [m] of a frozen vehicle whose width the caller does not give
BLOCKED_BUFFER = 2.5  # [m] the ego aims to stop this far short of a blocking vehicle's nearest axis point
BLOCKED_CLEARANCE = 0.3  # [m] a gap passes the ego with this much room on each side
BLOCKED_LEVEL = 4.0  # [m] vehicle points within this route arc length of each other stand level
STOP_DECEL = 2.5  # [m/s^2] a red light is shown once a stop at this rate needs ...
STOP_LOOKAHEAD = 46.0  # [m] ... less than this much more road (planner.synthetic's rows: 6 + U(0, 40) m beyond it)

_ALL_VALID = np.ones((0, 0), dtype=bool)  # Observer.build's valid=None, for the kernel


@dataclass(frozen=True)
class ObserveConfig:
    """The observation's driving rules (the module docstring): what the closed loop and the scenes cut from
    SUMO networks (:mod:`sim.scenes`) show the planner beyond the geometry. Not a planner setting: a
    network plans what it is shown. 0 turns a rule off; what each measured: docs/history.md, "The planner
    (paper, gaps filled)"."""

    # h [m], at most scene.spacing: each centerline point is the mean of the route's centerline at s - h,
    # s and s + h, so a lane's sideways jog across a junction reaches the planner as a lane shift.
    # 5 m fixed all five jog failures tried (2.5 m three): random episodes 86.0 % -> 90.0 %
    center_smoothing: float = 5.0
    # b [m/s^2]: behind a frozen vehicle that leaves the ego no gap, vd is capped to stop BLOCKED_BUFFER
    # short of it at this deceleration, a gentle stop (a red light's view assumes STOP_DECEL, 2.5):
    # random episodes 71.0 % -> 76.5 %, where the network had edged off the road around a stopped car
    blocked_decel: float = 2.0

    def validate(self, scene: SceneConfig) -> None:
        """SimError unless ``0 <= center_smoothing <= scene.spacing`` and ``blocked_decel >= 0``."""
        if not 0 <= self.center_smoothing <= scene.spacing:
            raise SimError(f"observe.center_smoothing={self.center_smoothing} must be in [0, scene.spacing]")
        if not self.blocked_decel >= 0:
            raise SimError(f"observe.blocked_decel={self.blocked_decel} must be >= 0")


def vehicle_points(center: np.ndarray, yaw: np.ndarray, length: np.ndarray, n: int = 3) -> np.ndarray:
    """Object points of vehicle boxes: ``center (V, 2) [m]``, ``yaw (V,) [rad]``, ``length (V,) [m]`` -> ``(V*n, 2)``."""
    along = np.linspace(-1.0, 1.0, n) if n > 1 else np.zeros(1)
    half = np.maximum(np.asarray(length, dtype=np.float64) / 2.0 - 1.0, 0.0)
    d = np.stack((np.cos(yaw), np.sin(yaw)), -1)  # (V, 2)
    pts = center[:, None, :] + (half[:, None] * along[None, :])[..., None] * d[:, None, :]
    return pts.reshape(-1, 2)


def stop_in_view(distance: float, v: float, reach: float = math.inf) -> bool:
    """Whether a red light ``distance`` [m] ahead of the rear axle enters the Scene at speed ``v`` [m/s].

    Within ``v^2 / (2 STOP_DECEL) + STOP_LOOKAHEAD`` and ``reach`` (the
    network's object range): where the synthetic training scenes put their
    red-light rows. Farther away the stop needs no action yet, and showing it
    would set ``vd = 0`` with the row beyond what the network sees -- a scene
    it never trained on (measured: a red light 370 m ahead on highway made it
    creep at 3 m/s for 15 s and then swerve off the road).
    """
    return distance <= min(v * v / (2.0 * STOP_DECEL) + STOP_LOOKAHEAD, reach)


def stop_row(line: StopLine, spacing: float = ROW_SPACING, inset: float = ROW_INSET) -> np.ndarray:
    """Points across the road along a stop line, right to left -> ``(P, 2) [m]``."""
    width = float(np.linalg.norm(line.left - line.right))
    u = (line.left - line.right) / max(width, 1e-9)
    r = np.arange(inset, max(width - inset, inset) + 1e-6, spacing)
    return line.right[None, :] + r[:, None] * u[None, :]


@dataclass
class Observation:
    """One step's observation.

    ``scene``: batch-1 Scene; ``s`` [m]: arc length of the ego's projection on
    the centerline; ``lateral`` [m]: signed offset from the target centerline
    (+left); ``frame_yaw`` [rad]: world heading of the ego frame's +x axis;
    ``origin (2,)`` [m]: world position of the frame origin; ``seg``: centerline
    segment of the projection; ``stop``: the stop line shown as objects, if any;
    ``h0`` [rad], ``vd`` [m/s]: the scene's heading error and desired speed as
    Python floats (the loop records them every step; indexing the tensor costs more).
    """

    scene: Scene
    s: float
    lateral: float
    frame_yaw: float
    origin: np.ndarray
    seg: int
    stop: StopLine | None
    h0: float = math.nan
    vd: float = math.nan


class Observer:
    """Builds Scenes for one route and one set of frozen vehicles.

    ``object_points: (M, 2) [m]`` world-frame points of the frozen vehicles
    (on their long axes, :func:`vehicle_points`); ``half_widths (M,) [m]``
    (or one value) the half width of each point's vehicle; ``vehicle``: the
    ego's dimensions (for the blocked-road speed cap).
    :meth:`observe` serves the closed loop (one pose per step);
    :meth:`build` is the batched core that both it and the scene generator
    (:mod:`sim.scenes`) use, so a training scene and a closed-loop
    observation at the same pose are the same arrays.
    """

    def __init__(self, route: RouteGeometry, cfg: SceneConfig, object_points: np.ndarray | None = None,
                 half_widths: np.ndarray | float = VEHICLE_HALF_WIDTH, vehicle: VehicleConfig = VehicleConfig(),
                 rules: ObserveConfig = ObserveConfig()):
        rules.validate(cfg)
        self.route = route
        self.cfg = cfg
        self.rules = rules
        self._offsets = cfg.spacing * np.arange(cfg.n_points)
        self._vehicle = vehicle
        self.set_objects(object_points, half_widths)
        self._s_hint: float | None = None

    def set_objects(self, object_points: np.ndarray | None, half_widths: np.ndarray | float = VEHICLE_HALF_WIDTH
                    ) -> None:
        """The vehicles' object points ``(M, 2) [m]`` (world) and half widths from now on.

        The constructor's; moving traffic (:mod:`sim.loop`) sets each step's, which the planner sees as
        standing where they are (and the blocked-road cap as standing there)."""
        route, rules, vehicle = self.route, self.rules, self._vehicle
        pts = (np.zeros((0, 2)) if object_points is None
               else np.asarray(object_points, dtype=np.float64).reshape(-1, 2))
        # A point on a vehicle's long axis more than its half width + OFFROAD_TOL outside the road
        # is not observed: that vehicle's near side is beyond where the ego can reach without being
        # off-road already (which ends the episode), and the planner never saw points beside the road
        # in training -- a car parked just off a narrow road made it brake and swerve off the road.
        half = np.broadcast_to(np.asarray(half_widths, dtype=np.float64), (len(pts),))
        if len(pts):
            near = route.distance_outside(pts) <= half + OFFROAD_TOL
            pts, half = pts[near], half[near]
        self.points = pts
        # frozen vehicles never move: which of them block the road is fixed for the episode
        block = blocking_s(route, pts[None], None, half[None], vehicle.width)[0] if rules.blocked_decel > 0 else []
        self._block_s = sorted(float(b) for b in block if math.isfinite(b))  # for bisect, one pose per step
        # one step's object points (1, M, 2): without a red light, and with each of the route's stop rows
        self._step_points = {None: self.points[None]}
        self._step_points.update({id(sl): np.concatenate((self.points, stop_row(sl)))[None]
                                  for sl in route.stop_lines})

    def reset(self) -> None:
        self._s_hint = None

    def observe(self, x: float, y: float, yaw: float, v: float, vd: float, stop: StopLine | None = None
                ) -> Observation:
        """Scene for the ego at rear-axle ``(x, y) [m]``, heading ``yaw`` [rad], speed ``v`` [m/s].

        ``vd`` [m/s] is the desired speed; with ``stop`` (a red/yellow stop
        line ahead) its row of points is added and ``vd`` becomes 0.
        """
        p = np.array((x, y))
        s, lat, seg = self.route.project(p, self._s_hint)
        self._s_hint = s
        pts = self._step_points.get(None if stop is None else id(stop))
        if pts is None:  # a stop line that is not this route's
            pts = np.concatenate((self.points, stop_row(stop)))[None]
        pose = np.array((yaw, v, vd, s))  # one array, sliced into the (1,) arguments
        if self._block_s:  # blocked_speed for one pose: the first of the episode's blocking points ahead
            i = bisect.bisect_right(self._block_s, s)
            if i < len(self._block_s):
                pose[2] = min(vd, _stop_speed(self._block_s[i] - s - self._vehicle.front_offset,
                                              self.rules.blocked_decel))
        arrays, fy, ok = self.build(p[None], pose[0:1], pose[1:2], pose[2:3], pose[3:4], np.array([seg]), pts,
                                    None, np.array([stop is not None]), capped=True)
        h0, vd_seen = arrays[0][0, 1:].tolist()
        if not ok[0]:
            raise SimError(f"non-finite observation at ego pose ({x}, {y}, {yaw}), speed {v}")
        # validated in numpy by build (cheaper than Scene's torch checks, which cost ~70 us per step)
        scene = Scene.unchecked(*(torch.from_numpy(a) for a in arrays))
        return Observation(scene, s, lat, float(fy[0]), p, seg, stop, h0, vd_seen)

    def build(self, xy: np.ndarray, yaw: np.ndarray, v: np.ndarray, vd: np.ndarray, s: np.ndarray,
              seg: np.ndarray, points: np.ndarray, valid: np.ndarray | None, stopped: np.ndarray,
              capped: bool = False) -> tuple[tuple[np.ndarray, ...], np.ndarray, np.ndarray]:
        """Scene arrays for ``B`` ego poses on this route (the batched core).

        Args:
            xy: ``(B, 2) [m]`` rear-axle positions (world); ``yaw, v, vd``: ``(B,)`` [rad, m/s, m/s].
            s, seg: ``(B,)`` the poses' centerline arc length [m] and segment (from
                :func:`sim.network.project_many`).
            points: ``(B, M, 2) [m]`` world object points (vehicles, stop rows); ``valid (B, M)`` bool,
                or None: all valid.
            stopped: ``(B,)`` bool, a red-light row is among the points: ``vd = 0``.
            capped: ``vd`` already holds the blocked-road cap (the loop's, from the blocking points
                it finds once per episode); else, with ``blocked_decel`` > 0, the cap is
                computed here from ``points`` (each the axis of a 1.8 m wide vehicle).

        Returns ``((state, centerline, left, right, objects, mask), frame_yaw (B,), finite (B,))``:
        float32 Scene tensors as numpy arrays in :class:`planner.scene.Scene` field order, the
        world heading of each ego frame's +x axis, and which entries are all finite.

        One compiled pass over the poses (:func:`_scene_into`), whatever ``B``: the closed loop
        calls it with ``B = 1`` every step, the scene generator with thousands.
        """
        r = self.route
        b, m, k = len(xy), points.shape[1], self.cfg.k_objects
        state = np.empty((b, 3), dtype=np.float32)
        polys = np.empty((3, b, len(self._offsets), 2), dtype=np.float32)
        objects = np.zeros((b, k, 2), dtype=np.float32)
        mask = np.zeros((b, k), dtype=bool)
        fy = np.empty(b)
        finite = np.empty(b, dtype=bool)
        _scene_into(r.center, r.center_s, r.left, r.left_s, r.right, r.right_s, r.seg_heading, r.grid,
                    r.beside, self._offsets, BACK, float(self.rules.center_smoothing),
                    _f64(xy), _f64(yaw), _f64(v), _f64(vd), _f64(s), np.ascontiguousarray(seg, dtype=np.int64),
                    _f64(points).reshape(b, m, 2),
                    _ALL_VALID if valid is None else np.ascontiguousarray(valid, dtype=bool),
                    np.ascontiguousarray(stopped, dtype=bool), state, polys, objects, mask, fy, finite)
        if self.rules.blocked_decel > 0 and not capped:
            block_s = blocking_s(r, points, valid, VEHICLE_HALF_WIDTH, self._vehicle.width)
            cap = blocked_speed(block_s, s, self.rules.blocked_decel, self._vehicle.front_offset)
            state[:, 2] = np.minimum(state[:, 2], cap)
            finite &= np.isfinite(state).all(1)
        return (state, polys[0], polys[1], polys[2], objects, mask), fy, finite


@njit(cache=True)
def _scene_into(center, center_s, left, left_s, right, right_s, seg_heading, grid, beside, offsets, back, h,
                xy, yaw, v, vd, s, seg, points, valid, stopped, state, polys, objects, mask, fy, finite):
    """:meth:`Observer.build`'s arrays, written into ``state (B, 3), polys (3, B, n, 2), objects (B, k, 2),
    mask (B, k), fy (B,), finite (B,)`` (float32 but ``fy``; ``objects``/``mask`` zeroed by the caller).
    ``valid (B, M)`` bool, or ``(0, 0)``: every point valid.

    One compiled pass per pose: the closed loop calls this with ``B = 1`` every step, where a numpy
    version spent its time on per-call overhead (~40 calls, ~0.6 ms), not arithmetic.
    """
    n, k = len(offsets), objects.shape[1]
    all_valid = valid.shape[0] == 0  # _ALL_VALID
    for b in range(len(xy)):
        if h > 0:  # the frame along the smoothed centerline: its chord over s -+ h
            x0, y0 = _point_at(center, center_s, s[b] - h)
            x1, y1 = _point_at(center, center_s, s[b] + h)
            fy[b] = math.atan2(y1 - y0, x1 - x0)
        else:
            fy[b] = seg_heading[seg[b]]
        c, sn = math.cos(fy[b]), math.sin(fy[b])
        ox, oy = xy[b, 0], xy[b, 1]
        ok = True

        s0 = s[b] - back
        extra = s0 - min(max(s0, grid[0]), grid[-1])  # the boundaries' arc lengths extrapolate with slope 1
        starts = (s0, np.interp(s0, grid, beside[:, 0]) + extra, np.interp(s0, grid, beside[:, 1]) + extra)
        for line in range(3):
            poly, cum = (center, center_s) if line == 0 else (left, left_s) if line == 1 else (right, right_s)
            for j in range(n):
                wx, wy = _point_at(poly, cum, starts[line] + offsets[j])
                if line == 0 and h > 0:  # three-tap mean along the centerline; the boundaries stay exact
                    ax, ay = _point_at(center, center_s, s0 - h + offsets[j])
                    bx, by = _point_at(center, center_s, s0 + h + offsets[j])
                    wx, wy = (wx + ax + bx) / 3.0, (wy + ay + by) / 3.0
                dx, dy = wx - ox, wy - oy
                polys[line, b, j, 0] = dx * c + dy * sn
                polys[line, b, j, 1] = dy * c - dx * sn
                ok = ok and np.isfinite(polys[line, b, j, 0]) and np.isfinite(polys[line, b, j, 1])

        m = points.shape[1]
        if m:
            lx, ly, d2 = np.empty(m), np.empty(m), np.empty(m)
            for i in range(m):
                dx, dy = points[b, i, 0] - ox, points[b, i, 1] - oy
                lx[i], ly[i] = dx * c + dy * sn, dy * c - dx * sn
                d2[i] = lx[i] * lx[i] + ly[i] * ly[i] if all_valid or valid[b, i] else np.inf
                ok = ok and not np.isnan(d2[i])
            order = np.argsort(d2, kind="mergesort")  # nearest first; equally near ones in point order
            for slot in range(min(k, m)):
                i = order[slot]
                if np.isfinite(d2[i]):
                    objects[b, slot, 0], objects[b, slot, 1] = lx[i], ly[i]
                    mask[b, slot] = True
                    ok = ok and np.isfinite(objects[b, slot, 0]) and np.isfinite(objects[b, slot, 1])

        state[b, 0] = v[b]
        state[b, 1] = (yaw[b] - fy[b] + math.pi) % (2 * math.pi) - math.pi  # h0
        state[b, 2] = 0.0 if stopped[b] else vd[b]
        finite[b] = ok and np.isfinite(state[b, 0]) and np.isfinite(state[b, 1]) and np.isfinite(state[b, 2])


def blocking_s(route: RouteGeometry, points: np.ndarray, valid: np.ndarray | None,
               half_widths: np.ndarray | float, ego_width: float) -> np.ndarray:
    """Route arc length [m] of each vehicle point that blocks the road, ``inf`` for the others.

    ``points (B, M, 2) [m]`` world vehicle axis points (B independent sets), ``valid (B, M)`` or
    None, ``half_widths`` each point's vehicle half width (broadcast to ``(B, M)``). A point on the
    road blocks when the road's cross-section there -- from the right to the left boundary, less
    every valid vehicle level with it (its centerline arc length within ``BLOCKED_LEVEL``), each
    its own width -- leaves no gap of ``ego_width`` plus ``BLOCKED_CLEARANCE`` on each side.
    Measured in route coordinates (arc length, signed offset from the target centerline), so the
    loop computes it once per episode for its frozen vehicles. -> ``(B, M)``.
    """
    b, m = points.shape[:2]
    if m == 0:
        return np.full((b, 0), np.inf)
    sq, lat, _ = project_many(route.center, route.center_s, points.reshape(-1, 2).astype(np.float64))
    sq, lat = sq.reshape(b, m), lat.reshape(b, m)
    wl, wr = route.half_widths(sq)
    ok = np.ones((b, m), dtype=bool) if valid is None else valid
    half = np.broadcast_to(np.asarray(half_widths, dtype=np.float64), (b, m))
    cand = ok & (lat < wl) & (lat > -wr)
    # each candidate's cross-section: the other points' intervals relative to it, (B, M candidates, M points)
    rel = lat[:, None, :] - lat[:, :, None]
    level = ok[:, None, :] & (np.abs(sq[:, None, :] - sq[:, :, None]) <= BLOCKED_LEVEL)
    lo = np.where(level, rel - half[:, None, :], np.inf)
    hi = np.where(level, rel + half[:, None, :], -np.inf)
    order = np.argsort(lo, axis=-1)
    lo, hi = np.take_along_axis(lo, order, -1), np.take_along_axis(hi, order, -1)
    road_lo, road_hi = (-wr - lat)[..., None], (wl - lat)[..., None]  # (B, M, 1)
    # gap before each interval's start: from the farthest reach of the road edge and the intervals before it
    reach = np.maximum.accumulate(np.concatenate((road_lo, np.maximum(hi, road_lo)), -1), -1)
    gaps = np.minimum(np.concatenate((lo, road_hi), -1), road_hi) - reach
    blocked = cand & (gaps.max(-1) < ego_width + 2 * BLOCKED_CLEARANCE)
    return np.where(blocked, sq, np.inf)


def blocked_speed(block_s: np.ndarray, s: np.ndarray, decel: float, front: float) -> np.ndarray:
    """Desired-speed cap ``(B,) [m/s]`` (``inf``: no blocking point ahead) for rear axles at route arc
    lengths ``s (B,) [m]``: stop ``BLOCKED_BUFFER`` short of the first blocking point ahead
    (``block_s (B, M)``, :func:`blocking_s`) at ``decel [m/s^2]``; ``front [m]``: rear axle to front bumper."""
    ahead = np.where(block_s > s[:, None], block_s, np.inf).min(-1, initial=np.inf)
    return _stop_speed(ahead - s - front, decel)


def _stop_speed(distance, decel: float):
    """Speed [m/s] from which braking at ``decel [m/s^2]`` stops ``BLOCKED_BUFFER`` short of ``distance [m]``."""
    return np.sqrt(2.0 * decel * np.maximum(distance - BLOCKED_BUFFER, 0.0))
