"""Tier 2: synthetic scenes are valid, cover the stated ranges, and reproduce by seed."""

import dataclasses
import math

import pytest
import torch

from planner.config import ConfigError, PlannerConfig, SyntheticConfig
from planner.dynamics import box_center
from planner.geometry import box_corners, signed_offset
from planner import synthetic
from planner.synthetic import MAX_HEADING_DEG, MAX_SPEED, MIN_GAP, generate

CFG, SYN = PlannerConfig(), SyntheticConfig()


def test_reproducible_by_seed():
    a, ia = generate(64, 11, CFG, SYN)
    b, ib = generate(64, 11, CFG, SYN)
    c, _ = generate(64, 12, CFG, SYN)
    assert a.digest() == b.digest() and torch.equal(ia.target_lane, ib.target_lane)
    assert a.digest() != c.digest()


def test_ranges_and_frame():
    s, info = generate(2000, 3, CFG, SYN)
    v0, h0, vd = s.state.unbind(-1)
    assert v0.min() >= 0 and v0.max() <= MAX_SPEED and vd.min() >= 0 and vd.max() <= MAX_SPEED
    assert h0.abs().max() <= math.radians(MAX_HEADING_DEG) + 1e-6 and h0.abs().max() > math.radians(60)
    assert set(info.lanes.unique().tolist()) == {1, 2, 3, 4}
    assert (info.target_lane != info.current_lane).any() and (info.target_lane < info.lanes).all()
    # ego frame: the centerline's tangent at its point nearest the ego is +x
    d = s.centerline[:, 2] - s.centerline[:, 0]
    assert (torch.atan2(d[:, 1], d[:, 0]).abs() < 0.05).all()
    # the ego stands between the boundaries
    assert (s.left[:, 1, 1] > 0).all() and (s.right[:, 1, 1] < 0).all()
    # stop rows force vd = 0; objects exist and some scenes have none
    assert (vd[info.stop_row] == 0).all() and info.stop_row.any()
    n_obj = s.object_mask.sum(1)
    assert (n_obj == 0).any() and (n_obj == s.k_objects).any()
    # invalid slots are (0, 0)
    assert (s.objects[~s.object_mask] == 0).all()
    assert torch.isfinite(s.centerline).all()


def test_scene_at_the_start_pose_is_the_start_scene_and_at_a_planned_pose_moves_the_ego():
    from planner.dynamics import initial_state
    from planner.synthetic import generate_world, scene_at

    scene, _, world = generate_world(64, 5, CFG, SYN)
    again = scene_at(world, initial_state(scene.state[:, 0], scene.state[:, 1]), CFG)
    # equal up to the 1 m sampling of the generator's lines: ~1e-3 rad of frame heading, 0.15 m at 95 m
    for name in ("centerline", "left", "right"):
        assert torch.allclose(getattr(again, name), getattr(scene, name), atol=0.15), name
    assert torch.allclose(again.state, scene.state, atol=5e-3)
    assert torch.equal(again.object_mask, scene.object_mask)
    # at the pose a plan reaches after a few steps: the ego's speed is that pose's
    from planner.dynamics import rollout

    u = torch.rand(64, CFG.dynamics.horizon, 2) * 2 - 1
    steps = torch.randint(1, 8, (64,))
    traj = rollout(initial_state(scene.state[:, 0], scene.state[:, 1]), u, CFG.dynamics, CFG.vehicle)
    pose = traj[torch.arange(64), steps - 1]
    moved = scene_at(world, pose, CFG)
    assert torch.allclose(moved.state[:, 0], pose[:, 3]) and torch.isfinite(moved.centerline).all()
    # on a straight road, 10 m further along it: the same road ahead, every object 10 m nearer
    straight = (scene.centerline[:, :, 1] - scene.centerline[:, :1, 1]).abs().amax(1) < 1e-4
    assert straight.any()
    ahead = torch.tensor([[10.0, 0.0, 0.0, 5.0]]).expand(64, 4)
    there = scene_at(world, ahead, CFG)
    for b in straight.nonzero()[:, 0].tolist():
        assert torch.allclose(there.centerline[b], scene.centerline[b], atol=1e-3)
        # (against every object of the world: 10 m on, other points are among the k nearest)
        old = world.objects[b, world.valid[b]] - torch.tensor([10.0, 0.0])
        for p in there.objects[b, there.object_mask[b]]:
            assert float((old - p).norm(dim=-1).min()) < 1e-2


