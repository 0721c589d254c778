"""Pure, batched, differentiable planar geometry.

All functions take torch tensors with arbitrary leading batch dimensions
(written ``...``) and never loop in Python over points or batch entries.
Angles are radians, lengths metres. A polyline is ``(..., N, 2)``, ordered
in the direction of travel.
"""

from __future__ import annotations

import contextlib
import math
from typing import NamedTuple

import torch
from torch import Tensor


def wrap_angle(a: Tensor) -> Tensor:
    """Wrap angles to [-pi, pi). ``a: (...) [rad]``."""
    return torch.remainder(a + math.pi, 2.0 * math.pi) - math.pi


def rotate(xy: Tensor, yaw: Tensor) -> Tensor:
    """Rotate points counter-clockwise by ``yaw``. ``xy: (..., P, 2)``, ``yaw: (...)``."""
    c, s = torch.cos(yaw)[..., None], torch.sin(yaw)[..., None]
    x, y = xy[..., 0], xy[..., 1]
    return torch.stack((c * x - s * y, s * x + c * y), dim=-1)


def to_frame(xy: Tensor, origin: Tensor, yaw: Tensor) -> Tensor:
    """World points into the frame at ``origin`` with x-axis at angle ``yaw``.

    ``xy: (..., P, 2) [m]``, ``origin: (..., 2) [m]``, ``yaw: (...) [rad]`` -> ``(..., P, 2)``.
    """
    return rotate(xy - origin[..., None, :], -yaw)


def from_frame(xy: Tensor, origin: Tensor, yaw: Tensor) -> Tensor:
    """Inverse of :func:`to_frame`."""
    return rotate(xy, yaw) + origin[..., None, :]


def arclength(poly: Tensor) -> Tensor:
    """Cumulative arc length from the first point. ``(..., N, 2) -> (..., N) [m]``."""
    seg = torch.linalg.vector_norm(poly[..., 1:, :] - poly[..., :-1, :], dim=-1)
    return torch.cat((torch.zeros_like(seg[..., :1]), torch.cumsum(seg, dim=-1)), dim=-1)


def resample(poly: Tensor, n: int, spacing: float, start: Tensor | float = 0.0) -> Tensor:
    """Points at arc lengths ``start + spacing * i``, ``i < n``.

    Beyond either end the first/last segment is extended linearly, so the
    result always has ``n`` points. Segments must have non-zero length
    (see :func:`dedupe` for raw input).

    ``poly: (..., N, 2)`` with ``N >= 2``; ``start: (...) or float [m]`` -> ``(..., n, 2)``.
    """
    s = arclength(poly)  # (..., N)
    start = torch.as_tensor(start, dtype=poly.dtype, device=poly.device)
    target = start[..., None] + spacing * torch.arange(n, dtype=poly.dtype, device=poly.device)
    target = target.expand(*s.shape[:-1], n).contiguous()
    hi = torch.searchsorted(s.contiguous(), target).clamp(1, s.shape[-1] - 1)
    lo = hi - 1
    s_lo, s_hi = s.gather(-1, lo), s.gather(-1, hi)
    frac = (target - s_lo) / (s_hi - s_lo)
    p_lo = poly.gather(-2, lo[..., None].expand(*lo.shape, 2))
    p_hi = poly.gather(-2, hi[..., None].expand(*hi.shape, 2))
    return p_lo + frac[..., None] * (p_hi - p_lo)


def dedupe(poly: Tensor, eps: float = 1e-6) -> Tensor:
    """Drop consecutive duplicate points of one polyline ``(N, 2) -> (M, 2)``, ``M <= N``."""
    if poly.shape[0] < 2:
        return poly
    keep = torch.ones(poly.shape[0], dtype=torch.bool, device=poly.device)
    keep[1:] = torch.linalg.vector_norm(poly[1:] - poly[:-1], dim=-1) > eps
    return poly[keep]


def segment_midpoints(poly: Tensor) -> Tensor:
    """``(..., N, 2) -> (..., N-1, 2)``."""
    return 0.5 * (poly[..., 1:, :] + poly[..., :-1, :])


def segment_headings(poly: Tensor) -> Tensor:
    """Heading of each segment. ``(..., N, 2) -> (..., N-1) [rad]``."""
    d = poly[..., 1:, :] - poly[..., :-1, :]
    return torch.atan2(d[..., 1], d[..., 0])


