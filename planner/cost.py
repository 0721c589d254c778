"""The paper's differentiable driving cost, with a defined boundary term.

    L = sum_t w_t * (alpha*E_cte + beta*E_he + gamma*E_ve + mu*E_col + rho*E_bnd),
    w_t = t (t = 1..T; the paper's t-weighting) or 1; optionally the boundary
    and the collision term weigh every step by T (``boundary_weighting``,
    ``collision_weighting = "flat"``).

- ``E_cte``: distance of the reference point to the target centerline: the
  paper's nearest-segment-midpoint distance, or the exact point-to-segment one
  (first and last segments extended, so a plan that runs past the
  polyline's end is measured against the line, not the end point).
- ``E_he``: wrapped |yaw - heading of the segment E_cte chose|.
- ``E_ve``: |v - vd|.
- ``E_col = sum_o exp((d0 - d_o) / s)`` over valid objects, ``d_o`` the
  distance from the object point to the ego *box* (0 on contact); the paper's
  form is d0 = 5 m, s = 1 m. The paper leaves the ego point unspecified; the
  box makes the penalty as large at a side contact as at a front contact.
- ``E_bnd`` (not defined in the paper): for each boundary, with ``d`` the
  distance of the ego box's outermost corner *inside* that boundary
  (negative outside) and ``m`` = ``boundary_margin`` (0.25 m), the term adds
  (:func:`boundary_penalty`) the hinge ``h + h^2`` with ``h = relu(m - d)``:
  zero while the whole box is more than m inside the road, it grows linearly
  then quadratically as a corner nears and crosses a boundary (see
  :func:`boundary_term` for how d is measured; an exp barrier was measured
  and rejected, docs/history.md).

Smooth absolute values (``sqrt(x^2 + e^2) - e``, ``e`` = ``abs_smoothing``,
1e-3) keep second derivatives finite for the Newton optimiser; they are 0 at
0 and differ from |x| by at most e.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import torch
from torch import Tensor

from planner import geometry
from planner.config import CostConfig, VehicleConfig
from planner.jit import compile_or_eager
from planner.scene import Scene

TERMS = ("cte", "he", "ve", "col", "bnd")


def _sabs(x: Tensor, e: float = 1e-3) -> Tensor:
    return torch.sqrt(x * x + e * e) - e


class Road(NamedTuple):
    """What the cost reads of a scene batch's road, prepared once (no gradient flows into it).

    ``centerline (B, N, 2)``; ``seg``: its segments, ends extended;
    ``headings (B, S) [rad]``; ``width_left``, ``width_right (B, S) [m]``: the
    signed offsets of the left/right boundary from each segment's midpoint
    (positive inside the road).
    """

    centerline: Tensor
    seg: geometry.Segments
    headings: Tensor
    width_left: Tensor
    width_right: Tensor


def road(scene: Scene) -> Road:
    """The :class:`Road` of ``scene``."""
    cl = scene.centerline
    mids = geometry.segment_midpoints(cl)                       # (B, S, 2)
    # the midpoints lie right of the left boundary (negative offset) and left of the right one
    return Road(cl, geometry.segments(cl, extend_ends=True), geometry.segment_headings(cl),
                -geometry.signed_offset(mids, scene.left), geometry.signed_offset(mids, scene.right))


def step_terms(scene: Scene, states: Tensor, cfg: CostConfig, veh: VehicleConfig,
               compiled: bool = False) -> dict[str, Tensor]:
    """Unweighted per-step terms. ``states: (B, T, 4)`` -> each ``(B, T)``.

    ``compiled``: the terms through ``torch.compile`` (the same values to
    float rounding; first- but not second-order gradients, so the training
    loss only).
    """
    fn = _compiled_terms() if compiled and torch.is_grad_enabled() else _terms
    out = fn(states, road(scene), scene.objects, scene.object_mask, scene.state[:, 2:3], cfg, veh)
    return dict(zip(TERMS, out))


def _terms(states: Tensor, r: Road, objects: Tensor, mask: Tensor, vd: Tensor, cfg: CostConfig,
           veh: VehicleConfig) -> tuple[Tensor, ...]:
    """``(cte, he, ve, col, bnd)``, each ``(B, T)``, of ``states (B, T, 4)`` on road ``r``.

    ``objects (B, k, 2)`` with ``mask (B, k)``; ``vd (B, 1) [m/s]``. Written by
    coordinate, without stacking pairs into trailing dimensions of 2, for the
    compiled cost (:func:`planner.geometry.point_box_distance_xy`).
    """
    x, y, yaw, v = states.unbind(-1)
    lat, near = geometry.project_onto(states[..., :2], r.seg)
    if cfg.cte == "midpoint":
        cte, idx = geometry.cross_track_midpoint(states[..., :2], r.centerline)
    else:
        cte, idx = _sabs(lat, cfg.abs_smoothing), near
    he = _sabs(geometry.wrap_angle(yaw - r.headings.gather(-1, idx)), cfg.abs_smoothing)
    ve = _sabs(v - vd, cfg.abs_smoothing)

    cos, sin = torch.cos(yaw)[..., None], torch.sin(yaw)[..., None]
    d_obj = geometry.point_box_distance_xy(objects[..., 0][:, None, :], objects[..., 1][:, None, :],
                                           x[..., None] + veh.center_offset * cos, y[..., None] + veh.center_offset * sin,
                                           yaw[..., None], veh.length, veh.width)   # (B, T, k)
    col = (torch.exp((cfg.collision_radius - d_obj) / cfg.collision_scale) * mask[:, None, :]).sum(-1)
    bnd = _boundary(lat, near, yaw - r.headings.gather(-1, near), r.width_left, r.width_right, cfg, veh)
    return cte, he, ve, col, bnd


@functools.cache
def _compiled_terms():
    return compile_or_eager(_terms, "the cost")


def boundary_term(scene: Scene, lat: Tensor, seg: Tensor, rel_yaw: Tensor, cfg: CostConfig,
                  veh: VehicleConfig) -> Tensor:
    """``E_bnd`` per step ``(B, T)``.

    ``lat: (B, T) [m]``: signed lateral offset of the reference point from the
    centerline segment ``seg: (B, T)`` nearest it; ``rel_yaw: (B, T) [rad]``:
    heading relative to that segment. Lateral positions are measured in that
    segment's frame: the road's extent there is the signed offset of the
    left/right boundaries from the segment's midpoint, and the box's outermost
    corner on each side lies at the box centre's lateral position plus its
    rotated half-extent. One point-to-polyline search per step serves the
    cross-track error and this term; it differs from the exact
    corner-to-boundary distance only through the road's curvature over the
    car's length.
    """
    r = road(scene)
    return _boundary(lat, seg, rel_yaw, r.width_left, r.width_right, cfg, veh)


def _boundary(lat: Tensor, seg: Tensor, rel_yaw: Tensor, width_left: Tensor, width_right: Tensor, cfg: CostConfig,
              veh: VehicleConfig) -> Tensor:
    """:func:`boundary_term` with the road's widths ``(B, S)`` given."""
    s, c = torch.sin(rel_yaw), torch.cos(rel_yaw)
    lat_c = lat + veh.center_offset * s
    ext = 0.5 * (veh.length * s.abs() + veh.width * c.abs())
    inside_left = width_left.gather(-1, seg) - (lat_c + ext)
    inside_right = width_right.gather(-1, seg) + (lat_c - ext)
    return boundary_penalty(inside_left, cfg) + boundary_penalty(inside_right, cfg)


