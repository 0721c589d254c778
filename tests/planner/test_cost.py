"""Tier 1: the cost's terms on hand-made scenes."""

import dataclasses
import math

import pytest
import torch

from planner import cost as C
from planner.config import ConfigError, CostConfig, PlannerConfig, VehicleConfig
from planner.model import plan_cost, trajectory
from planner.scene import Scene

VEH = VehicleConfig()


def road(objects=(), v=5.0, vd=5.0, h0=0.0, half_width=5.0):
    return Scene.from_polylines([v, h0, vd], [[-10, 0], [200, 0]], [[-10, half_width], [200, half_width]],
                                [[-10, -half_width], [200, -half_width]], objects, n=20, spacing=5, k=4)


def states_at(xs, y=0.0, yaw=0.0, v=5.0):
    xs = torch.as_tensor(xs, dtype=torch.float32)
    return torch.stack((xs, torch.full_like(xs, y), torch.full_like(xs, yaw), torch.full_like(xs, v)), -1)[None]


def test_perfect_tracking_costs_nothing():
    st = states_at(torch.arange(1, 31) * 1.0)
    out = C.evaluate(road(), st, CostConfig(), VEH)
    assert out["total"].item() == pytest.approx(0.0, abs=0.1)


def test_object_at_five_metres_contributes_exp0_per_step():
    # the ego box (reference at the rear axle) stays still; the object sits 5 m ahead of the front bumper
    front = VEH.front_offset
    st = states_at(torch.zeros(30), v=5.0)
    scene = road(objects=[[front + 5.0, 0.0]])
    terms = C.step_terms(scene, st, CostConfig(), VEH)
    assert torch.allclose(terms["col"], torch.ones(1, 30), atol=1e-5)
    out = C.evaluate(scene, st, CostConfig(), VEH)
    assert out["col"].item() == pytest.approx(100.0 * sum(range(1, 31)), rel=1e-5)


def test_placeholders_excluded():
    st = states_at(torch.zeros(30))
    empty = road()
    assert empty.object_mask.sum() == 0 and (empty.objects == 0).all()
    # the (0, 0) placeholder lies inside the ego box, yet costs nothing
    assert C.step_terms(empty, st, CostConfig(), VEH)["col"].abs().max() == 0


def test_time_weighting_and_speed_term():
    st = states_at(torch.arange(1, 31) * 1.0, v=7.0)
    on = C.evaluate(road(vd=5.0), st, CostConfig(), VEH)
    off = C.evaluate(road(vd=5.0), st, CostConfig(time_weighting=False), VEH)
    assert on["ve"].item() == pytest.approx(11.0 * 2.0 * sum(range(1, 31)), rel=1e-3)  # smooth |x|: 1e-3 off
    assert off["ve"].item() == pytest.approx(11.0 * 2.0 * 30, rel=1e-3)


def test_cross_track_and_heading_terms():
    st = states_at(torch.arange(1, 31) * 1.0, y=1.0, yaw=0.1)
    terms = C.step_terms(road(), st, CostConfig(), VEH)
    assert torch.allclose(terms["cte"], torch.ones(1, 30), atol=1e-3)
    assert torch.allclose(terms["he"], torch.full((1, 30), 0.1), atol=1e-3)
    mid = C.step_terms(road(), st, CostConfig(cte="midpoint"), VEH)["cte"]
    # midpoint distance is never below the exact one, and at most half a segment more
    assert (mid >= terms["cte"] - 1e-4).all() and (mid <= math.hypot(1.0, 2.5) + 1e-4).all()


def test_boundary_term_zero_inside_and_growing_outside():
    cfg = CostConfig()
    hw = 3.0
    scene = road(half_width=hw)
    ys = [0.0, hw - 0.9 - 0.5, hw - 0.9, hw, hw + 2.0]
    vals = [C.step_terms(scene, states_at(torch.zeros(1) + 10, y=y), cfg, VEH)["bnd"].item() for y in ys]
    assert vals[0] == 0 and vals[1] == 0
    # box edge touching the boundary: h = margin
    assert vals[2] == pytest.approx(cfg.boundary_margin + cfg.boundary_margin**2, abs=1e-4)
    h = 0.9 + cfg.boundary_margin
    assert vals[3] == pytest.approx(h + h * h, abs=1e-4)
    assert vals[4] > vals[3] > vals[2]
    # a car crosswise needs its half length, not half width, of room
    across = C.step_terms(scene, states_at(torch.zeros(1) + 10, y=0.0, yaw=math.pi / 2), cfg, VEH)["bnd"]
    assert across.item() > 0