def offset_polyline(poly: Tensor, d: float | Tensor) -> Tensor:
    """``poly (..., n, 2)`` moved ``d [m]`` to its left (negative: right), each point along the normal
    of the segment that starts there (the last point along the last segment's).

    On a straight line this is the parallel line at distance |d|; on a curve
    each point keeps its offset from the segment it starts, so the line's
    length changes by about ``d`` times the turned angle.
    """
    h = segment_headings(poly)                                     # (..., n - 1)
    h = torch.cat((h, h[..., -1:]), -1)
    d = torch.as_tensor(d, dtype=poly.dtype, device=poly.device)
    return poly + d[..., None, None] * torch.stack((-torch.sin(h), torch.cos(h)), -1)


def cross_track_midpoint(p: Tensor, poly: Tensor) -> tuple[Tensor, Tensor]:
    """The paper's cross-track error: distance to the nearest segment midpoint.

    ``p: (..., T, 2)``, ``poly: (..., N, 2)`` -> ``(dist (..., T) [m], segment index (..., T))``.
    """
    mids = segment_midpoints(poly)  # (..., N-1, 2)
    d = _safe_norm(p[..., :, None, :] - mids[..., None, :, :])  # (..., T, N-1)
    dist, idx = d.min(dim=-1)
    return dist, idx


class Segments(NamedTuple):
    """A polyline's segments, for projecting many points onto it (:func:`segments`).

    Stored by coordinate: a reduction over a trailing dimension of 2 costs
    several times an elementwise product in PyTorch, and these tensors are
    read at every step of every plan.
    """

    ax: Tensor   # (..., S) segment start x [m]
    ay: Tensor   # (..., S) segment start y [m]
    dx: Tensor   # (..., S) segment vector x [m]
    dy: Tensor   # (..., S) segment vector y [m]
    len2: Tensor  # (..., S) squared lengths [m^2], at least 1e-12
    lo: Tensor   # (S,) lower bound of the segment parameter (-inf on an extended first segment)
    hi: Tensor   # (S,) upper bound (+inf on an extended last segment)


def segments(poly: Tensor, extend_ends: bool) -> Segments:
    """Segments of ``poly (..., N, 2)``; with ``extend_ends`` the end segments reach to infinity."""
    a = poly[..., :-1, :]
    ab = poly[..., 1:, :] - a
    nseg = poly.shape[-2] - 1
    lo = torch.zeros(nseg, dtype=poly.dtype, device=poly.device)
    hi = torch.ones(nseg, dtype=poly.dtype, device=poly.device)
    if extend_ends:
        lo[0] = -math.inf
        hi[-1] = math.inf
    ax, ay = a.unbind(-1)
    dx, dy = ab.unbind(-1)
    return Segments(ax.contiguous(), ay.contiguous(), dx.contiguous(), dy.contiguous(),
                    (dx * dx + dy * dy).clamp_min(1e-12), lo, hi)


def _segment_params(p: Tensor, seg: Segments) -> tuple[Tensor, Tensor, Tensor]:
    """Projection of points ``p (..., T, 2)`` onto every segment.

    Returns ``t (..., T, S)`` (segment parameter, clamped to [lo, hi]) and
    ``apx, apy (..., T, S)``, the points relative to each segment start.
    """
    apx = p[..., 0, None] - seg.ax[..., None, :]
    apy = p[..., 1, None] - seg.ay[..., None, :]
    t = (apx * seg.dx[..., None, :] + apy * seg.dy[..., None, :]) / seg.len2[..., None, :]
    return torch.maximum(torch.minimum(t, seg.hi), seg.lo), apx, apy


def _distance(t: Tensor, apx: Tensor, apy: Tensor, dx: Tensor, dy: Tensor) -> Tensor:
    """Distance to the foot at segment parameter ``t`` (finite gradient at 0), elementwise."""
    ex, ey = apx - t * dx, apy - t * dy
    return torch.sqrt(ex * ex + ey * ey + 1e-9)


def _signed(d: Tensor, apx: Tensor, apy: Tensor, dx: Tensor, dy: Tensor) -> Tensor:
    """``d`` signed by the side of the segment the point lies on (z of d x ap; left positive)."""
    return torch.where(dx * apy - dy * apx >= 0, d, -d)


def cross_track_exact(p: Tensor, poly: Tensor) -> tuple[Tensor, Tensor]:
    """Exact point-to-polyline distance (segments, ends not extended).

    ``p: (..., T, 2)``, ``poly: (..., N, 2)`` -> ``(dist (..., T) [m], segment index (..., T))``.
    """
    signed, idx = project(p, poly, extend_ends=False)
    return signed.abs(), idx