def test_distractors_stand_behind_the_ego_far_ahead_or_off_the_road():
    """With only distractors, every object point is behind the ego (down to DISTRACTOR_BEHIND), 70 m to
    DISTRACTOR_FAR ahead in its lane, where the closed loop's object range first shows vehicles, or outside
    the road boundaries; straight roads, so that an in-lane point's x is its distance along the road."""
    from planner import geometry
    from planner.synthetic import DISTRACTOR_BEHIND, DISTRACTOR_FAR

    syn = SyntheticConfig(p_objects=0.0, p_stop_row=0.0, p_distractors=1.0, max_curvature=0.0)
    s, info = generate(500, 4, CFG, syn)
    assert s.object_mask.any(1).float().mean() > 0.9
    assert not info.blocked_ahead.any()
    pts = s.objects[s.object_mask]
    rows = s.object_mask.nonzero()[:, 0]
    left = geometry.signed_offset(pts[:, None], s.left[rows])[:, 0]     # > 0: left of the left boundary
    right = geometry.signed_offset(pts[:, None], s.right[rows])[:, 0]   # < 0: right of the right boundary
    half = 1.5 + 1e-3  # a point stands up to 1.5 m from its car's centre (VEHICLE_LENGTH / 2 - 1)
    behind = pts[:, 0] < -6.0 + half
    far = pts[:, 0] > 70.0 - half
    off_road = (left > 1.0) | (right < -1.0)
    assert (behind | far | off_road).all()
    assert behind.any() and far.any() and off_road.any()
    in_lane = pts[~off_road, 0]
    assert -DISTRACTOR_BEHIND - half <= in_lane.min() < -DISTRACTOR_BEHIND + 10.0
    assert DISTRACTOR_FAR - 10.0 < in_lane.max() <= DISTRACTOR_FAR + half
    # half of the in-lane ones stand far ahead
    assert 0.35 < far[~off_road].float().mean() < 0.65


def test_turns_are_junction_like_and_never_fold(monkeypatch):
    """p_turn = 1: every road turns 30..120 deg within the scene; the boundaries never cross the
    centerline (the inner boundary keeps a positive radius); p_turn = 0 leaves earlier scenes as they were."""
    from planner import geometry
    from planner.synthetic import generate_world

    syn = SyntheticConfig(p_turn=1.0, p_objects=0.0, p_stop_row=0.0)
    s, info, w = generate_world(400, 8, CFG, syn)
    d = w.center.diff(dim=1)
    heading = torch.atan2(d[..., 1], d[..., 0])
    turned = geometry.wrap_angle(heading[:, -1] - heading[:, 0]).abs()
    assert (turned > math.radians(29)).all() and (turned < math.radians(121)).all()
    mids = geometry.segment_midpoints(w.center)
    assert (geometry.signed_offset(mids, w.left) < -0.5).all()
    assert (geometry.signed_offset(mids, w.right) > 0.5).all()
    assert all(torch.isfinite(t).all() for t in (s.centerline, s.left, s.right))
    # the option draws nothing while off: the default stream is unchanged, whatever the turns' shape
    a, _ = generate(64, 11, CFG, SyntheticConfig())
    monkeypatch.setattr(synthetic, "TURN_MAX_DEG", 90.0)
    b, _ = generate(64, 11, CFG, SyntheticConfig(p_turn=0.0))
    assert a.digest() == b.digest()


