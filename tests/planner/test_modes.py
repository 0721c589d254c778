"""The default planner (network mode plans + exact judge) on hand-made scenes, with the shipped network."""

import math

import pytest
import torch

from planner.checkpoint import load_planner
from planner.cost import _sabs
from planner.modes import MODES, ModePlanner
from tests.planner.test_lattice import HIT, ROW, VEHICLE, closed_loop, min_clearance, world


@pytest.fixture(scope="module")
def planner():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    net = load_planner(None)
    yield ModePlanner(net.plan, net.cfg)
    torch.set_num_threads(n)


def mode(p, offset, speed, returns=False):
    """Index of the candidate with that offset [m] and speed fraction (NaN: the emergency stop)."""
    for i in range(p.n_candidates):
        s = float(p._speed[i])
        same = (math.isnan(s) and math.isnan(speed)) or s == speed
        if float(p._offset[i]) == offset and same and bool(p._returns[i]) == returns:
            return i
    raise KeyError((offset, speed, returns))


def test_each_mode_plan_reaches_its_own_target(planner):
    r = planner.candidates(world(v0=8.0, vd=8.0))
    end = r.states[0, :, -1]                                     # (C, 4) after the 6 s horizon
    for off in MODES.offsets:
        assert abs(float(end[mode(planner, off, 1.0), 1]) - off) < 0.5, off     # at its lateral target
    assert abs(float(end[mode(planner, 0.0, 1.0), 3]) - 8.0) < 1.0               # at vd
    assert abs(float(end[mode(planner, 0.0, 0.5), 3]) - 4.0) < 1.0               # at half vd
    assert float(end[mode(planner, 0.0, 0.0), 3]) < 0.5                          # stopped


def test_free_road_keeps_the_lane_at_vd(planner):
    r = planner.candidates(world(v0=8.0, vd=8.0))
    b = int(r.best[0])
    assert int(planner._group[b]) == mode(planner, 0.0, 1.0)        # that mode's network plan or its tracked one
    assert float(r.offset[b]) == 0.0 and float(r.speed[b]) == 1.0
    assert not bool(r.collision[0, b] | r.offroad[0, b])


def test_the_tracked_candidate_is_the_lattices_plan_along_its_modes_path(planner):
    from planner.lattice import LatticePlanner

    sc = world(VEHICLE, v0=3.0, vd=8.0, y=0.8)
    r = planner.candidates(sc)
    k = int(planner._track[0])
    assert k == planner.n_candidates - 1 and int(planner._group[k]) == mode(planner, 0.0, 1.0)
    with torch.inference_mode():
        paths, s_stop = planner._paths(sc)
        x, u = LatticePlanner._rollout(planner, sc, paths[:, k:k + 1], s_stop[:, k:k + 1], torch.tensor([k]))
    # the lattice's steering, its acceleration under the comfort cap every candidate gets
    assert torch.allclose(r.controls[0, k, :, 1], u[0, :, 1])
    assert torch.allclose(r.controls[0, k, :, 0], u[0, :, 0].clamp(max=planner.comfort_accel / planner.cfg.dynamics.max_accel))
    # pure pursuit at vd along the lane: it stops behind the car in its lane (the lattice's own speed control)
    assert float(r.states[0, k, -1, 0]) < float(torch.tensor(VEHICLE).reshape(-1, 2)[:, 0].min())


def test_a_tracked_plan_and_its_modes_network_plan_share_the_hold(planner):
    c, t = planner.n_candidates, planner.cfg.dynamics.horizon
    stay, k = mode(planner, 0.0, 1.0), int(planner._track[0])
    cost = torch.full((1, c), 1000.0)
    cost[0, stay], cost[0, k], cost[0, 0] = 115.0, 110.0, 100.0
    first = torch.full((1, c), t)

    def best(held):
        return int(planner._choose(planner.held_cost(cost, torch.tensor([held])), first)[0])

    # held on the stay mode (either plan of it): mode 0 is within the margin; the cheaper of the two stay plans wins
    assert best(stay) == k and best(k) == k and best(-1) == 0


def fixed(accel, steer):
    """A stand-in network that plans ``(accel, steer)`` in [-1, 1] at every step of every mode."""
    def plan(scene):
        u = torch.tensor([accel, steer], dtype=torch.float32)
        return u.expand(scene.batch, CFG_T, 2).clone()
    return plan


CFG_T = 30


