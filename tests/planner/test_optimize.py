"""Tier 2: per-scene optimisation on small synthetic scenes."""

import pytest
import torch

from planner.config import PlannerConfig, SyntheticConfig
from planner.model import PlannerNet, plan_cost
from planner.optimize import ControlOptimizer, finetune
from planner.synthetic import generate

CFG = PlannerConfig()


@pytest.mark.parametrize("method", ["newton", "lbfgs"])
def test_control_optimiser_lowers_cost_monotonically(method):
    scenes, _ = generate(6, 5, CFG, SyntheticConfig())
    r = ControlOptimizer(CFG, iterations=15, method=method).optimize(scenes)
    assert (r.history[1:] <= r.history[:-1] + 1e-3).all()
    assert (r.cost < 0.7 * r.history[0]).float().mean() >= 0.5
    assert torch.allclose(plan_cost(scenes, r.controls, CFG)["total"], r.cost, rtol=1e-4)
    assert r.controls.abs().max() <= 1.0


def test_newton_stops_at_target():
    scenes, _ = generate(2, 6, CFG, SyntheticConfig())
    opt = ControlOptimizer(CFG, iterations=50, method="newton")
    start = opt.optimize(scenes, iterations=0).cost
    r = opt.optimize(scenes, target=start * 0.9)
    assert (r.cost <= start * 0.9).all() and r.iterations < 50


def test_finetune_converges_and_improves():
    torch.manual_seed(0)
    net = PlannerNet(CFG)
    scene, _ = generate(1, 9, CFG, SyntheticConfig())
    r = finetune(net, scene, max_iterations=400, lr=1e-3)
    assert r.cost_history[-1] < r.cost_history[0]
    assert min(r.cost_history) == pytest.approx(float(plan_cost(scene, r.controls, CFG)["total"]), rel=1e-4)
    with pytest.raises(ValueError):
        finetune(net, generate(2, 9, CFG, SyntheticConfig())[0])
