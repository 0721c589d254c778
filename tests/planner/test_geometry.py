"""Tier 1: geometry against closed forms and round trips."""

import math

import pytest
import torch

from planner import geometry as G


def circle(radius: float, n: int = 400, arc: float = math.pi) -> torch.Tensor:
    a = torch.linspace(0, arc, n, dtype=torch.float64)
    return torch.stack((radius * torch.sin(a), radius * (1 - torch.cos(a))), -1)  # starts at 0 heading +x, turns left


def test_wrap_angle_range_and_identity():
    a = torch.linspace(-20, 20, 1001, dtype=torch.float64)
    w = G.wrap_angle(a)
    assert (w >= -math.pi).all() and (w < math.pi).all()
    assert torch.allclose(torch.sin(w), torch.sin(a)) and torch.allclose(torch.cos(w), torch.cos(a))


def test_frame_round_trip():
    g = torch.Generator().manual_seed(0)
    xy = torch.randn(5, 7, 2, generator=g, dtype=torch.float64) * 50
    origin = torch.randn(5, 2, generator=g, dtype=torch.float64) * 100
    yaw = torch.rand(5, generator=g, dtype=torch.float64) * 10 - 5
    back = G.from_frame(G.to_frame(xy, origin, yaw), origin, yaw)
    assert torch.allclose(back, xy, atol=1e-9)


def test_to_frame_known_point():
    # origin (1, 1) facing +y: a point 2 m north is 2 m ahead, one 3 m east is 3 m to the right
    p = torch.tensor([[[1.0, 3.0], [4.0, 1.0]]])
    local = G.to_frame(p, torch.tensor([[1.0, 1.0]]), torch.tensor([math.pi / 2]))
    assert torch.allclose(local, torch.tensor([[[2.0, 0.0], [0.0, -3.0]]]), atol=1e-6)


def test_arclength_and_resample_on_circle():
    r = 30.0
    poly = circle(r, 2000)
    s = G.arclength(poly)
    assert s[-1].item() == pytest.approx(math.pi * r, rel=1e-5)
    pts = G.resample(poly, 10, 5.0, start=2.0)
    # points lie on the circle, 5 m of arc apart (chord 2 r sin(5 / 2r))
    assert torch.allclose(torch.linalg.vector_norm(pts - torch.tensor([0.0, r], dtype=pts.dtype), dim=-1),
                          torch.full((10,), r, dtype=pts.dtype), atol=1e-3)
    chords = torch.linalg.vector_norm(pts[1:] - pts[:-1], dim=-1)
    assert torch.allclose(chords, torch.full_like(chords, 2 * r * math.sin(5.0 / (2 * r))), atol=1e-3)


def test_resample_extends_past_ends():
    poly = torch.tensor([[0.0, 0.0], [10.0, 0.0]])
    pts = G.resample(poly, 5, 5.0, start=-5.0)
    assert torch.allclose(pts[:, 0], torch.tensor([-5.0, 0.0, 5.0, 10.0, 15.0]))
    assert torch.allclose(pts[:, 1], torch.zeros(5))


def test_segment_headings_and_midpoints_on_circle():
    r = 20.0
    poly = circle(r, 9, arc=math.pi / 2)
    hd = G.segment_headings(poly)
    step = (math.pi / 2) / 8
    assert torch.allclose(hd, torch.arange(8, dtype=hd.dtype) * step + step / 2, atol=1e-9)
    mids = G.segment_midpoints(poly)
    assert torch.allclose(mids[0], (poly[0] + poly[1]) / 2)


def test_cross_track_straight_and_circle():
    line = torch.tensor([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0], [15.0, 0.0]])
    p = torch.tensor([[2.0, 1.5], [12.0, -0.7]])
    d, idx = G.cross_track_exact(p, line)
    assert torch.allclose(d, torch.tensor([1.5, 0.7]), atol=1e-4) and idx.tolist() == [0, 2]
    dm, idxm = G.cross_track_midpoint(p, line)
    # nearest midpoints (2.5, 0) and (12.5, 0)
    assert torch.allclose(dm, torch.tensor([math.hypot(0.5, 1.5), math.hypot(0.5, 0.7)]), atol=1e-4)
    r = 50.0
    poly = circle(r, 3000)
    q = torch.tensor([[0.0, r - 40.0], [r + 3.0, r]], dtype=poly.dtype)  # 40 m inside the circle centre line...
    d, _ = G.cross_track_exact(q, poly)
    assert torch.allclose(d, torch.tensor([10.0, 3.0], dtype=d.dtype), atol=1e-3)