def test_the_judge_refuses_a_plan_through_a_car_and_one_off_the_road(planner):
    through = ModePlanner(fixed(1.0, 0.0), planner.cfg)              # full throttle, straight on
    r = through.candidates(world(VEHICLE, v0=8.0, vd=8.0, lanes=1))
    net = torch.zeros(through.n_candidates, dtype=torch.bool)
    net[through._net] = True                                          # the network's mode plans
    assert bool(r.collision[0, net].all())                           # every mode drives into the car
    best = int(r.best[0])
    assert not bool(net[best]) and not bool(r.collision[0, best] | r.offroad[0, best])   # 10.7 m to stop
    without = ModePlanner(fixed(1.0, 0.0), planner.cfg, tracked=())  # no tracked plan: the emergency stop
    w = without.candidates(world(VEHICLE, v0=8.0, vd=8.0, lanes=1))
    assert bool(w.brake[int(w.best[0])])
    off = ModePlanner(fixed(0.3, 1.0), planner.cfg, tracked=())      # full left lock
    r = off.candidates(world(v0=8.0, vd=8.0, lanes=1))
    assert bool(r.offroad[0, off._net].all()) and not bool(r.collision.any())
    assert bool(r.brake[int(r.best[0])])


def test_passes_the_parked_car_in_closed_loop(planner):
    planner.reset()
    hist = closed_loop(planner, VEHICLE, 60)
    assert min_clearance(hist, VEHICLE) >= HIT
    assert float(hist[-1, 0]) > 45.0 and abs(float(hist[-1, 1])) < 1.0   # past it, back towards its lane


def test_nothing_clean_keeps_the_emergency_stop(planner):
    r = planner.candidates(world([[12.0, y] for y in (-1.25, 0.25, 1.75, 3.25, 4.75)], v0=12.0, vd=12.0))
    assert bool((r.collision | r.offroad).all())
    best = int(r.best[0])
    assert bool(r.brake[best])
    v = r.states[0, best, :, 3]
    assert abs(float(v[-1])) < 1e-4 and bool((v >= -1e-4).all())   # to standstill, not past it
    dv = torch.diff(torch.cat((torch.tensor([12.0]), v)))
    assert bool((dv >= -planner.cfg.dynamics.max_accel * planner.cfg.dynamics.dt - 1e-4).all())


def test_deterministic_and_batched_equals_per_scene(planner):
    scenes = [world(VEHICLE, v0=8.0), world(ROW, v0=4.0, vd=6.0), world(v0=3.0, h0=0.5, y=1.0, target_y=3.5)]
    one = [planner.candidates(s) for s in scenes]
    again = planner.candidates(scenes[0])
    assert torch.equal(one[0].controls, again.controls) and torch.equal(one[0].best, again.best)
    from planner.scene import Scene

    batch = Scene.unchecked(*(torch.cat(ts) for ts in zip(*(s.tensors().values() for s in scenes))))
    r = planner.candidates(batch)
    assert r.best.tolist() == [int(o.best[0]) for o in one]
    for i, o in enumerate(one):
        assert torch.allclose(r.controls[i], o.controls[0], atol=1e-4)


def test_plan_records_the_chosen_mode(planner):
    planner.reset()
    u = planner.plan(world(v0=8.0, vd=8.0))
    assert u.shape == (1, planner.cfg.dynamics.horizon, 2) and bool((u.abs() <= 1).all())
    info = planner.last
    assert info.offset == 0.0 and info.speed == 1.0 and info.clean and not info.returns


def test_the_one_call_step_equals_the_planner(planner):
    from planner.modes import ModeStep

    step = ModeStep(load_planner(None), planner.cfg)
    for sc in (world(VEHICLE, v0=8.0), world(ROW, v0=4.0, vd=6.0), world(v0=3.0, y=1.0)):
        with torch.inference_mode():
            r = planner._candidates(sc)                 # before the cost-to-go and the held mode
            u, cost, first = step(*sc.tensors().values())
        assert torch.equal(first, r.first_violation)
        assert torch.allclose(cost, r.cost, rtol=1e-5) and torch.allclose(u, r.controls, atol=1e-5)


def test_the_mode_chosen_last_is_held_unless_another_is_clearly_cheaper(planner):
    c, t = planner.n_candidates, planner.cfg.dynamics.horizon
    cost = torch.full((1, c), 1000.0)
    cost[0, 0], cost[0, 1], cost[0, 2] = 100.0, 110.0, 150.0     # 1 within the 20 % margin of 0, 2 beyond it
    first = torch.full((1, c), t)                                 # all clean

    def best(held):
        return int(planner._choose(planner.held_cost(cost, torch.tensor([held])), first)[0])

    assert best(1) == 1 and best(2) == 0 and best(-1) == 0
    first[0, 1] = 3                                               # the held mode is no longer clean: given up
    assert best(1) == 0