def test_gradient_check_through_dynamics_and_cost():
    cfg = PlannerConfig()
    cfg = dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics, horizon=6))
    scene = road(objects=[[12.0, 0.5]], v=4.0, vd=6.0, h0=0.2)
    scene = Scene(*[t.double() if t.is_floating_point() else t for t in scene.tensors().values()])
    u = (torch.rand(1, 6, 2, dtype=torch.float64) * 1.2 - 0.6).requires_grad_()
    assert torch.autograd.gradcheck(lambda c: plan_cost(scene, c, cfg)["total"], (u,), atol=1e-4, rtol=1e-3)


def test_total_is_sum_of_terms():
    scene = road(objects=[[8.0, 1.0]])
    u = torch.rand(1, 30, 2) - 0.5
    cfg = PlannerConfig()
    out = plan_cost(scene, u, cfg)
    assert out["total"].item() == pytest.approx(sum(out[k].item() for k in C.TERMS), rel=1e-5)
    assert trajectory(scene, u, cfg).shape == (1, 30, 4)


def test_sharper_collision_barrier_of_default_preset():
    from planner.config import PRESETS
    cfg = PRESETS["default"].planner.cost
    front = VEH.front_offset
    st = states_at(torch.zeros(30))
    at = lambda d: C.step_terms(road(objects=[[front + d, 0.0]]), st, cfg, VEH)["col"][0, 0].item()
    assert at(cfg.collision_radius) == pytest.approx(1.0, rel=1e-4)
    assert at(0.0) == pytest.approx(math.exp(cfg.collision_radius / cfg.collision_scale), rel=1e-4)
    assert at(2.6) < 0.15  # one lane over: cheap


def test_exp_boundary_barrier_closed_form():
    """exp((m - d) / s_b) per side: 1 at d = m, e at d = m - s_b; linear (finite slope) beyond e^10."""
    cfg = CostConfig(boundary="exp", boundary_scale=0.25)
    m, sb = cfg.boundary_margin, cfg.boundary_scale
    d = torch.tensor([m, m - sb, m - 5 * sb, m - 10 * sb, m - 11 * sb, m + 4 * sb], dtype=torch.float64)
    got = C.boundary_penalty(d, cfg)
    e10 = math.exp(10.0)
    want = torch.tensor([1.0, math.e, math.exp(5.0), e10, 2 * e10, math.exp(-4.0)], dtype=torch.float64)
    assert torch.allclose(got, want, rtol=1e-9)
    # slope continuous at the cap (e^10 / s_b on both sides)
    x = torch.tensor([m - 10 * sb + 1e-6, m - 10 * sb - 1e-6], dtype=torch.float64, requires_grad=True)
    C.boundary_penalty(x, cfg).sum().backward()
    assert torch.allclose(x.grad, torch.full((2,), -e10 / sb, dtype=torch.float64), rtol=1e-4)
    # through the cost: the box edge touching the boundary (d = 0) on one side of a 6 m road
    hw = 3.0
    val = C.step_terms(road(half_width=hw), states_at(torch.zeros(1) + 10, y=hw - 0.9), cfg, VEH)["bnd"]
    other = math.exp((m - (2 * hw - 1.8)) / sb)
    assert val.item() == pytest.approx(math.exp(m / sb) + other, rel=1e-4)
    # the hinge form is unchanged by the new option
    assert C.boundary_penalty(torch.tensor([m + 1.0, m - 1.0]), CostConfig()).tolist() == [0.0, 2.0]


def test_boundary_option_validated():
    with pytest.raises(ConfigError, match="cost.boundary"):
        CostConfig(boundary="square").validate()
    with pytest.raises(ConfigError, match="boundary_scale"):
        CostConfig(boundary="exp", boundary_scale=0.0).validate()


@pytest.mark.parametrize("make,key", [
    (lambda v: CostConfig(rho=v), "cost.rho"), (lambda v: CostConfig(alpha=v), "cost.alpha"),
    (lambda v: CostConfig(boundary_margin=v), "cost.boundary_margin"),
    (lambda v: CostConfig(abs_smoothing=v), "cost.abs_smoothing"),
    (lambda v: PlannerConfig().scene.__class__(back=v), "scene.back"),
    (lambda v: PlannerConfig().scene.__class__(blocked_decel=v), "scene.blocked_decel")])
def test_negative_and_nan_weights_and_distances_are_refused(make, key):
    for bad in (-1.0, float("nan")):
        with pytest.raises(ConfigError, match=key):
            make(bad).validate()
    make(1.0).validate()