def boundary_penalty(inside: Tensor, cfg: CostConfig) -> Tensor:
    """Penalty of a corner ``inside [m]`` inside a boundary (negative: outside), elementwise."""
    h = torch.relu(cfg.boundary_margin - inside)
    return h + h * h


def weights(cfg: CostConfig, horizon: int, like: Tensor, term: str = "cte") -> Tensor:
    """Per-step weights ``(T,)`` of ``term``: t for t = 1..T, or ones (``time_weighting`` off).

    With ``boundary_weighting = "flat"`` the boundary term weighs every step
    like the last one (T, or 1 without the t-weighting); ``collision_weighting``
    the same for the collision term.
    """
    if not cfg.time_weighting:
        return torch.ones(horizon, dtype=like.dtype, device=like.device)
    if (term, "flat") in (("bnd", cfg.boundary_weighting), ("col", cfg.collision_weighting)):
        return torch.full((horizon,), float(horizon), dtype=like.dtype, device=like.device)
    return torch.arange(1, horizon + 1, dtype=like.dtype, device=like.device)


def weighted_steps(cfg: CostConfig, terms: dict[str, Tensor], horizon: int, like: Tensor,
                   repeat: int = 1, after: int = 0) -> dict[str, Tensor]:
    """Each term's per-step cost, coefficient and step weight applied: ``{term: (B, R*T)}``.

    ``terms``: :func:`step_terms`' unweighted ``(B, R*T)``, ``R`` = ``repeat``
    sequences of ``horizon`` steps laid end to end (the lattice scores its
    candidates that way), each weighted as one horizon; with ``after``, each
    sequence holds only that horizon's steps ``after + 1 .. horizon`` (a plan's
    steps beyond its own horizon, :meth:`planner.modes.ModePlanner.cost_to_go`).
    """
    coef = {"cte": cfg.alpha, "he": cfg.beta, "ve": cfg.gamma, "col": cfg.mu, "bnd": cfg.rho}
    return {k: coef[k] * terms[k] * weights(cfg, horizon, like, k)[after:].repeat(repeat) for k in TERMS}


def evaluate(scene: Scene, states: Tensor, cfg: CostConfig, veh: VehicleConfig,
             compiled: bool = False) -> dict[str, Tensor]:
    """Total cost and each weighted term.

    ``states: (B, T, 4)`` -> ``{"total": (B,), "cte": (B,), ..., "steps": {term: (B, T) unweighted}}``;
    ``compiled``: see :func:`step_terms`.
    """
    terms = step_terms(scene, states, cfg, veh, compiled)
    out: dict = {k: w.sum(-1) for k, w in weighted_steps(cfg, terms, states.shape[-2], states).items()}
    out["total"] = sum(out[k] for k in TERMS)
    out["steps"] = terms
    return out