def test_the_cost_to_go_charges_the_end_speed_error_on_a_free_road(planner):
    sc = world(v0=8.0, vd=8.0)
    r = planner.candidates(sc)
    with torch.inference_mode():
        bare = planner._candidates(sc)
    extra = r.cost - bare.cost
    v_end = r.states[0, :, -1, 3]
    w = sum(range(31, 31 + planner.to_go))                    # the t-weights of the 2 s after the horizon
    expect = planner.cfg.cost.gamma * w * _sabs(v_end - 8.0, planner.cfg.cost.abs_smoothing)   # the cost's |.|
    assert torch.allclose(extra[0], expect, rtol=1e-3, atol=1.0)
    assert float(extra[0, mode(planner, 0.0, 0.0)]) > float(extra[0, mode(planner, 0.0, 1.0)])   # stopping pays


def test_the_cost_to_go_charges_the_car_the_held_end_state_drives_into(planner):
    car = [[x + 30.0, y] for x, y in VEHICLE]                  # parked 60 m ahead, beyond the 48 m at 8 m/s
    hold = torch.zeros(1, 1, 30, 2)                               # 8 m/s for the whole horizon, straight
    ahead = float(planner.cost_to_go(world(car, v0=8.0, vd=8.0), hold)[0, 0])
    free = float(planner.cost_to_go(world(v0=8.0, vd=8.0), hold)[0, 0])
    assert free < 1.0                                             # at vd on a free road: nothing to make up
    # the 2 s held at 8 m/s end in the car: the cost's contact term, not a speed error
    assert ahead > 1e4


def test_a_time_to_collision_under_the_limit_counts_as_contact(planner):
    veh = planner.cfg.vehicle
    sc = world(VEHICLE, v0=8.0, vd=8.0)
    # the box's front 5 m short of the car's first point: clear of the box check (HIT = 1.5 m) at any speed
    x = 28.5 - 5.0 - veh.front_offset

    def judged(v, y=0.0, yaw=0.0):
        traj = torch.tensor([[[x, y, yaw, v]]])
        coll, off = planner._violations(sc, traj)
        return bool(coll[0, 0])

    assert planner.ttc == 0.95
    assert judged(8.0)                       # 8 m/s carry the box 7.6 m on in 0.95 s: into the car
    assert not judged(3.0)                   # 2.85 m on: still 1.15 m short
    assert not judged(0.05)                  # standing: no TTC (the metric's own 0.1 m/s)
    assert not judged(8.0, y=3.5)            # the car one lane over, passed straight: no time to collision
    assert not judged(-8.0)                  # reversing carries the box away from it
    bare = ModePlanner(planner.net_plan, planner.cfg, ttc=0.0)
    assert not bool(bare._violations(sc, torch.tensor([[[x, 0.0, 0.0, 8.0]]]))[0][0, 0])


def test_every_candidate_accelerates_within_the_comfort_limit(planner):
    from planner.model import trajectory
    from planner.scene import Scene

    sc = world(v0=1.0, vd=14.0)              # far under vd: every go mode wants the most it may have
    r = planner.candidates(sc)
    limit = planner.comfort_accel / planner.cfg.dynamics.max_accel
    assert planner.comfort_accel == 2.3 and float(r.controls[..., 0].max()) <= limit + 1e-6
    assert float(r.controls[0, mode(planner, 0.0, 1.0), 0, 0]) == pytest.approx(limit)    # capped, not avoided
    many = Scene.unchecked(*(x.repeat_interleave(planner.n_candidates, 0) for x in sc.tensors().values()))
    assert torch.allclose(trajectory(many, r.controls[0], planner.cfg), r.states[0], atol=1e-5)   # judged as driven


def test_braking_out_of_reverse_is_not_capped(planner):
    sc = world(v0=-3.0, vd=8.0)             # backing up at 3 m/s: a full brake is +3 m/s^2, and stays so
    full = ModePlanner(fixed(1.0, 0.0), planner.cfg, tracked=())
    u = full.candidates(sc).controls[0, full._net]
    assert bool((u[:, :5, 0] == 1.0).all())                    # reversing for the first 5 steps: uncapped
    assert float(u[:, -1, 0].max()) == pytest.approx(planner.comfort_accel / planner.cfg.dynamics.max_accel)   # forward again: capped