def test_flat_boundary_weighting_weighs_every_step_like_the_last():
    hw = 3.0
    st = states_at(torch.arange(1, 31) * 1.0, y=hw - 0.9)  # box edge on the boundary at every step
    t_cost = C.evaluate(road(half_width=hw), st, CostConfig(), VEH)
    flat = C.evaluate(road(half_width=hw), st, CostConfig(boundary_weighting="flat"), VEH)
    per_step = t_cost["steps"]["bnd"][0]
    assert t_cost["bnd"].item() == pytest.approx(30.0 * float((per_step * torch.arange(1, 31)).sum()), rel=1e-5)
    assert flat["bnd"].item() == pytest.approx(30.0 * 30 * float(per_step.sum()), rel=1e-5)
    for k in ("cte", "he", "ve", "col"):  # only the boundary term changes
        assert flat[k].item() == t_cost[k].item()
    none = C.evaluate(road(half_width=hw), st, CostConfig(boundary_weighting="flat", time_weighting=False), VEH)
    assert none["bnd"].item() == pytest.approx(30.0 * float(per_step.sum()), rel=1e-5)
    with pytest.raises(ConfigError, match="boundary_weighting"):
        CostConfig(boundary_weighting="late").validate()


@pytest.mark.parametrize("term,option,coef,scene,states", [
    # creeping towards a car 8 m ahead
    ("col", "collision_weighting", "mu", lambda: road(objects=[[8.0, 0.0]]), lambda: states_at(torch.arange(1, 31) * 0.1)),
    # crawling at 1 m/s under vd = 5 m/s
    ("ve", "speed_weighting", "gamma", road, lambda: states_at(torch.arange(1, 31) * 0.2, v=1.0)),
], ids=["collision", "speed"])
def test_flat_weighting_weighs_every_step_like_the_last(term, option, coef, scene, states):
    sc, st = scene(), states()
    t_cost = C.evaluate(sc, st, CostConfig(), VEH)
    flat = C.evaluate(sc, st, CostConfig(**{option: "flat"}), VEH)
    per_step = t_cost["steps"][term][0]
    c = getattr(CostConfig(), coef)
    assert float(per_step.min()) > 0 and t_cost[term].item() == pytest.approx(
        c * float((per_step * torch.arange(1, 31)).sum()), rel=1e-5)
    assert flat[term].item() == pytest.approx(c * 30 * float(per_step.sum()), rel=1e-5)
    for k in set(C.TERMS) - {term}:  # only that term changes
        assert flat[k].item() == t_cost[k].item()
    with pytest.raises(ConfigError, match=option):
        CostConfig(**{option: "late"}).validate()


@pytest.mark.parametrize("v", [6.0, -6.0, 0.0], ids=["forward", "reversing", "standing"])
def test_stop_lookahead_costs_the_collision_term_along_the_braking_path_weighted_like_the_last_step(v):
    # the plan ends 2 m short of (forward: in front of, reversing: behind) an object, 6 m/s braking at 3 m/s^2
    # stops 6 m on: its n poses lie s_i = 6 (2f - f^2), f = i/n, along the way, d_i = 2 + 6 - s_i from the object
    n, gap, stop = 4, 2.0, v * abs(v) / 6.0
    st = states_at(torch.linspace(0.0, 20.0, 30), v=v)
    ahead = 20.0 + VEH.front_offset + gap if v >= 0 else 20.0 - (VEH.length - VEH.front_offset) - gap
    scene = road(objects=[[ahead + (stop if v >= 0 else -abs(stop)), 0.0]])
    f = torch.arange(1, n + 1) / n
    d = gap + abs(stop) * (1 - (2 * f - f * f))
    expected = float(torch.exp(5.0 - d).sum())
    cfg = CostConfig(stop_lookahead=n, stop_decel=3.0)
    assert C.stop_lookahead(st, scene.objects, scene.object_mask, cfg, VEH).item() == pytest.approx(expected, rel=1e-4)
    off, on = C.evaluate(scene, st, CostConfig(), VEH), C.evaluate(scene, st, cfg, VEH)
    assert on["col"].item() - off["col"].item() == pytest.approx(100.0 * 30 * expected, rel=1e-4)
    for k in set(C.TERMS) - {"col"}:
        assert on[k].item() == off[k].item()
    # the look-ahead's gradient reaches the last speed: braking harder before the end lowers it
    if v > 0:
        vel = torch.full((1, 30), v, requires_grad=True)
        s2 = torch.cat((st[..., :3], vel[..., None]), -1)
        C.evaluate(scene, s2, cfg, VEH)["col"].sum().backward()
        assert vel.grad[0, -1] > 0
    with pytest.raises(ConfigError, match="stop_lookahead"):
        CostConfig(stop_lookahead=-1).validate()
    with pytest.raises(ConfigError, match="stop_decel"):
        CostConfig(stop_decel=0.0).validate()