def test_vehicles_ahead_keep_the_minimum_gap():
    """Every vehicle point ahead stands at least v0 * 1 s + MIN_GAP - 1.5 m (its rear point) ahead of the
    rear axle on a straight road; the closest ones come near that bound."""
    syn = SyntheticConfig(p_stop_row=0.0, p_objects=1.0, max_curvature=0.0)
    s, _ = generate(800, 9, CFG, syn)
    rows = s.object_mask.nonzero()[:, 0]
    x = s.objects[s.object_mask][:, 0]
    bound = s.state[rows, 0] + MIN_GAP - 1.5
    assert (x >= bound - 1e-3).all() and ((x - bound) < 0.5).any()


def test_clear_target_scenes_keep_every_vehicle_out_of_the_target_lane():
    """p_clear_target = 1 on straight roads: in multi-lane scenes every vehicle point stands outside the
    target lane (lateral distance to its centerline > half its width); single-lane scenes keep their
    vehicles; off, a good share of multi-lane scenes has points inside the target lane."""
    base = dict(p_stop_row=0.0, p_objects=1.0, max_curvature=0.0)

    def inside_target(syn):
        s, info = generate(600, 12, CFG, syn)
        rows = s.object_mask.nonzero()[:, 0]
        # straight roads: the ego frame's x runs along the road, so y differences are lateral offsets
        lateral = (s.objects[s.object_mask][:, 1] - s.centerline[rows, 0, 1]).abs()
        inside = torch.zeros(len(info.lanes), dtype=torch.bool)
        inside[rows[lateral < info.lane_width[rows] / 2]] = True
        return s, info, inside

    s, info, inside = inside_target(SyntheticConfig(**base, p_clear_target=1.0))
    multi = info.lanes > 1
    assert s.object_mask[multi].any(1).all() and not inside[multi].any()
    assert inside[~multi].float().mean() > 0.5
    _, info0, inside0 = inside_target(SyntheticConfig(**base))
    assert inside0[info0.lanes > 1].float().mean() > 0.5


def test_close_scenes_start_slow_just_behind_a_vehicle_in_the_ego_lane():
    """p_close = 1 on straight roads: every scene starts at <= 3 m/s within 20 deg of the road, and the
    rear of its nearest vehicle ahead (1 m behind the vehicle's rear point) stands 0.3-6 m plus the
    stopping distance v0^2 / (2 a_max) ahead of the front bumper (vehicles drawn as usual stand >= v0 + 8
    - 1.5 m ahead of the rear axle, so the nearest one is the close one or no nearer)."""
    syn = SyntheticConfig(p_close=1.0, max_curvature=0.0, p_stop_row=0.0)
    s, _ = generate(500, 21, CFG, syn)
    v0, h0 = s.state[:, 0], s.state[:, 1]
    assert (v0 >= 0).all() and (v0 <= 3.0).all() and (h0.abs() <= math.radians(20) + 1e-6).all()
    # straight roads: the frame's x runs along the road, the ego's rear axle at the origin; its lane's
    # vehicle stands within 1.6 m (the ego's offset in its lane) + 1.2 m (the vehicle's) to the side
    pts = s.objects
    ahead = s.object_mask & (pts[..., 0] > 0) & (pts[..., 1].abs() < 3.0)
    near = torch.where(ahead, pts[..., 0], torch.full_like(pts[..., 0], float("inf"))).amin(1)
    gap = near - 1.0 - CFG.vehicle.front_offset - v0 * v0 / (2 * CFG.dynamics.max_accel)
    assert torch.isfinite(near).all() and (gap >= 0.3 - 1e-4).all() and (gap <= 6.0 + 1e-4).all()
    assert (gap < 0.5).any() and (gap > 5.5).any()
    with pytest.raises(ConfigError, match="p_close"):
        SyntheticConfig(p_close=1.5).validate()


