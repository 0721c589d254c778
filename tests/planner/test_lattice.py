"""The lattice baseline on small hand-made scenes (two 3.5 m lanes along +x)."""

import math

import pytest
import torch

from planner import geometry
from planner.config import ConfigError, PlannerConfig, SyntheticConfig, preset
from planner.cost import evaluate
from planner.dynamics import box_center, initial_state, rollout, step
from planner.lattice import LatticeConfig, LatticePlanner
from planner.scene import Scene
from planner.synthetic import generate

CFG = preset("default").planner
LC = LatticeConfig()
LANE = 3.5
VEHICLE = [[28.5, 0.0], [30.0, 0.0], [31.5, 0.0]]              # a parked car in the ego lane, 30 m ahead
ROW = [[30.0, y] for y in (-1.25, 0.25, 1.75, 3.25, 4.75)]     # points across both lanes
HIT = LC.object_radius + LC.margin                             # hard-collision distance box -> point


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Batch-1 plans run single-threaded in the loop; two threads on a busy 2-core machine wait on each other."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def world(objects=(), v0=8.0, vd=8.0, h0=0.0, x=0.0, y=0.0, target_y=0.0, lanes=2) -> Scene:
    """Ego at world (x, y) with heading h0 on a straight road along +x (lanes 3.5 m wide,
    centred at y = 0, 3.5, ...); the target centerline at ``target_y``; into the ego frame."""
    o = torch.tensor([x, y])

    def rel(pts):
        return (torch.tensor(pts, dtype=torch.float32).reshape(-1, 2) - o).tolist()

    return Scene.from_polylines([v0, h0, vd], rel([[-50, target_y], [400, target_y]]),
                                rel([[-50, (lanes - 0.5) * LANE], [400, (lanes - 0.5) * LANE]]),
                                rel([[-50, -0.5 * LANE], [400, -0.5 * LANE]]),
                                rel(objects) if len(objects) else (), n=20, spacing=5.0, k=20)


def closed_loop(planner, objects, steps, vd=8.0):
    """Execute the first planned control each step; world states ``(steps + 1, 4)``."""
    dyn = planner.cfg.dynamics
    x = torch.tensor([0.0, 0.0, 0.0, vd])
    out = [x]
    for _ in range(steps):
        sc = world(objects, v0=float(x[3]), vd=vd, h0=float(x[2]), x=float(x[0]), y=float(x[1]))
        x = step(x[None], planner.plan(sc)[:, 0], dyn, planner.cfg.vehicle, dyn.dt)[0]
        out.append(x)
    return torch.stack(out)


def min_clearance(states, objects):
    """Smallest ego-box to object-point distance over ``states (T, 4)`` (world or ego frame)."""
    veh = CFG.vehicle
    d = geometry.point_box_distance(torch.tensor(objects)[None], box_center(states, veh), states[:, 2],
                                    veh.length, veh.width)
    return float(d.min())


def chosen(r, i=0):
    return int(r.best[i])


def test_straight_road_keeps_lane_at_vd():
    planner = LatticePlanner(CFG)
    # start 0.6 m left of the centerline, turned 0.15 rad away from it, below vd
    r = planner.candidates(world(v0=5.0, vd=8.0, h0=0.15, y=0.6))
    b = chosen(r)
    assert r.offset[b] == 0.0 and r.speed[b] == 1.0
    final = r.states[0, b, -1]
    assert abs(float(final[1]) + 0.6) < 0.15        # ego frame: the centerline lies at y = -0.6
    assert abs(float(final[2])) < 0.05 and abs(float(final[3]) - 8.0) < 0.1
    assert not r.collision[0, b] and not r.offroad[0, b]


def test_changes_to_the_target_lane():
    r = LatticePlanner(CFG).candidates(world(target_y=LANE))
    b = chosen(r)
    # the cost may prefer a path 0.5 m short of the centerline that converges without overshoot
    assert abs(float(r.offset[b])) <= 0.5 and r.first_violation[0, b] == CFG.dynamics.horizon
    assert abs(float(r.states[0, b, -1, 1]) - LANE) < 0.5 and abs(float(r.states[0, b, -1, 2])) < 0.05


