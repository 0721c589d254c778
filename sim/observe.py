"""Observation: the ego's world pose + cached route geometry -> a planner Scene.

The Scene is in the ego frame (``planner.scene``): origin at the ego's
rear-axle centre, +x along the target centerline's tangent at the centerline
point nearest the ego, +y left.

Everything that does not change during an episode (route polylines and their
arc lengths, the frozen vehicles' object points) is computed once; a step only
interpolates ~120 points, rotates them and picks the nearest objects, in
numpy, then hands the arrays to torch without copying.

Object points. A frozen vehicle becomes ``points_per_vehicle`` points on its
long axis, at ``centre + linspace(-1, 1, n) * (L/2 - 1 m)`` - the same layout
as the planner's synthetic training scenes, so the planner sees in SUMO what
it was trained on. One centre point (the paper) lets the ego's box cut the
ends of a 5 m vehicle, since the cost only sees the point; three points put
every part of the box within ~1.3 m of a point. A red or yellow signal ahead
adds a row of points across the road at the stop line, from 0.5 m inside the
right boundary to 0.5 m inside the left one at ``ROW_SPACING``, and sets
``vd = 0`` (again as in training).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from planner.config import SceneConfig
from planner.scene import Scene
from sim.errors import SimError
from sim.network import RouteGeometry, StopLine, sample

ROW_SPACING = 1.5  # [m] red-light row point spacing; matches planner.synthetic
ROW_INSET = 0.5  # [m] first/last row point inside the boundaries; matches planner.synthetic
OBSERVE_OUTSIDE = 3.0  # [m] object points further outside the road boundaries are not observed


def vehicle_points(center: np.ndarray, yaw: np.ndarray, length: np.ndarray, n: int = 3) -> np.ndarray:
    """Object points of vehicle boxes: ``center (V, 2) [m]``, ``yaw (V,) [rad]``, ``length (V,) [m]`` -> ``(V*n, 2)``."""
    along = np.linspace(-1.0, 1.0, n) if n > 1 else np.zeros(1)
    half = np.maximum(np.asarray(length, dtype=np.float64) / 2.0 - 1.0, 0.0)
    d = np.stack((np.cos(yaw), np.sin(yaw)), -1)  # (V, 2)
    pts = center[:, None, :] + (half[:, None] * along[None, :])[..., None] * d[:, None, :]
    return pts.reshape(-1, 2)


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
    segment of the projection; ``stop``: the stop line shown as objects, if any.
    """

    scene: Scene
    s: float
    lateral: float
    frame_yaw: float
    origin: np.ndarray
    seg: int
    stop: StopLine | None


