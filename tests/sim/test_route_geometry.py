"""Route-ahead geometry: chaining through junctions, boundaries, fallbacks, arc length."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim.errors import SimError
from sim.network import load_network, sample
from sim.scenario import NETWORK_DIR

from .conftest import build_test_net

JUNCTION = NETWORK_DIR / "junction.net.xml"


def _max_jump(route) -> float:
    """Largest gap between consecutive lane pieces (end of one shape to start of the next)."""
    net = load_network(JUNCTION)
    gaps = []
    for a, b in zip(route.pieces[:-1], route.pieces[1:]):
        gaps.append(float(np.linalg.norm(net.lane_shape(a.lane_id)[-1] - net.lane_shape(b.lane_id)[0])))
    return max(gaps)


@pytest.mark.parametrize("edges,lane", [(["W2J", "J2E"], 0), (["W2J", "J2E"], 1), (["W2J", "J2N"], 1),
                                        (["S2J", "J2W"], 1), (["N2J", "J2W"], 0)])
def test_junction_chaining_is_continuous(edges, lane):
    r = load_network(JUNCTION).route(edges, lane)
    kinds = [p.lane_id.startswith(":") for p in r.pieces]
    assert kinds[0] is False and kinds[-1] is False and any(kinds)  # lane, internal lane(s), lane
    assert _max_jump(r) < 0.05
    # arc length is continuous and matches the pieces
    assert r.pieces[0].s0 == 0.0 and r.pieces[-1].s1 == pytest.approx(r.length, abs=1e-6)
    for a, b in zip(r.pieces[:-1], r.pieces[1:]):
        assert a.s1 == pytest.approx(b.s0)
    # the heading turns smoothly: no segment direction flips
    d = np.diff(r.center, axis=0)
    h = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    assert np.all(np.abs(np.diff(h)) < math.radians(35))


def test_left_turn_uses_split_internal_lanes():
    r = load_network(JUNCTION).route(["W2J", "J2N"], 1)
    internal = [p.lane_id for p in r.pieces if p.lane_id.startswith(":")]
    assert len(internal) == 2  # the left turn's internal lane is split at the internal junction
    end = r.center[-1]
    assert end == pytest.approx(np.array([1.75, 150.0]), abs=0.05)


def test_missing_link_falls_back_to_a_neighbouring_lane():
    # only lane 1 of W2J turns left: asking for lane 0 follows lane 1
    r = load_network(JUNCTION).route(["W2J", "J2N"], 0)
    assert r.pieces[0].lane_id == "W2J_1"


def test_boundaries_are_the_outer_lane_edges():
    r = load_network(JUNCTION).route(["W2J", "J2E"], 0)
    before = r.left[:, 0] < -12
    assert r.left[before, 1] == pytest.approx(0.0, abs=1e-6)  # road centre line: leftmost lane's left edge
    assert r.right[r.right[:, 0] < -12, 1] == pytest.approx(-7.0, abs=1e-6)
    assert [s.tls_id for s in r.stop_lines] == ["J"]
    assert r.stop_lines[0].s == pytest.approx(139.0, abs=0.01)


def test_curve_arc_length_and_lateral_offset():
    r = load_network(NETWORK_DIR / "curved.net.xml").route(["C0", "C1", "C2"], 0)
    net = load_network(NETWORK_DIR / "curved.net.xml")
    # lane 0 is the outer lane of this left curve; SUMO spreads lanes to the right of the edge's
    # reference line, so its centre is 2.5 lane widths outside the 150 m reference arc
    arc = r.pieces[2].s1 - r.pieces[2].s0
    assert arc == pytest.approx(math.pi / 2 * (150 + 2.5 * 3.5), rel=0.01)
    # SUMO gives every lane of the edge the same (scaled) length; we use shape arc length
    sumo_len = net.net.getLane("C1_0").getLength()
    assert abs(sumo_len - arc) > 4.0
    assert net.sumo_lane_pos("C1", 0, arc) == pytest.approx(sumo_len)
    s, lat, seg = r.project(r.point(200.0) + 0.7 * np.array([-math.sin(r.heading(r.project(r.point(200.0))[2])),
                                                             math.cos(r.heading(r.project(r.point(200.0))[2]))]))
    assert s == pytest.approx(200.0, abs=0.05) and lat == pytest.approx(0.7, abs=0.01)


def test_route_that_does_not_connect():
    with pytest.raises(SimError, match="route does not connect"):
        load_network(JUNCTION).route(["W2J", "J2W"], 0)  # no U-turns


def test_unknown_edge():
    with pytest.raises(SimError, match="no edge 'nope'"):
        load_network(JUNCTION).route(["W2J", "nope"], 0)


@pytest.mark.parametrize("net,edges", [("curved", ["C0", "C1", "C2"]), ("junction", ["W2J", "J2N"]),
                                       ("junction", ["S2J", "J2E"]), ("straight", ["S0", "S1"])])
def test_polylines_never_turn_back_and_lanes_lie_inside_the_road(net, edges):
    n = load_network(NETWORK_DIR / f"{net}.net.xml")
    for lane in range(3):
        r = n.route(edges, lane)
        for poly in (r.center, r.left, r.right):
            d = np.diff(poly, axis=0)
            assert ((d[1:] * d[:-1]).sum(1) > 0).all()  # no backward spikes where lane shapes meet
        s = np.arange(0.0, r.length, 0.5)
        pts = np.array([r.point(x) for x in s])
        # every centerline point is inside the road by at least half a lane (1.75 m - a little)
        assert max(float(r.outside(p[None], x)[0]) for p, x in zip(pts, s)) < -1.5


TURN_ROUTES = [(["W2J", "J2N"], 3), (["W2J", "J2N"], 0), (["W2J", "J2S"], 0), (["W2J", "J2S"], 3),
               (["W2J", "J2E"], 3), (["W2J", "J2E"], 0), (["S2J", "J2E"], 0), (["S2J", "J2N"], 0)]


@pytest.fixture(scope="module")
def turns(tmp_path_factory) -> Path:
    """tests/sim/nets/turns.*: a junction with 4/2/1/3/1-lane arms, turning lanes and one-lane turns."""
    return build_test_net("turns", tmp_path_factory.mktemp("turns"))


@pytest.mark.parametrize("edges,lane", TURN_ROUTES)
def test_boundaries_follow_the_centerline_through_turning_lanes(turns, edges, lane):
    """Regression: where the two edges' lane counts differ (4 lanes into a 1-lane turn), the boundaries
    used to jump across the road at the stop line (the outer lane edge of the incoming road, then of
    the outermost connection), putting a boundary on the wrong side of an ego on its lane."""
    r = load_network(turns).route(edges, lane)
    s = np.arange(0.0, r.length, 0.5)
    c = sample(r.center, r.center_s, s)
    sl, sr = r.boundary_s_many(s)
    seg = np.minimum(np.searchsorted(r.center_s, s, side="right") - 1, len(r.center) - 2)
    t = r.center[seg + 1] - r.center[seg]
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    for b, bs, sb, sign in ((r.left, r.left_s, sl, 1.0), (r.right, r.right_s, sr, -1.0)):
        rel = sample(b, bs, np.clip(sb, 0.0, bs[-1])) - c
        side = sign * (t[:, 0] * rel[:, 1] - t[:, 1] * rel[:, 0])
        dist = np.linalg.norm(rel, axis=1)
        assert (side > 0.9 * dist).all(), "boundary point beside the centerline is not to its side"
        # plausible widths: at least the followed lane's half-width, at most the widest road (4 x 3.2 m)
        assert dist.min() > 1.5 and dist.max() < 4 * 3.2 + 0.5
        assert np.all(np.diff(sb) >= -1e-9)  # the correspondence runs forward
        d = np.diff(b, axis=0)
        assert ((d[1:] * d[:-1]).sum(1) > 0).all()  # never folds back
    # an ego on its lane (or a metre beside the centerline) is on the road
    nrm = np.stack((-t[:, 1], t[:, 0]), 1)
    for lat in (-1.0, 0.0, 1.0):
        out = np.array([r.outside((p + lat * n)[None], x)[0] for p, n, x in zip(c, nrm, s)])
        assert out.max() < -0.5


def test_projection_never_picks_an_extension_line_over_the_polyline():
    """A road that starts westwards and turns back east 10 m further north (as a lane of a loop
    track can): a point 4 m north of the start line's eastward continuation is 6 m from the
    road. Its foot is on the road (s ~ 60 m), not on the extended first segment (s < 0).
    Found in a spreewaldring episode, where the ego started 'at s = -63 m'."""
    import numpy as np

    from sim.network import project_many

    a = np.linspace(-np.pi / 2, np.pi / 2, 30)
    turn = np.stack((-2.0 - 5.0 * np.cos(a), 5.0 + 5.0 * np.sin(a)), -1)     # (-2, 0) round to (-2, 10)
    east = np.stack((np.linspace(0.0, 100.0, 51), np.full(51, 10.0)), -1)
    poly = np.concatenate((np.array([[0.0, 0.0]]), turn, east))
    cum = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))))
    s, off, _ = project_many(poly, cum, np.array([[50.0, 4.0]]))
    assert s[0] == pytest.approx(cum[31] + 50.0, abs=0.1) and off[0] == pytest.approx(-6.0, abs=1e-6)
    # a point just before the start, on the start's own line, still projects onto the extension
    s, off, seg = project_many(poly, cum, np.array([[1.0, 0.5]]))
    assert s[0] == pytest.approx(-1.0) and seg[0] == 0 and off[0] == pytest.approx(-0.5)


def test_the_compiled_projection_and_sampling_match_a_brute_force_reference():
    """The projection and sampling kernels (numba) against plain numpy written for clarity: every
    segment's clamped foot, the nearest one's extended at the polyline's ends; ``np.interp`` per
    coordinate inside the polyline and the end segments' lines beyond it."""
    from sim.network import project, project_many

    def brute(poly, cum, p, lo, hi):
        hi = min(hi, len(poly) - 1)
        lo = max(min(lo, hi - 1), 0)
        a, ab = poly[lo:hi], poly[lo + 1:hi + 1] - poly[lo:hi]
        t = ((p - a) * ab).sum(1) / (ab * ab).sum(1)
        d = np.linalg.norm(p - a - np.clip(t, 0.0, 1.0)[:, None] * ab, axis=1)
        j = int(np.argmin(d))
        tj = np.clip(t[j], -np.inf if lo + j == 0 else 0.0, np.inf if lo + j == len(poly) - 2 else 1.0)
        r = p - a[j] - tj * ab[j]
        side = np.sign(ab[j, 0] * (p - a[j])[1] - ab[j, 1] * (p - a[j])[0])
        return cum[lo + j] + tj * (cum[lo + j + 1] - cum[lo + j]), side * np.linalg.norm(r), lo + j

    rng = np.random.default_rng(0)
    r = load_network(JUNCTION).route(["W2J", "J2N"], 1)
    n = len(r.center)
    pts = sample(r.center, r.center_s, rng.uniform(-20.0, r.length + 20.0, 300)) + rng.normal(0.0, 5.0, (300, 2))
    pts = np.concatenate((pts, r.center))  # exactly on the vertices too
    for lo, hi in ((0, n - 1), (2, 6), (n - 3, n + 4), (n + 5, n + 9)):
        s, off, seg = project_many(r.center, r.center_s, pts, lo, hi)
        ref = np.array([brute(r.center, r.center_s, p, lo, hi) for p in pts])
        assert np.allclose(s, ref[:, 0], atol=1e-9) and np.allclose(off, ref[:, 1], atol=1e-9)
        assert np.array_equal(seg, ref[:, 2])
        one = np.array([project(r.center, r.center_s, p, lo, hi) for p in pts[:20]])
        assert np.array_equal(one[:, 0], s[:20]) and np.array_equal(one[:, 2], seg[:20])
    for poly, cum in ((r.center, r.center_s), (r.left, r.left_s), (r.right, r.right_s)):
        q = rng.uniform(0.0, cum[-1], 200)
        ref = np.stack((np.interp(q, cum, poly[:, 0]), np.interp(q, cum, poly[:, 1])), -1)
        assert np.allclose(sample(poly, cum, q), ref, atol=1e-9)
        u0 = (poly[1] - poly[0]) / (cum[1] - cum[0])  # beyond the ends: along the end segments
        u1 = (poly[-1] - poly[-2]) / (cum[-1] - cum[-2])
        assert np.allclose(sample(poly, cum, np.array([-3.0]))[0], poly[0] - 3.0 * u0, atol=1e-9)
        assert np.allclose(sample(poly, cum, np.array([cum[-1] + 4.0]))[0], poly[-1] + 4.0 * u1, atol=1e-9)
    for seg in range(n - 1):  # the table equals the direction of each segment computed on its own
        d = r.center[[seg + 1]] - r.center[[seg]]
        assert r.headings(np.array([seg]))[0] == np.arctan2(d[:, 1], d[:, 0])[0]