def test_passes_a_vehicle_blocking_the_ego_lane():
    r = LatticePlanner(CFG).candidates(world(VEHICLE))
    b = chosen(r)
    traj = r.states[0, b]
    assert r.offset[b] > 0 and not r.collision[0, b] and not r.offroad[0, b]
    assert min_clearance(traj, VEHICLE) >= HIT and float(traj[-1, 0]) > 40.0     # drove past it
    lane0 = r.offset == 0
    # with a plain speed controller the offset-0 candidates that keep moving run into it ...
    plain = LatticePlanner(CFG, LatticeConfig(stop_decel=0.0)).candidates(world(VEHICLE))
    moving = lane0 & (plain.speed >= 0.5)
    assert plain.collision[0, moving].all() and plain.first_violation[0, moving].max() < CFG.dynamics.horizon
    assert plain.offset[chosen(plain)] > 0 and not plain.collision[0, chosen(plain)]
    # ... and with the default stop rule they stop short of it instead
    assert not r.collision[0, lane0].any() and (r.states[0, moving, -1, 3] < 0.1).all()
    assert (r.states[0, lane0, :, 0] + CFG.vehicle.front_offset < VEHICLE[0][0] - HIT).all()


def test_single_lane_road_stops_behind_the_vehicle():
    r = LatticePlanner(CFG).candidates(world(VEHICLE, lanes=1))
    b = chosen(r)
    assert r.offroad[0, r.offset.abs() >= 1.75].all()          # every way round leaves the road
    assert not r.collision[0, b] and not r.offroad[0, b] and abs(float(r.offset[b])) <= 1.0
    front = r.states[0, b, :, 0] + CFG.vehicle.front_offset
    assert float(front.max()) < VEHICLE[0][0] - HIT and float(r.states[0, b, -1, 3]) <= 0.25 * 8.0 + 0.05


@pytest.mark.parametrize("scene", [dict(objects=VEHICLE), dict(objects=VEHICLE, h0=0.4, y=-0.5, v0=3.0),
                                   dict(objects=ROW, target_y=LANE, vd=12.0)])
def test_flags_match_the_geometry(scene):
    """Hard collision = box within object_radius + margin of a point; off-road = a box corner
    outside the straight road's edges (y = -1.75, y = 5.25 in the world)."""
    sc = world(**scene)
    r = LatticePlanner(CFG, LatticeConfig(stop_decel=0.0)).candidates(sc)      # some drive into the objects
    veh = CFG.vehicle
    st = r.states[0]                                            # (C, T, 4), ego frame
    d = geometry.point_box_distance(sc.objects[0, sc.object_mask[0]][None, None], box_center(st, veh), st[..., 2],
                                    veh.length, veh.width)
    assert torch.equal(r.collision[0], (d < HIT).flatten(1).any(1))
    corners_y = geometry.box_corners(box_center(st, veh), st[..., 2], veh.length, veh.width)[..., 1]
    corners_y = corners_y + scene.get("y", 0.0)                 # back to the world
    outside = (corners_y > 1.5 * LANE + 1e-3) | (corners_y < -0.5 * LANE - 1e-3)
    inside = (corners_y < 1.5 * LANE - 1e-3) & (corners_y > -0.5 * LANE + 1e-3)
    assert torch.equal(r.offroad[0] & ~outside.flatten(1).any(1), torch.zeros_like(r.offroad[0]))
    assert torch.equal(~r.offroad[0] & ~inside.flatten(1).all(1), torch.zeros_like(r.offroad[0]))
    assert r.offroad[0].any() and (~r.offroad[0]).any() and r.collision[0].any() and (~r.collision[0]).any()