def project(p: Tensor, poly: Tensor, extend_ends: bool = True) -> tuple[Tensor, Tensor]:
    """Signed distance of points to a polyline (positive to its left) and the nearest segment.

    With ``extend_ends`` the first and last segments are extended to
    infinity, so points beyond the polyline's ends still get a meaningful
    side; without it the distance is the exact point-to-polyline distance.
    ``p: (..., T, 2)``, ``poly: (..., N, 2)`` -> ``(signed (..., T) [m], segment index (..., T))``.
    """
    return project_onto(p, segments(poly, extend_ends))


def project_onto(p: Tensor, seg: Segments) -> tuple[Tensor, Tensor]:
    """:func:`project` onto precomputed :func:`segments` (reused when the points change but the polyline does not).

    Under autograd the nearest segment is chosen without a graph and only it
    is differentiated: the distance is a minimum over segments, so its first
    and second derivatives are the chosen segment's alone, and autograd then
    records (..., T) tensors instead of (..., T, S) ones.
    """
    differentiable = torch.is_grad_enabled() and (p.requires_grad or seg.ax.requires_grad)
    with torch.no_grad() if differentiable else contextlib.nullcontext():
        t, apx, apy = _segment_params(p, seg)
        dx, dy = seg.dx[..., None, :], seg.dy[..., None, :]
        d = _distance(t, apx, apy, dx, dy)
        idx = d.argmin(dim=-1, keepdim=True)  # (..., T, 1)
    if differentiable:
        shape = idx.shape[:-1]

        def pick(x: Tensor) -> Tensor:  # (..., S) -> (..., T) at the chosen segments
            return x[..., None, :].expand(*shape, x.shape[-1]).gather(-1, idx)[..., 0]

        i = idx[..., 0]
        dx, dy = pick(seg.dx), pick(seg.dy)
        apx, apy = p[..., 0] - pick(seg.ax), p[..., 1] - pick(seg.ay)
        t = (apx * dx + apy * dy) / pick(seg.len2)
        t = torch.maximum(torch.minimum(t, seg.hi[i]), seg.lo[i])
        return _signed(_distance(t, apx, apy, dx, dy), apx, apy, dx, dy), i
    return _signed(d, apx, apy, dx, dy).gather(-1, idx)[..., 0], idx[..., 0]


def stations(p: Tensor, poly: Tensor) -> tuple[Tensor, Tensor]:
    """Arc length of each point's foot on ``poly`` and its signed offset (left +).

    ``p: (B, P, 2)``, ``poly: (B, N, 2)`` -> ``(s (B, P) [m], lat (B, P) [m])``; ends extended, so a
    point behind the first point gets s < 0.
    """
    lat, seg = project(p, poly, extend_ends=True)
    a = poly.gather(1, seg[..., None].expand(*seg.shape, 2))
    ab = poly.gather(1, (seg + 1)[..., None].expand(*seg.shape, 2)) - a
    along = ((p - a) * ab).sum(-1) / torch.linalg.vector_norm(ab, dim=-1).clamp_min(1e-9)
    return arclength(poly).gather(1, seg) + along, lat


def signed_offset(p: Tensor, poly: Tensor) -> Tensor:
    """Signed lateral distance of points from a polyline, positive to its left (ends extended).

    ``p: (..., T, 2)``, ``poly: (..., N, 2)`` -> ``(..., T) [m]``.
    """
    return project(p, poly, extend_ends=True)[0]


def heading_error(yaw: Tensor, poly: Tensor, seg_idx: Tensor) -> Tensor:
    """Absolute wrapped difference between ``yaw`` and the heading of segment ``seg_idx``.

    ``yaw: (..., T) [rad]``, ``poly: (..., N, 2)``, ``seg_idx: (..., T)`` -> ``(..., T) [rad]``.
    """
    hd = segment_headings(poly).gather(-1, seg_idx)
    return wrap_angle(yaw - hd).abs()


def box_corners(center: Tensor, yaw: Tensor, length: float | Tensor, width: float | Tensor) -> Tensor:
    """Corners of oriented boxes, counter-clockwise from front-left.

    ``center: (..., 2)``, ``yaw: (...)`` -> ``(..., 4, 2) [m]``.
    """
    hl = torch.as_tensor(length, dtype=center.dtype) / 2
    hw = torch.as_tensor(width, dtype=center.dtype) / 2
    hl, hw = torch.broadcast_tensors(hl * torch.ones_like(yaw), hw * torch.ones_like(yaw))
    local = torch.stack(
        (torch.stack((hl, hw), -1), torch.stack((-hl, hw), -1), torch.stack((-hl, -hw), -1),
         torch.stack((hl, -hw), -1)), dim=-2)
    return rotate(local, yaw) + center[..., None, :]


