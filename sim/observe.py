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
    """

    def __init__(self, route: RouteGeometry, cfg: SceneConfig, object_points: np.ndarray | None = None):
        self.route = route
        self.cfg = cfg
        self.points = (np.zeros((0, 2)) if object_points is None
                       else np.asarray(object_points, dtype=np.float64).reshape(-1, 2))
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
        r = self.route
        p = np.array((x, y))
        s, lat, seg = r.project(p, self._s_hint)
        self._s_hint = s
        fy = r.heading(seg)
        c, sn = math.cos(fy), math.sin(fy)
        rot = np.array(((c, -sn), (sn, c)))  # world = rot @ local; local = (world - p) @ rot

        s0 = s - self.cfg.back
        sl, sr = r.boundary_s(s0)
        polys = np.stack((
            sample(r.center, r.center_s, s0 + self._offsets),
            sample(r.left, r.left_s, sl + self._offsets),
            sample(r.right, r.right_s, sr + self._offsets),
        ))  # (3, n, 2) world
        polys = (polys - p) @ rot

        pts = self.points
        if stop is not None:
            pts = np.concatenate((pts, self._rows.get(id(stop), stop_row(stop))))
            vd = 0.0
        k = self.cfg.k_objects
        objects = np.zeros((1, k, 2), dtype=np.float32)
        mask = np.zeros((1, k), dtype=bool)
        if len(pts):
            local = (pts - p) @ rot
            d2 = (local * local).sum(1)
            if len(d2) > k:
                idx = np.argpartition(d2, k)[:k]
                idx = idx[np.argsort(d2[idx])]
            else:
                idx = np.argsort(d2)
            objects[0, :len(idx)] = local[idx]
            mask[0, :len(idx)] = True

        h0 = (yaw - fy + math.pi) % (2 * math.pi) - math.pi
        state = np.array([[v, h0, vd]], dtype=np.float32)
        polys32 = polys.astype(np.float32)[:, None]  # (3, 1, n, 2)
        if not (np.isfinite(state).all() and np.isfinite(polys32).all() and np.isfinite(objects).all()):
            raise SimError(f"non-finite observation at ego pose ({x}, {y}, {yaw}), speed {v}")
        # validated above in numpy (cheaper than Scene's torch checks, which cost ~70 us per step)
        scene = Scene.unchecked(torch.from_numpy(state), torch.from_numpy(polys32[0]), torch.from_numpy(polys32[1]),
                                torch.from_numpy(polys32[2]), torch.from_numpy(objects), torch.from_numpy(mask))
        return Observation(scene, s, lat, fy, p, seg, stop)
