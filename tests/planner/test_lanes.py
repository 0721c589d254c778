"""Lane hypotheses (planner/lanes.py): the moved centerline, the choice by cost, the look-ahead, the gate,
the shipped model."""
import math

import pytest
import torch

from planner import geometry
from planner.checkpoint import load_planner
from planner.config import PlannerConfig, SyntheticConfig
from planner.lanes import LanePlanner, select
from planner.model import PlannerNet, plan_cost, trajectory
from planner.openloop import contact, inside
from planner.scene import Scene
from planner.synthetic import World, generate, scene_at


def test_offset_polyline_is_the_parallel_line_on_a_straight_road():
    """A line at 30 deg moved 3.2 m left: every point 3.2 m from it along its left normal."""
    a = math.radians(30)
    s = torch.linspace(0, 50, 11)
    line = torch.stack((s * math.cos(a), s * math.sin(a)), -1)[None]
    for d in (3.2, -1.5):
        moved = geometry.offset_polyline(line, d)
        want = line + d * torch.tensor([-math.sin(a), math.cos(a)])
        assert torch.allclose(moved, want, atol=1e-5)
        assert torch.allclose(geometry.signed_offset(moved, line), torch.full((1, 11), d), atol=1e-4)


def test_offset_polyline_on_a_circle_lies_inside_by_the_shift():
    """A counter-clockwise circle of radius 50 moved 3 m left: each point at the radius of the
    segment-start normal's foot, sqrt((R - d cos(b/2))^2 + (d sin(b/2))^2) with b the segment's angle."""
    r, d, b = 50.0, 3.0, math.radians(5)
    th = torch.arange(0, 19) * b
    circle = torch.stack((r * torch.sin(th), r - r * torch.cos(th)), -1)[None]   # centre (0, r)
    moved = geometry.offset_polyline(circle, d)
    rad = (moved[0, :-1] - torch.tensor([0.0, r])).norm(dim=-1)
    want = math.hypot(r - d * math.cos(b / 2), d * math.sin(b / 2))
    assert torch.allclose(rad, torch.full_like(rad, want), atol=1e-3)


def test_the_choice_is_the_cost_s_and_keeps_the_own_plan_on_near_ties():
    """On synthetic scenes with an untrained network: a moved plan is kept only where it costs
    below (1 - margin) x the own; elsewhere the plan is the network's own, bit for bit."""
    cfg = PlannerConfig()
    torch.manual_seed(0)
    net = PlannerNet(cfg).eval()
    scenes, _ = generate(64, 5, cfg, SyntheticConfig())
    lp = LanePlanner(net, (3.2, -3.2), margin=0.2)
    u, cost, lane = lp.choose(scenes)
    with torch.no_grad():
        own_u = net.plan(scenes)
        own = plan_cost(scenes, own_u, cfg)["total"]
    assert torch.allclose(plan_cost(scenes, u, cfg)["total"], cost, rtol=1e-5)
    moved = lane > 0
    assert (cost[moved] < 0.8 * own[moved]).all()
    assert torch.equal(u[~moved], own_u[~moved]) and (cost <= own).all()
    assert ((lane >= 0) & (lane <= 2)).all()


def test_bad_lane_options_are_refused():
    net = PlannerNet(PlannerConfig())
    with pytest.raises(ValueError, match="margin"):
        LanePlanner(net, margin=1.0)
    with pytest.raises(ValueError, match="non-zero"):
        LanePlanner(net, (3.2, 0.0))


def test_the_shipped_model_swerves_past_a_car_it_cannot_stop_for():
    """14 m/s on the middle lane of a straight three-lane road, a stopped car 28 m ahead (three points,
    0.3 m left of the centerline; braking at 3 m/s^2 needs 33 m): the network's own plan brakes into
    it, the lane hypotheses keep a contact-free plan into the right lane at a tenth of the cost."""
    net = load_planner(None).eval()
    car = [[28.0 + dx, 0.3] for dx in (0.0, 1.5, 3.0)]
    s = Scene.from_polylines([14.0, 0.0, 13.0], [[-10, 0], [300, 0]], [[-10, 4.8], [300, 4.8]],
                             [[-10, -4.8], [300, -4.8]], car, n=20, spacing=5.0, k=20)
    u, cost, lane = LanePlanner(net).choose(s)
    with torch.no_grad():
        own = net.plan(s)
    assert bool(contact(s, trajectory(s, own, net.cfg), net.cfg)[0])
    assert int(lane[0]) == 2 and not bool(contact(s, trajectory(s, u, net.cfg), net.cfg)[0])
    assert float(cost[0]) < 0.1 * float(plan_cost(s, own, net.cfg)["total"][0])


def _straight(v0: float, vd: float, car_x: float, lateral: float = 0.0, half_width: float = 4.8) -> Scene:
    """A straight road (boundaries at +-half_width), the ego on the centerline, a stopped car's
    footprint points from car_x to car_x + 4.5 m at ``lateral``."""
    car = [[car_x + dx, lateral] for dx in (0.0, 1.5, 3.0, 4.5)]
    return Scene.from_polylines([v0, 0.0, vd], [[-10, 0], [300, 0]], [[-10, half_width], [300, half_width]],
                                [[-10, -half_width], [300, -half_width]], car, n=20, spacing=5.0, k=20)