def point_box_distance(points: Tensor, center: Tensor, yaw: Tensor, length: float | Tensor,
                       width: float | Tensor) -> Tensor:
    """Signed distance from points to an oriented box (negative inside).

    ``points: (..., P, 2)``, ``center: (..., 2)``, ``yaw: (...)`` -> ``(..., P) [m]``.
    """
    hl = torch.as_tensor(length, dtype=points.dtype)[..., None] if torch.is_tensor(length) else length
    hw = torch.as_tensor(width, dtype=points.dtype)[..., None] if torch.is_tensor(width) else width
    return point_box_distance_xy(points[..., 0], points[..., 1], center[..., 0, None], center[..., 1, None],
                                 yaw[..., None], hl, hw)


def point_box_distance_xy(px: Tensor, py: Tensor, cx: Tensor, cy: Tensor, yaw: Tensor, length: float | Tensor,
                          width: float | Tensor) -> Tensor:
    """:func:`point_box_distance` by coordinate: every argument broadcasts to the result's shape.

    ``px, py``: the points [m]; ``cx, cy``: the box centres [m]; ``yaw`` [rad];
    ``length``, ``width`` [m]. Nothing is stacked into a trailing dimension
    of 2: Inductor's C++ backend turned the backward of that form's
    reduction over the points into one parallel region per element
    (measured in the compiled cost: 35 ms against 4 ms at batch 512).
    """
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    dx, dy = px - cx, py - cy
    qx = (cos * dx + sin * dy).abs() - length / 2
    qy = (cos * dy - sin * dx).abs() - width / 2
    ox, oy = qx.clamp_min(0), qy.clamp_min(0)
    return torch.sqrt(ox * ox + oy * oy + 1e-9) + torch.maximum(qx, qy).clamp_max(0)


def boxes_overlap(c1: Tensor, yaw1: Tensor, l1: float | Tensor, w1: float | Tensor,
                  c2: Tensor, yaw2: Tensor, l2: float | Tensor, w2: float | Tensor) -> Tensor:
    """Separating-axis test for pairs of oriented boxes (touching counts as overlap).

    Shapes broadcast: ``c: (..., 2)``, ``yaw: (...)`` -> ``(...) bool``.
    """
    k1 = box_corners(c1, yaw1, l1, w1)
    k2 = box_corners(c2, yaw2, l2, w2)
    k1, k2 = torch.broadcast_tensors(k1, k2)
    yaw1, yaw2 = torch.broadcast_tensors(yaw1, yaw2)
    axes = torch.stack((yaw1, yaw1 + math.pi / 2, yaw2, yaw2 + math.pi / 2), -1)  # (..., 4)
    dirs = torch.stack((torch.cos(axes), torch.sin(axes)), -1)  # (..., 4, 2)
    p1 = torch.einsum("...ad,...cd->...ac", dirs, k1)  # (..., 4 axes, 4 corners)
    p2 = torch.einsum("...ad,...cd->...ac", dirs, k2)
    separated = (p1.max(-1).values < p2.min(-1).values) | (p2.max(-1).values < p1.min(-1).values)
    return ~separated.any(-1)


def box_box_distance(c1: Tensor, yaw1: Tensor, l1: float | Tensor, w1: float | Tensor,
                     c2: Tensor, yaw2: Tensor, l2: float | Tensor, w2: float | Tensor) -> Tensor:
    """Clearance between oriented boxes: 0 when they overlap, else the gap.

    For disjoint convex polygons the closest pair involves a vertex of one, so
    the gap is the smaller of the corner-to-box distances both ways.
    Shapes broadcast: ``c: (..., 2)``, ``yaw: (...)`` -> ``(...) [m]``.
    """
    k1 = box_corners(c1, yaw1, l1, w1)
    k2 = box_corners(c2, yaw2, l2, w2)
    d12 = point_box_distance(k1, c2, yaw2, l2, w2).min(-1).values
    d21 = point_box_distance(k2, c1, yaw1, l1, w1).min(-1).values
    gap = torch.minimum(d12, d21).clamp_min(0)
    return torch.where(boxes_overlap(c1, yaw1, l1, w1, c2, yaw2, l2, w2), torch.zeros_like(gap), gap)


def _safe_norm(v: Tensor, eps: float = 1e-9) -> Tensor:
    """Euclidean norm over the last dim with a finite gradient at 0."""
    return torch.sqrt((v * v).sum(-1) + eps)