def test_blocked_lane_scenes_start_slow_on_the_target_lane_behind_a_stopped_vehicle():
    """p_block = 1 on straight multi-lane roads: every scene starts at <= 4 m/s within 20 deg of the
    road with vd >= 5 m/s, on the target lane (the centerline within the ego's 0.4-lane offset), and
    the nearest vehicle on the target centerline stands 8-30 m ahead of the front bumper (its rear
    point 1 m inside its rear); its lane's other vehicles queue beyond it."""
    syn = SyntheticConfig(p_block=1.0, lanes_min=2, max_curvature=0.0, p_turn=0.0, p_stop_row=0.0)
    s, _ = generate(400, 29, CFG, syn)
    v0, h0, vd = s.state.unbind(-1)
    assert (v0 >= 0).all() and (v0 <= 4.0).all() and (h0.abs() <= math.radians(20) + 1e-6).all()
    assert (vd >= 5.0).all()
    cl_y = s.centerline[:, :, 1].mean(1)           # straight roads: the centerline's offset from the ego
    assert (cl_y.abs() <= 0.4 * 4.0 + 1e-4).all()
    pts = s.objects
    lat = pts[..., 1] - cl_y[:, None]
    # a vehicle straddling a lane line stands >= 1.4 m off the centerline; the blocking one wobbles
    # about it (10 % of the lane width, so beyond 1.3 m in a few scenes, where a farther one is found)
    on = s.object_mask & (lat.abs() < 1.3) & (pts[..., 0] > 0)
    near = torch.where(on, pts[..., 0], torch.full_like(pts[..., 0], float("inf"))).amin(1)
    found = torch.isfinite(near)
    assert found.float().mean() > 0.95
    gap = near[found] - 1.0 - CFG.vehicle.front_offset
    assert (gap >= 8.0 - 1e-4).all() and (gap <= 30.0 + 1e-4).float().mean() > 0.95
    assert (gap < 10).any() and (gap > 28).any()
    # a one-lane road cannot be passed on: never a blocked-lane scene
    one, _ = generate(50, 29, CFG, dataclasses.replace(syn, lanes_max=1, lanes_min=1))
    assert one.state[:, 0].max() > 4.0
    with pytest.raises(ConfigError, match="p_block"):
        SyntheticConfig(p_block=1.5).validate()


def test_edge_scenes_start_slow_turned_towards_the_edge_they_stand_near():
    """p_edge = 1 on straight roads: every scene starts at <= 3 m/s turned 45-90 deg towards one road
    edge, the nearest corner of the ego box 0.2-1.5 m inside that edge (the far one untouched), in
    the outer lane on that side."""
    syn = SyntheticConfig(p_edge=1.0, max_curvature=0.0, p_turn=0.0)
    s, info = generate(400, 23, CFG, syn)
    v0, h0 = s.state[:, 0], s.state[:, 1]
    assert (v0 >= 0).all() and (v0 <= 3.0).all()
    assert (h0.abs() >= math.radians(45) - 1e-6).all() and (h0.abs() <= math.radians(90) + 1e-6).all()
    # the scene frame keeps the road's axes (the ego's rear axle at the origin, heading h0 in it)
    states = torch.stack((torch.zeros_like(v0), torch.zeros_like(v0), h0, v0), -1)
    corners = box_corners(box_center(states, CFG.vehicle), h0, CFG.vehicle.length, CFG.vehicle.width)
    left_in = (-signed_offset(corners, s.left)).amin(1)  # the road lies right of the left edge
    right_in = signed_offset(corners, s.right).amin(1)
    facing = torch.where(h0 > 0, left_in, right_in)
    far = torch.where(h0 > 0, right_in, left_in)
    assert (facing >= 0.2 - 1e-3).all() and (facing <= 1.5 + 1e-3).all()
    assert (facing < 0.3).any() and (facing > 1.4).any()
    assert (h0 > 0).any() and (h0 < 0).any()
    outer = torch.where(h0 > 0, info.lanes - 1, torch.zeros_like(info.lanes))
    assert (info.current_lane == outer).all()
    assert (far > 0).float().mean() > 0.5  # narrow roads cannot hold a car turned across them
    with pytest.raises(ConfigError, match="p_edge"):
        SyntheticConfig(p_edge=-0.1).validate()