class Observer:
    """Builds Scenes for one route and one set of frozen vehicles.

    ``object_points: (M, 2) [m]`` world-frame points of the frozen vehicles.
    :meth:`observe` serves the closed loop (one pose per step);
    :meth:`build` is the batched core that both it and the scene generator
    (:mod:`sim.scenes`) use, so a training scene and a closed-loop
    observation at the same pose are the same arrays.
    """

    def __init__(self, route: RouteGeometry, cfg: SceneConfig, object_points: np.ndarray | None = None):
        self.route = route
        self.cfg = cfg
        pts = (np.zeros((0, 2)) if object_points is None
               else np.asarray(object_points, dtype=np.float64).reshape(-1, 2))
        # vehicles far off this road (another carriageway, a parallel street) are not observed:
        # an ego on the road cannot touch them, and the planner never saw such points in training
        self.points = pts[route.distance_outside(pts) <= OBSERVE_OUTSIDE] if len(pts) else pts
        self._offsets = cfg.spacing * np.arange(cfg.n_points)
        self._rows = {id(sl): stop_row(sl) for sl in route.stop_lines}
        self._s_hint: float | None = None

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
        pts = self.points
        if stop is not None:
            pts = np.concatenate((pts, self._rows.get(id(stop), stop_row(stop))))
        arrays, fy, ok = self.build(p[None], np.array([yaw]), np.array([v]), np.array([vd]), np.array([s]),
                                    np.array([seg]), pts[None], np.ones((1, len(pts)), dtype=bool),
                                    np.array([stop is not None]))
        if not ok[0]:
            raise SimError(f"non-finite observation at ego pose ({x}, {y}, {yaw}), speed {v}")
        # validated in numpy by build (cheaper than Scene's torch checks, which cost ~70 us per step)
        scene = Scene.unchecked(*(torch.from_numpy(a) for a in arrays))
        return Observation(scene, s, lat, float(fy[0]), p, seg, stop)

    def build(self, xy: np.ndarray, yaw: np.ndarray, v: np.ndarray, vd: np.ndarray, s: np.ndarray,
              seg: np.ndarray, points: np.ndarray, valid: np.ndarray, stopped: np.ndarray
              ) -> tuple[tuple[np.ndarray, ...], np.ndarray, np.ndarray]:
        """Scene arrays for ``B`` ego poses on this route (the batched core).

        Args:
            xy: ``(B, 2) [m]`` rear-axle positions (world); ``yaw, v, vd``: ``(B,)`` [rad, m/s, m/s].
            s, seg: ``(B,)`` the poses' centerline arc length [m] and segment (from
                :func:`sim.network.project_many`).
            points: ``(B, M, 2) [m]`` world object points (vehicles, stop rows); ``valid (B, M)`` bool.
            stopped: ``(B,)`` bool, a red-light row is among the points: ``vd = 0``.

        Returns ``((state, centerline, left, right, objects, mask), frame_yaw (B,), finite (B,))``:
        float32 Scene tensors as numpy arrays in :class:`planner.scene.Scene` field order, the
        world heading of each ego frame's +x axis, and which entries are all finite.
        """
        r = self.route
        b, n = len(xy), len(self._offsets)
        fy = r.headings(seg)
        c, sn = np.cos(fy)[:, None], np.sin(fy)[:, None]

        s0 = s - self.cfg.back
        sl, sr = r.boundary_s_many(s0)
        off = self._offsets[None]
        polys = np.stack((
            sample(r.center, r.center_s, (s0[:, None] + off).ravel()),
            sample(r.left, r.left_s, (sl[:, None] + off).ravel()),
            sample(r.right, r.right_s, (sr[:, None] + off).ravel()),
        )).reshape(3, b, n, 2) - xy[None, :, None, :]
        # rotate into the ego frame: local = R(-fy) (world - origin)
        px, py = polys[..., 0], polys[..., 1]
        polys = np.stack((px * c + py * sn, py * c - px * sn), -1)

        k = self.cfg.k_objects
        objects = np.zeros((b, k, 2), dtype=np.float32)
        mask = np.zeros((b, k), dtype=bool)
        if points.shape[1]:
            rel = points - xy[:, None, :]
            local = np.stack((rel[..., 0] * c + rel[..., 1] * sn, rel[..., 1] * c - rel[..., 0] * sn), -1)
            d2 = np.where(valid, (local * local).sum(-1), np.inf)
            if d2.shape[1] > k:
                idx = np.argpartition(d2, k, axis=1)[:, :k]
                idx = np.take_along_axis(idx, np.argsort(np.take_along_axis(d2, idx, 1), axis=1), 1)
            else:
                idx = np.argsort(d2, axis=1)
            m = min(k, d2.shape[1])
            keep = np.isfinite(np.take_along_axis(d2, idx, 1))
            objects[:, :m] = np.take_along_axis(local, idx[..., None], 1) * keep[..., None]
            mask[:, :m] = keep

        h0 = (yaw - fy + math.pi) % (2 * math.pi) - math.pi
        state = np.stack((v, h0, np.where(stopped, 0.0, vd)), -1).astype(np.float32)
        polys32 = polys.astype(np.float32)
        finite = (np.isfinite(state).all(1) & np.isfinite(polys32).all((0, 2, 3)) & np.isfinite(objects).all((1, 2)))
        return (state, polys32[0], polys32[1], polys32[2], objects, mask), fy, finite
