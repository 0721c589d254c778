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


@pytest.mark.parametrize("make,key", [
    (lambda v: CostConfig(rho=v), "cost.rho"), (lambda v: CostConfig(alpha=v), "cost.alpha"),
    (lambda v: CostConfig(boundary_margin=v), "cost.boundary_margin"),
    (lambda v: CostConfig(abs_smoothing=v), "cost.abs_smoothing")])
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
], ids=["collision"])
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