def test_signed_offset_sides_and_extension():
    line = torch.tensor([[0.0, 0.0], [10.0, 0.0]])
    p = torch.tensor([[5.0, 2.0], [5.0, -3.0], [30.0, 1.0], [-20.0, -1.0]])
    assert torch.allclose(G.signed_offset(p, line), torch.tensor([2.0, -3.0, 1.0, -1.0]), atol=1e-4)


def test_point_box_distance():
    c, yaw = torch.tensor([0.0, 0.0]), torch.tensor(0.0)
    pts = torch.tensor([[5.0, 0.0], [0.0, 3.0], [0.0, 0.0], [4.25, 3.9]])
    d = G.point_box_distance(pts, c, yaw, 4.5, 1.8)
    assert torch.allclose(d, torch.tensor([2.75, 2.1, -0.9, math.hypot(2.0, 3.0)]), atol=1e-4)
    # rotated 90 degrees: the long side now faces +x
    d90 = G.point_box_distance(torch.tensor([[3.0, 0.0]]), c, torch.tensor(math.pi / 2), 4.5, 1.8)
    assert d90.item() == pytest.approx(2.1, abs=1e-4)


def test_boxes_overlap_and_distance():
    z = torch.tensor(0.0)
    a = torch.tensor([0.0, 0.0])
    assert G.boxes_overlap(a, z, 4.5, 1.8, torch.tensor([4.4, 0.0]), z, 4.5, 1.8)
    assert not G.boxes_overlap(a, z, 4.5, 1.8, torch.tensor([4.6, 0.0]), z, 4.5, 1.8)
    # lateral overlap (the case SUMO's own check misses)
    assert G.boxes_overlap(a, z, 4.5, 1.8, torch.tensor([1.0, 1.7]), z, 4.5, 1.8)
    # cross-shaped overlap with no corner inside the other box
    assert G.boxes_overlap(a, z, 10.0, 1.0, a, torch.tensor(math.pi / 2), 10.0, 1.0)
    gap = G.box_box_distance(a, z, 4.5, 1.8, torch.tensor([10.0, 0.0]), z, 4.5, 1.8)
    assert gap.item() == pytest.approx(5.5, abs=1e-4)
    side = G.box_box_distance(a, z, 4.5, 1.8, torch.tensor([0.0, 3.0]), z, 4.5, 1.8)
    assert side.item() == pytest.approx(1.2, abs=1e-4)


def test_heading_error_wraps():
    line = torch.tensor([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])  # east, then north
    yaw = torch.tensor([0.2, math.pi / 2 - 0.1, 2 * math.pi - 0.3])
    err = G.heading_error(yaw, line, torch.tensor([0, 1, 0]))
    assert torch.allclose(err, torch.tensor([0.2, 0.1, 0.3]), atol=1e-5)


def test_projection_under_autograd_equals_the_all_segment_formula():
    """The graph-free choice plus one differentiated segment gives the values, first and second
    derivatives of the minimum over every segment written out."""
    torch.manual_seed(3)
    poly = torch.cumsum(torch.randn(4, 12, 2), 1)
    p = (torch.randn(4, 7, 2) * 4).double().requires_grad_()
    poly = poly.double()

    def brute(p):
        a, ab = poly[:, None, :-1], (poly[:, 1:] - poly[:, :-1])[:, None]
        t = ((p[:, :, None] - a) * ab).sum(-1) / (ab * ab).sum(-1)
        t = torch.cat((t[..., :1].clamp(max=1), t[..., 1:-1].clamp(0, 1), t[..., -1:].clamp(min=0)), -1)
        e = p[:, :, None] - a - t[..., None] * ab
        d = torch.sqrt((e * e).sum(-1) + 1e-9)
        cross = ab[..., 0] * (p[:, :, None, 1] - a[..., 1]) - ab[..., 1] * (p[:, :, None, 0] - a[..., 0])
        signed = torch.where(cross >= 0, d, -d)
        i = d.argmin(-1, keepdim=True)
        return signed.gather(-1, i)[..., 0], i[..., 0]

    got, gi = G.project(p, poly)
    want, wi = brute(p)
    with torch.no_grad():
        plain, pi = G.project(p, poly)
    assert torch.equal(gi, wi) and torch.equal(pi, wi)
    assert torch.allclose(got, want, atol=1e-12) and torch.allclose(plain, want, atol=1e-12)
    w = torch.randn_like(want)
    g1, = torch.autograd.grad((got * w).sum(), p, create_graph=True)
    g2, = torch.autograd.grad((want * w).sum(), p, create_graph=True)
    assert torch.allclose(g1, g2, atol=1e-10)
    h1, = torch.autograd.grad((g1 ** 2).sum(), p)
    h2, = torch.autograd.grad((g2 ** 2).sum(), p)
    assert torch.allclose(h1, h2, atol=1e-9)