def test_a_start_off_the_road_counts_only_getting_worse():
    # the right rear corner starts 0.35 m past the right edge (y = -1.75), the car turned out
    sc = world(VEHICLE, y=-1.2, h0=-0.1)
    r = LatticePlanner(CFG).candidates(sc)
    b = chosen(r)
    assert not r.offroad[0, b] and not r.collision[0, b]
    assert r.offroad[0, r.offset <= -1.75].all() and (~r.offroad[0]).sum() > 10
    veh = CFG.vehicle
    st = r.states[0, b]
    corners_y = geometry.box_corners(box_center(st, veh), st[:, 2], veh.length, veh.width)[..., 1] - 1.2
    assert float(corners_y[-1].min()) > -0.5 * LANE                 # back on the road at the end


def test_passes_in_closed_loop():
    hist = closed_loop(LatticePlanner(CFG), VEHICLE, 60)
    assert min_clearance(hist, VEHICLE) >= HIT
    assert float(hist[-1, 0]) > 60.0 and abs(float(hist[-1, 1])) < 0.5   # past it and back in lane


def test_blocked_road_stops_before_the_objects():
    close = [[20.0, y] for _, y in ROW]
    r = LatticePlanner(CFG).candidates(world(close))
    b = chosen(r)
    assert not r.collision[0, b] and not r.offroad[0, b]
    assert float(r.states[0, b, -1, 3]) < 0.1 and min_clearance(r.states[0, b], close) >= HIT
    hist = closed_loop(LatticePlanner(CFG), ROW, 50)
    assert float(hist[-1, 3]) < 0.05 and float(hist[-10:, 3].abs().max()) < 0.2
    assert min_clearance(hist, ROW) >= HIT and float(hist[:, 0].max()) < ROW[0][0]


def test_controls_in_range_and_rollout_reproduces_candidates():
    cfg = CFG
    scenes, _ = generate(6, 3, CFG, SyntheticConfig())
    planner = LatticePlanner(cfg)
    r = planner.candidates(scenes)
    b, c, t = scenes.batch, planner.n_candidates, CFG.dynamics.horizon
    assert r.controls.shape == (b, c, t, 2) and r.controls.abs().max() <= 1.0
    x0 = initial_state(scenes.state[:, 0], scenes.state[:, 1])[:, None].expand(b, c, 4)
    again = rollout(x0, r.controls, CFG.dynamics, CFG.vehicle)
    assert torch.allclose(again, r.states, atol=1e-3)
    u = planner.plan(scenes)
    assert torch.equal(u, r.controls[torch.arange(b), r.best])
    # the scores are the training cost of each candidate's trajectory
    each = Scene(**{k: v.repeat_interleave(c, 0) for k, v in scenes.tensors().items()})
    ref = evaluate(each, r.states.reshape(b * c, t, 4), cfg.cost, CFG.vehicle)["total"].reshape(b, c)
    assert torch.allclose(r.cost, ref, rtol=1e-4, atol=1e-2)


def test_choice_rule():
    scenes, _ = generate(8, 11, CFG, SyntheticConfig(p_objects=1.0))
    r = LatticePlanner(CFG).candidates(scenes)
    t = CFG.dynamics.horizon
    for i in range(scenes.batch):
        first, cost = r.first_violation[i], r.cost[i]
        assert ((first < t) == (r.collision[i] | r.offroad[i])).all()
        pool = first == first.max()              # violation-free ones, or else the latest to violate
        assert int(r.best[i]) == int(torch.where(pool, cost, torch.inf).argmin())
    assert (r.first_violation[torch.arange(scenes.batch), r.best] == t).any()


def test_all_candidates_collide_picks_the_latest():
    # a car 2 m ahead of the front bumper at 10 m/s: nothing avoids it, braking delays it most
    front = CFG.vehicle.front_offset
    car = [[front + HIT + 2.0 + d, 0.0] for d in (0.0, 1.5, 3.0)]
    r = LatticePlanner(CFG).candidates(world(car, v0=10.0, vd=10.0))
    b = chosen(r)
    assert r.collision[0].all() and r.first_violation[0, b] == r.first_violation[0].max()
    assert r.first_violation[0].min() < r.first_violation[0, b]  # some candidates hit it sooner