def test_the_look_ahead_passes_a_car_one_horizon_only_brakes_for():
    """around_object's start (2 m/s, vd 7, a car 30 m ahead on the lane, SPEC section 6): over one
    6 s horizon the pass ends beside the car, so the one-horizon choice keeps the network's braking
    plan; followed by the network's next plan and costed over 12 s, a moved plan wins and is clean."""
    net = load_planner(None).eval()
    s = _straight(2.0, 7.0, 30.0)
    _, _, one = LanePlanner(net).choose(s)
    u, _, two = LanePlanner(net, segments=2).choose(s)
    assert int(one[0]) == 0 and int(two[0]) > 0
    states = trajectory(s, u, net.cfg)
    assert not bool(contact(s, states, net.cfg)[0]) and bool(inside(s, states, net.cfg)[0])


def test_the_continuation_is_the_network_s_plan_from_where_the_first_ends():
    """segments = 3: (B, 3T, 2) controls whose first T are the plan, and whose next T are the
    network's plan on planner.synthetic.scene_at the first's end pose."""
    cfg = PlannerConfig()
    torch.manual_seed(1)
    net = PlannerNet(cfg).eval()
    scenes, _ = generate(4, 9, cfg, SyntheticConfig())
    lp = LanePlanner(net, segments=3)
    with torch.no_grad():
        u = net.plan(scenes)
        ahead = lp._continued(scenes, u)
        world = World(scenes.centerline, scenes.left, scenes.right, scenes.objects, scenes.object_mask,
                      scenes.state[:, 2])
        nxt = net.plan(scene_at(world, trajectory(scenes, u, cfg)[:, -1], cfg))
    t = cfg.dynamics.horizon
    assert ahead.shape == (4, 3 * t, 2)
    assert torch.equal(ahead[:, :t], u) and torch.allclose(ahead[:, t:2 * t], nxt, atol=1e-6)


def test_a_moved_plan_that_leaves_the_road_is_never_kept():
    """A one-lane road (boundaries +-1.8 m) and a car 28 m ahead at 14 m/s: every moved plan's box
    leaves the road, so the own plan is kept however much it costs."""
    net = load_planner(None).eval()
    s = _straight(14.0, 13.0, 28.0, half_width=1.8)
    for segments in (1, 2):
        u, _, lane = LanePlanner(net, segments=segments, margin=0.0).choose(s)
        assert int(lane[0]) == 0


def test_the_gate_sees_only_objects_ahead_near_the_centerline_within_reach():
    """near(): True for a car on the lane 30 m ahead; False for one 3.2 m aside (the next lane), one
    behind, one beyond 2 x 6 s at max(v0, vd) + 5 m, and a masked one."""
    net = PlannerNet(PlannerConfig())
    lp = LanePlanner(net, segments=2, gate=2.5)
    assert bool(lp.near(_straight(2.0, 7.0, 30.0))[0])
    assert not bool(lp.near(_straight(2.0, 7.0, 30.0, lateral=3.2))[0])
    assert not bool(lp.near(_straight(2.0, 7.0, -20.0))[0])
    assert not bool(lp.near(_straight(2.0, 7.0, 12 * 7.0 + 6.0))[0])
    s = _straight(2.0, 7.0, 30.0)
    masked = Scene(s.state, s.centerline, s.left, s.right, s.objects, torch.zeros_like(s.object_mask))
    assert not bool(lp.near(masked)[0])
    assert bool(LanePlanner(net).near(masked)[0])            # no gate: everywhere
    with torch.no_grad():
        assert torch.equal(lp.plan(masked), net.plan(masked))


@pytest.mark.parametrize("kw, match", [({"segments": 0}, "segments"), ({"segments": 5}, "segments"),
                                       ({"segments": 1.5}, "segments"), ({"gate": 0.0}, "gate")])
def test_bad_look_ahead_options_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        LanePlanner(PlannerNet(PlannerConfig()), **kw)


def test_select_holds_a_lane_until_another_beats_it_by_the_margin():
    """Rows: (1) nothing held, lane 2 at 0.7x own: entered; (2) lane 2 held, own at 0.9x: kept;
    (3) lane 2 held, own at 0.7x: back to own; (4) lane 1 held, not to be kept: the cheapest that may
    be (lane 2); (5) lane 2 cheapest but not to be entered, nothing held: own kept; (6) lane 2 held
    and not to be entered: kept (keeping asks less); (7) lane 2 held, no plan to be kept: held still;
    (8) lane 1 held, not to be kept, the own plan cheapest but not clean: lane 2."""
    cost = torch.tensor([[10.0, 12.0, 7.0], [9.0, 20.0, 10.0], [7.0, 20.0, 10.0], [10.0, 30.0, 5.0],
                         [10.0, 12.0, 1.0], [10.0, 12.0, 9.0], [1.0, 12.0, 9.0], [1.0, 12.0, 9.0]])
    keep = torch.tensor([[1, 1, 1], [1, 1, 1], [1, 1, 1], [1, 0, 1], [1, 1, 1], [1, 1, 1], [0, 0, 0], [0, 0, 1]],
                        dtype=torch.bool)
    enter = torch.tensor([[1, 1, 1], [1, 1, 1], [1, 1, 1], [1, 0, 1], [1, 1, 0], [1, 1, 0], [0, 0, 0], [0, 0, 1]],
                         dtype=torch.bool)
    held = torch.tensor([0, 2, 2, 1, 0, 2, 2, 1])
    assert select(cost, keep, enter, held, 0.2).tolist() == [2, 2, 0, 2, 0, 2, 2, 2]
    assert select(cost, keep, enter, None, 0.2).tolist() == [2, 0, 0, 2, 0, 0, 0, 0]
    lane2 = torch.full((8,), 2)           # held in lane 2: back to the own plan only where it may be kept
    assert select(cost, keep, enter, lane2, 0.2).tolist() == [2, 2, 0, 2, 2, 2, 2, 2]
    none = torch.zeros_like(keep)
    assert select(cost, none, none, None, 0.2).tolist() == [0] * 8      # the own plan is the default
