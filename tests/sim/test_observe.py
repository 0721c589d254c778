"""Which frozen vehicles the observation shows: those an ego still on the road could touch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.config import SceneConfig
from planner.scene import BACK
from sim.network import Piece, RouteGeometry, arclength, load_network, sample
from sim.errors import SimError
from sim.observe import (BLOCKED_BUFFER, OFFROAD_TOL, ObserveConfig, Observer, blocked_speed, blocking_s,
                         vehicle_points)
from sim.scenario import NETWORK_DIR


def test_vehicles_beside_the_road_are_observed_only_within_reach():
    # junction network: the W2J road's right boundary is the line y = -7 west of x = -12
    route = load_network(NETWORK_DIR / "junction.net.xml").route(["W2J", "J2E"], 0)
    outside = np.array([0.5, 0.9 + OFFROAD_TOL - 0.01, 0.9 + OFFROAD_TOL + 0.01, 1.5, 2.5])
    pts = np.stack((np.full(len(outside), -50.0), -7.0 - outside), -1)
    seen = Observer(route, SceneConfig(), pts).points
    assert np.array_equal(seen, pts[:2])  # a 1.8 m-wide car's near side 0.3 m outside: the limit
    # a 2.5 m-wide truck reaches 0.35 m further towards the road
    wide = Observer(route, SceneConfig(), pts, np.array([0.9, 0.9, 1.25, 1.25, 1.25])).points
    assert np.array_equal(wide, pts[:4])


# ---- the blocked-road speed cap ---------------------------------------------------------------
# the straight network: three 3.5 m lanes (S0, S1); route on the middle lane, road from -5.25 to 5.25 m
NET = load_network(NETWORK_DIR / "straight.net.xml")
ROUTE = NET.route(["S0", "S1"], 1)


def cars(*where):  # (lane, pos [m] of the centre, lateral [m]) -> the cars' axis points, world (1, 3n, 2)
    centres = np.array([NET.lane_point("S0", w[0], w[1], w[2] if len(w) > 2 else 0.0)[0] for w in where])
    return vehicle_points(centres, np.zeros(len(centres)), np.full(len(centres), 5.0))[None]


def blocks(*where) -> np.ndarray:
    return np.isfinite(blocking_s(ROUTE, cars(*where), None, 0.9, 1.8)[0])


def test_a_vehicle_blocks_only_when_no_gap_for_the_ego_is_left_beside_it():
    assert not blocks((1, 60.0)).any()                       # one car: two free lanes
    assert not blocks((0, 60.0), (2, 60.0)).any()            # the middle lane is free
    assert blocks((0, 60.0), (1, 60.0), (2, 60.0)).all()     # a wall of three
    assert not blocks((0, 60.0), (1, 60.0), (2, 72.0)).any()  # not level: pass the first pair on the left
    # two cars, axes at +-2.05 m, leave three gaps of 2.3 m (< 1.8 m + 2 x 0.3 m); 0.2 m further right,
    # the left one leaves 2.5 m on its left
    assert blocks((1, 60.0, 2.05), (0, 60.0, 3.5 - 2.05)).all()
    assert not blocks((1, 60.0, 1.85), (0, 60.0, 3.5 - 2.05)).any()
    # a car whose axis lies beyond the boundary never blocks (and is not a wall for the ones on the road)
    assert not blocks((0, 60.0), (1, 60.0), (2, 60.0, 2.2)).any()


def test_the_cap_stops_the_ego_short_of_the_first_blocking_point_ahead():
    block_s = np.array([[40.0, 41.5, 43.0, np.inf]])
    s = np.array([10.0])
    expect = math.sqrt(2 * 2.0 * (40.0 - 10.0 - 3.6 - BLOCKED_BUFFER))
    assert math.isclose(blocked_speed(block_s, s, 2.0, 3.6)[0], expect)
    assert blocked_speed(block_s, np.array([36.0]), 2.0, 3.6)[0] == 0.0  # within the buffer: stand
    assert blocked_speed(block_s, np.array([50.0]), 2.0, 3.6)[0] == math.inf  # all behind the rear axle
    assert blocked_speed(np.full((1, 0), np.inf), s, 2.0, 3.6)[0] == math.inf


def test_the_cap_reaches_the_scene_and_can_be_turned_off():
    pts = cars((0, 60.0), (1, 60.0), (2, 60.0))[0]
    (x, y), yaw = NET.lane_point("S0", 1, 20.0)
    on = Observer(ROUTE, SceneConfig(), pts).observe(x, y, yaw, 5.0, 15.0)
    off = Observer(ROUTE, SceneConfig(), pts, rules=ObserveConfig(blocked_decel=0.0)).observe(x, y, yaw, 5.0, 15.0)
    assert float(off.scene.state[0, 2]) == 15.0
    assert ObserveConfig().blocked_decel == 2.0
    expect = math.sqrt(2 * 2.0 * (60.0 - 1.5 - 20.0 - 3.6 - BLOCKED_BUFFER))  # 11.4 m/s < vd
    assert math.isclose(float(on.scene.state[0, 2]), expect, rel_tol=1e-3)
    # two of the three lanes blocked: the ego can pass, vd stays
    two = Observer(ROUTE, SceneConfig(), pts[:6]).observe(x, y, yaw, 5.0, 15.0)
    assert float(two.scene.state[0, 2]) == 15.0
    # the scene generator's batched path (cap computed from the scene's own points) gives the same vd
    s, _, seg = ROUTE.project(np.array((x, y)))
    arrays, _, _ = Observer(ROUTE, SceneConfig()).build(np.array([[x, y]]), np.array([yaw]), np.array([5.0]),
                                                        np.array([15.0]), np.array([s]), np.array([seg]),
                                                        pts[None], None, np.array([False]))
    assert arrays[0][0, 2] == on.scene.state[0, 2].item()


# ---- centerline smoothing ---------------------------------------------------------------------
CURVED_ROUTE = ["C0", "C1"]


def _jog_route(jog: float = 1.6) -> RouteGeometry:
    """A straight 3.5 m lane along +x whose centerline steps ``jog`` m right between x = 100 and 103."""
    x = np.array([0.0, 100.0, 103.0, 300.0])
    center = np.stack((x, np.array([0.0, 0.0, -jog, -jog])), -1)
    s = arclength(center)
    grid = s.copy()
    widths = np.full((len(s), 2), 1.75)
    left, right = center + [0.0, 1.75], center - [0.0, 1.75]
    return RouteGeometry(edges=("E",), target_lane=0, center=center, left=left, right=right,
                         pieces=[Piece("E_0", "E", 0, 0.0, float(s[-1]))], stop_lines=[], edge_s={"E": 0.0},
                         grid=grid, widths=widths, beside=np.stack((arclength(left), arclength(right)), 1))


def _scene_at(route: RouteGeometry, h: float, xy, yaw: float):
    obs = Observer(route, SceneConfig(), rules=ObserveConfig(center_smoothing=h))
    return obs.observe(xy[0], xy[1], yaw, 10.0, 10.0)


def test_smoothing_leaves_a_straight_road_unchanged():
    a = _scene_at(ROUTE, 0.0, (50.0, -0.3), 0.05).scene
    b = _scene_at(ROUTE, 5.0, (50.0, -0.3), 0.05).scene
    for name in ("state", "centerline", "left", "right"):
        assert np.allclose(getattr(a, name).numpy(), getattr(b, name).numpy(), atol=1e-4), name


def test_smoothed_centerline_is_the_three_tap_mean_in_the_chord_frame():
    route = load_network(NETWORK_DIR / "curved.net.xml").route(CURVED_ROUTE, 0)
    cfg = SceneConfig()
    p = sample(route.center, route.center_s, np.array([40.0]))[0]
    o = Observer(route, cfg, rules=ObserveConfig(center_smoothing=4.0)).observe(p[0], p[1], 0.3, 8.0, 8.0)
    h, s = 4.0, o.s
    ends = sample(route.center, route.center_s, np.array([s - h, s + h]))
    assert math.isclose(o.frame_yaw, math.atan2(*(ends[1] - ends[0])[::-1]), abs_tol=1e-9)
    at = s - BACK + cfg.spacing * np.arange(cfg.n_points)
    mean = sum(sample(route.center, route.center_s, at + d) for d in (-h, 0.0, h)) / 3.0
    c, sn = math.cos(o.frame_yaw), math.sin(o.frame_yaw)
    local = (mean - o.origin) @ np.array(((c, -sn), (sn, c)))
    assert np.allclose(o.scene.centerline[0].numpy(), local, atol=1e-4)


def test_smoothing_turns_a_lane_jog_into_a_gentle_shift():
    route = _jog_route()
    for x in (99.0, 101.0, 102.5):  # driving straight along the old lane through the jog
        raw = _scene_at(route, 0.0, (x, 0.0), 0.0)
        smooth = _scene_at(route, 5.0, (x, 0.0), 0.0)
        # unsmoothed, the frame turns with the 28 deg jog segment the ego is on: h0 jumps
        if 100.0 < x < 103.0:
            assert abs(float(raw.scene.state[0, 1])) > math.radians(25)
        assert abs(float(smooth.scene.state[0, 1])) < math.atan(1.6 / 9.5)  # the chord over 10 m of arc
        cl = smooth.scene.centerline[0].numpy().astype(float)
        slope = np.abs(np.diff(cl[:, 1]) / np.diff(cl[:, 0]))
        assert slope.max() < 1.6 / 8.0


def test_objects_are_the_k_nearest_valid_points_nearest_first_in_the_ego_frame():
    """The compiled observation against plain numpy: every valid point rotated into the ego frame,
    sorted by distance, the first ``k`` kept with their mask; invalid points never shown; the
    batched build and the one-pose observe give the same arrays."""
    rng = np.random.default_rng(3)
    cfg = SceneConfig()
    pts = np.stack((rng.uniform(0.0, 150.0, 40), rng.uniform(-5.0, 5.0, 40)), -1)
    obs = Observer(ROUTE, cfg, pts)
    pts = obs.points  # those an ego on the road could reach
    x, y, yaw = 30.0, 0.4, 0.1
    o = obs.observe(x, y, yaw, 6.0, 12.0)
    c, s = math.cos(o.frame_yaw), math.sin(o.frame_yaw)
    local = (pts - o.origin) @ np.array(((c, -s), (s, c)))
    order = np.argsort(np.hypot(local[:, 0], local[:, 1]), kind="stable")[:cfg.k_objects]
    assert np.allclose(o.scene.objects[0].numpy(), local[order], atol=1e-4)
    assert bool(o.scene.object_mask.all())
    assert math.isclose(o.h0, (yaw - o.frame_yaw + math.pi) % (2 * math.pi) - math.pi, abs_tol=1e-6)
    assert math.isclose(o.vd, float(o.scene.state[0, 2]))

    # batched, with a validity mask: only the valid points, padded with zeros and mask False
    valid = np.zeros((2, len(pts)), dtype=bool)
    valid[0, order[:3]] = True
    seg = np.array([o.seg, o.seg])
    arrays, fy, finite = obs.build(np.array([[x, y], [x, y]]), np.full(2, yaw), np.full(2, 6.0), np.full(2, 12.0),
                                   np.full(2, o.s), seg, np.repeat(pts[None], 2, 0), valid, np.array([False, True]))
    state, objects, mask = arrays[0], arrays[4], arrays[5]
    assert finite.all() and np.allclose(fy, o.frame_yaw)
    assert np.allclose(objects[0, :3], local[order[:3]], atol=1e-4) and mask[0].tolist() == [True] * 3 + [False] * (cfg.k_objects - 3)
    assert not mask[1].any() and not objects[1].any()
    assert state[0, 2] == np.float32(12.0) and state[1, 2] == 0.0  # a red-light row sets vd = 0
    for got, want in zip(arrays[1:4], (o.scene.centerline, o.scene.left, o.scene.right)):
        assert np.array_equal(got[0], want[0].numpy())


def test_the_rules_are_checked_against_the_scene():
    """ObserveConfig: the smoothing within one point spacing (at most scene.spacing), no negative
    deceleration; its defaults, the closed loop's, are within both."""
    assert ObserveConfig() == ObserveConfig(center_smoothing=5.0, blocked_decel=2.0)
    for bad in (ObserveConfig(center_smoothing=-1.0), ObserveConfig(center_smoothing=SceneConfig().spacing + 0.1),
                ObserveConfig(center_smoothing=float("nan")), ObserveConfig(blocked_decel=-1.0),
                ObserveConfig(blocked_decel=float("nan"))):
        with pytest.raises(SimError, match="observe"):
            Observer(ROUTE, SceneConfig(), rules=bad)