def test_batched_equals_per_scene():
    scenes = [world(), world(VEHICLE, v0=6.0), world(ROW, vd=5.0, h0=-0.1, y=0.4)]
    planner = LatticePlanner(CFG)
    batched = planner.plan(Scene.cat(scenes))
    single = torch.cat([planner.plan(s) for s in scenes])
    assert batched.shape == (3, CFG.dynamics.horizon, 2)
    assert torch.allclose(batched, single, atol=1e-5)
    assert not torch.allclose(batched[0], batched[1], atol=1e-2)     # the scenes do differ


def test_candidate_set_and_config_checks():
    planner = LatticePlanner(CFG)
    n_return = len(LC.return_speeds) * (len(LC.offsets) - 1)
    assert planner.n_candidates == (len(LC.speeds) + 1) * len(LC.offsets) + n_return
    assert int(planner.candidates(world()).brake.sum()) == len(LC.offsets)
    assert (LatticePlanner(CFG, LatticeConfig(emergency_brake=False)).n_candidates
            == len(LC.speeds) * len(LC.offsets) + n_return)
    assert LatticePlanner(CFG, LatticeConfig(return_speeds=())).n_candidates == (len(LC.speeds) + 1) * len(LC.offsets)
    for bad in (dict(speeds=()), dict(offsets=()), dict(blend_share=0.0), dict(speed_gain=0.0),
                dict(margin=-1.0), dict(speeds=(0.5, math.nan)), dict(speed_gain=6.0)):
        with pytest.raises(ConfigError):
            LatticePlanner(CFG, LatticeConfig(**bad))
    assert LatticePlanner(PlannerConfig()).plan(world()).shape == (1, PlannerConfig().dynamics.horizon, 2)


def test_slow_approach_passes_and_returns_instead_of_stopping():
    # around_object once the car is near: 4 m/s, vd 7, the car 15 m ahead: going round and back
    # is the cheapest, far cheaper than staying in the next lane for the rest of the horizon
    car = [[13.5, 0.0], [15.0, 0.0], [16.5, 0.0]]
    sc = world(car, v0=4.0, vd=7.0)
    r = LatticePlanner(CFG).candidates(sc)
    b = chosen(r)
    assert LatticePlanner(CFG)._returns[b] and not r.collision[0, b] and not r.offroad[0, b]
    assert abs(float(r.states[0, b, -1, 1])) < 1.0 and float(r.states[0, b, -1, 0]) > 35.0
    shift_only = LatticePlanner(CFG, LatticeConfig(return_speeds=())).candidates(sc)
    assert float(shift_only.cost[0, chosen(shift_only)]) > 1.2 * float(r.cost[0, b])   # what returning saves


def test_closed_loop_keeps_the_side_it_chose():
    # the ego in the middle of three lanes, a car ahead in it: left and right are equally good
    planner = LatticePlanner(CFG)
    planner.reset()
    dyn = CFG.dynamics
    car = [[28.5, LANE], [30.0, LANE], [31.5, LANE]]
    x = torch.tensor([0.0, LANE, 0.0, 4.0])
    lat = []
    for _ in range(40):
        sc = world(car, v0=float(x[3]), vd=7.0, h0=float(x[2]), x=float(x[0]), y=float(x[1]), target_y=LANE,
                   lanes=3)
        x = step(x[None], planner.plan(sc)[:, 0], dyn, CFG.vehicle, dyn.dt)[0]
        lat.append(float(x[1]) - LANE)
    lat = torch.tensor(lat)
    side = torch.sign(lat[lat.abs() > 0.3])
    assert len(side) > 10 and bool((side == side[0]).all())       # out to one side only, never across
    assert lat.abs().max() > 2.5                                  # and really round the car
    planner.reset()
    assert planner._side is None
