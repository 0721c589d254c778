"""The Scene: the one data type that crosses from ``sim/`` to ``planner/``.

Everything is in the **ego frame**: origin at the ego reference point (the
rear-axle centre), +x along the target-lane centerline tangent at the
centerline point nearest the ego, +y to the left. ``h0`` is the ego heading in
this frame.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from planner import geometry

FORMAT = "rnnplan.scene/1"
# The polylines start this far behind the ego's projection onto each of them [m]: one point spacing
# (SceneConfig.spacing, 5 m) of road behind the rear axle, so the projection is their second point and the
# segment behind it is in the scene too (docs/planner.md; the synthetic scenes and the SUMO observation)
BACK = 5.0


class SceneError(ValueError):
    """A Scene's tensors are malformed (shape, dtype, non-finite values) or a file is not a Scene file."""


@dataclass(frozen=True)
class Scene:
    """A batch of planning problems, float32, in the ego frame.

    Attributes:
        state: ``(B, 3)`` ``[v0 m/s, h0 rad, vd m/s]``.
        centerline: ``(B, n, 2) [m]`` target-lane centerline.
        left: ``(B, n, 2) [m]`` left road boundary, in the direction of travel.
        right: ``(B, n, 2) [m]`` right road boundary, in the direction of travel.
        objects: ``(B, k, 2) [m]`` object points; invalid slots are (0, 0).
        object_mask: ``(B, k)`` bool, True where a slot holds an object.
    """

    state: Tensor
    centerline: Tensor
    left: Tensor
    right: Tensor
    objects: Tensor
    object_mask: Tensor

    def __post_init__(self) -> None:
        t = self.state
        if not isinstance(t, Tensor) or t.ndim != 2 or t.shape[1] != 3:
            raise SceneError(f"state must be a (B, 3) tensor, got {_shape(t)}")
        b = t.shape[0]
        n = None
        for name in ("centerline", "left", "right"):
            p = getattr(self, name)
            if not isinstance(p, Tensor) or p.ndim != 3 or p.shape[0] != b or p.shape[2] != 2:
                raise SceneError(f"{name} must be a ({b}, n, 2) tensor, got {_shape(p)}")
            n = p.shape[1] if n is None else n
            if p.shape[1] != n or n < 2:
                raise SceneError(f"{name} has {p.shape[1]} points; all polylines need the same n >= 2 (n={n})")
        o, m = self.objects, self.object_mask
        if not isinstance(o, Tensor) or o.ndim != 3 or o.shape[0] != b or o.shape[2] != 2:
            raise SceneError(f"objects must be a ({b}, k, 2) tensor, got {_shape(o)}")
        if not isinstance(m, Tensor) or m.shape != o.shape[:2] or m.dtype != torch.bool:
            raise SceneError(f"object_mask must be a bool ({b}, {o.shape[1]}) tensor, got {_shape(m)}")
        for name in ("state", "centerline", "left", "right", "objects"):
            v = getattr(self, name)
            if not v.is_floating_point():
                raise SceneError(f"{name} must be floating point, got {v.dtype}")
            if not bool(torch.isfinite(v).all()):
                bad = int((~torch.isfinite(v)).reshape(b, -1).any(-1).nonzero()[0, 0]) if b else 0
                raise SceneError(f"{name} has non-finite values (first in batch entry {bad})")

    @classmethod
    def unchecked(cls, *tensors: Tensor) -> "Scene":
        """Wrap tensors already known to be valid, skipping validation (for use
        inside ``torch.func`` transforms, where data-dependent checks cannot run)."""
        obj = object.__new__(cls)
        for name, t in zip(SCENE_FIELDS, tensors):
            object.__setattr__(obj, name, t)
        return obj

    # ---- sizes -------------------------------------------------------------
    @property
    def batch(self) -> int:
        return self.state.shape[0]

    @property
    def n_points(self) -> int:
        return self.centerline.shape[1]

    @property
    def k_objects(self) -> int:
        return self.objects.shape[1]

    def __len__(self) -> int:
        return self.batch

    # ---- batching ----------------------------------------------------------
    def tensors(self) -> dict[str, Tensor]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def __getitem__(self, idx) -> "Scene":
        """Sub-batch; an int index keeps the batch dimension."""
        if isinstance(idx, int):
            idx = slice(idx, idx + 1) if idx != -1 else slice(-1, None)
        return Scene(**{k: v[idx] for k, v in self.tensors().items()})

    def to(self, device: str | torch.device) -> "Scene":
        return Scene(**{k: v.to(device) for k, v in self.tensors().items()})

    @staticmethod
    def cat(scenes: Sequence["Scene"]) -> "Scene":
        if not scenes:
            raise SceneError("cannot concatenate zero scenes")
        names = scenes[0].tensors().keys()
        try:
            return Scene(**{k: torch.cat([s.tensors()[k] for s in scenes]) for k in names})
        except RuntimeError as e:
            raise SceneError(f"scenes do not share n and k: {e}") from None

    # ---- persistence -------------------------------------------------------
    def digest(self) -> str:
        """SHA-256 over the tensors' bytes: equal Scenes have equal digests."""
        h = hashlib.sha256()
        for k, v in self.tensors().items():
            h.update(k.encode())
            h.update(v.detach().cpu().contiguous().numpy().tobytes())
        return h.hexdigest()

    def save(self, path: str | Path, meta: dict | None = None) -> None:
        """Write atomically (temporary file, then rename)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        payload = {"format": FORMAT, "meta": meta or {}, "digest": self.digest(),
                   **{k: v.detach().cpu() for k, v in self.tensors().items()}}
        try:
            torch.save(payload, tmp)
            tmp.replace(path)
        except BaseException:
            tmp.unlink(missing_ok=True)  # never leave a half-written file behind
            raise

    @staticmethod
    def load(path: str | Path) -> tuple["Scene", dict]:
        """Read a Scene file; returns ``(scene, meta)``. Raises SceneError on any malformed file."""
        path = Path(path)
        if not path.is_file():
            raise SceneError(f"{path}: no such scene file")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # torch raises many types for corrupt files
            raise SceneError(f"{path}: not a readable scene file ({type(e).__name__})") from None
        if not isinstance(payload, dict) or payload.get("format") != FORMAT:
            raise SceneError(f"{path}: not a scene file (format {payload.get('format') if isinstance(payload, dict) else None!r})")
        try:
            scene = Scene(**{f.name: payload[f.name] for f in dataclasses.fields(Scene)})
        except KeyError as e:
            raise SceneError(f"{path}: scene file lacks {e}") from None
        if scene.digest() != payload.get("digest"):
            raise SceneError(f"{path}: digest mismatch, the file is corrupt")
        return scene, payload.get("meta", {})

    # ---- construction ------------------------------------------------------
    @staticmethod
    def from_polylines(state: Sequence[float], centerline, left, right, objects=(), *, n: int = 40,
                       spacing: float = 2.5, k: int = 20, start: float | None = None,
                       back: float = BACK) -> "Scene":
        """One-scene constructor from raw ego-frame polylines of any length.

        Polylines may have any number (>= 2 distinct) of points, duplicates,
        and be shorter or longer than ``n * spacing``; each is resampled to
        ``n`` points at ``spacing`` metres starting at arc length ``start``
        (default: ``back`` metres before the point nearest the origin), and
        extended linearly past its ends. Objects beyond ``k`` keep the
        nearest ``k`` to the origin.

        ``state: [v0 m/s, h0 rad, vd m/s]``; polylines ``(N_i, 2) [m]``;
        ``objects: (M, 2) [m]``. Returns a Scene with batch 1.
        """
        try:
            raw_state = np.asarray(state, dtype=np.float32)
        except (TypeError, ValueError) as e:
            raise SceneError(f"state must be 3 numbers [v0 m/s, h0 rad, vd m/s], got {state!r} ({e})") from None
        if raw_state.size != 3:
            raise SceneError(f"state must be 3 numbers [v0 m/s, h0 rad, vd m/s], got {raw_state.size} "
                             f"(shape {raw_state.shape})")
        st = torch.as_tensor(raw_state).reshape(1, 3)
        polys = []
        for name, raw in (("centerline", centerline), ("left", left), ("right", right)):
            p = torch.as_tensor(np.asarray(raw, dtype=np.float32))
            if p.ndim != 2 or p.shape[1] != 2:
                raise SceneError(f"{name} must be (N, 2), got {tuple(p.shape)}")
            if not bool(torch.isfinite(p).all()):
                raise SceneError(f"{name} has non-finite values")
            p = geometry.dedupe(p)
            if p.shape[0] < 2:
                raise SceneError(f"{name} needs at least two distinct points")
            polys.append(p)
        s0 = start
        if s0 is None:
            s0 = nearest_arclength(polys[0], torch.zeros(2)) - back
        out = [geometry.resample(p[None], n, spacing, start=_start_for(p, polys[0], s0))[0] for p in polys]
        objs = torch.as_tensor(np.asarray(objects, dtype=np.float32)).reshape(-1, 2)
        return Scene.build(st, out[0][None], out[1][None], out[2][None], [objs], k)

    @staticmethod
    def build(state: Tensor, centerline: Tensor, left: Tensor, right: Tensor, objects: Sequence[Tensor],
              k: int) -> "Scene":
        """Batched constructor: pads/truncates each entry's ``(M_i, 2)`` object points to the nearest ``k``."""
        b = state.shape[0]
        obj = torch.zeros(b, k, 2, dtype=torch.float32)
        mask = torch.zeros(b, k, dtype=torch.bool)
        for i, o in enumerate(objects):
            if o.numel() == 0:
                continue
            if not bool(torch.isfinite(o).all()):
                raise SceneError(f"objects of batch entry {i} have non-finite values")
            order = torch.linalg.vector_norm(o, dim=-1).argsort()[:k]
            obj[i, : len(order)] = o[order]
            mask[i, : len(order)] = True
        return Scene(state.float(), centerline.float(), left.float(), right.float(), obj, mask)


SCENE_FIELDS = tuple(f.name for f in dataclasses.fields(Scene))  # in constructor order


def nearest_arclength(poly: Tensor, point: Tensor) -> float:
    """Arc length along ``poly (N, 2)`` of the foot of ``point (2,)`` on it [m] (ends extended)."""
    seg = geometry.segments(poly, extend_ends=True)
    t = geometry._segment_params(point[None], seg)[0][0]
    a = poly[:-1]
    ab = poly[1:] - a  # the segments' starts and vectors, as segments() computes them
    i = int(torch.linalg.vector_norm(point - (a + t[..., None] * ab), dim=-1).argmin())
    return float(geometry.arclength(poly)[i]) + float(t[i]) * float(torch.linalg.vector_norm(ab[i]))


def _start_for(p: Tensor, center: Tensor, s_center: float) -> float:
    """Where to start resampling a boundary so it spans the same stretch as the centerline."""
    if p is center:
        return s_center
    anchor = geometry.resample(center[None], 1, 1.0, start=s_center)[0, 0]
    return nearest_arclength(p, anchor)


def _shape(t) -> str:
    return str(tuple(t.shape)) + f" {t.dtype}" if isinstance(t, Tensor) else type(t).__name__
