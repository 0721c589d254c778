"""Tier 2: per-scene optimisation on small synthetic scenes."""

import math

import pytest
import torch

from planner.config import PlannerConfig, SyntheticConfig
from planner.model import PlannerNet, plan_cost
from planner.optimize import MIXED, ControlOptimizer, finetune, mixed, multistart
from planner.synthetic import generate

CFG = PlannerConfig()


@pytest.mark.parametrize("method", ["newton", "pnewton", "lbfgs"])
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


def test_projected_newton_reaches_the_control_limit_that_tanh_only_approaches():
    """Straight lane, on the centerline, 15 m/s with vd = 0 and nothing else: the speed error
    dominates, so the optimum brakes at the limit from the first step. Projected Newton puts the
    first accelerations exactly on -1; in tanh's variables Newton can only approach it, and
    after the same iterations its cost is higher (measured: 17,380 against 18,570 after 60)."""
    from planner.scene import Scene

    xs = torch.arange(-5.0, 195.0, 10.0)
    line = torch.stack((xs, torch.zeros_like(xs)), -1)[None]
    scene = Scene(torch.tensor([[15.0, 0.0, 0.0]]), line, line + torch.tensor([0.0, 1.75]),
                  line - torch.tensor([0.0, 1.75]), torch.zeros(1, CFG.scene.k_objects, 2),
                  torch.zeros(1, CFG.scene.k_objects, dtype=torch.bool))
    box = ControlOptimizer(CFG, iterations=60, method="pnewton").optimize(scene)
    soft = ControlOptimizer(CFG, iterations=60, method="newton").optimize(scene)
    assert (box.controls[0, :5, 0] == -1.0).all() and box.controls.abs().max() <= 1.0
    assert float(box.cost) < float(soft.cost)


def test_multistart_keeps_each_scenes_best_start_and_stops_at_target():
    scenes, _ = generate(3, 7, CFG, SyntheticConfig())
    warm = torch.full((3, CFG.dynamics.horizon, 2), 0.3)
    opt = ControlOptimizer(CFG, iterations=6, method="lbfgs")
    both = multistart(opt, scenes, [warm, None])
    one = [opt.optimize(scenes, warm), opt.optimize(scenes, None)]
    want = torch.minimum(one[0].cost, one[1].cost)
    assert torch.allclose(both.cost, want, rtol=1e-5)
    assert torch.allclose(plan_cost(scenes, both.controls, CFG)["total"], both.cost, rtol=1e-4)
    assert torch.allclose(both.history[0], torch.minimum(one[0].history[0], one[1].history[0]), rtol=1e-5)
    target = both.history[2] * 1.0001  # every scene reaches it after two iterations from one of its starts
    early = multistart(ControlOptimizer(CFG, iterations=50, method="lbfgs"), scenes, [warm, None], target=target)
    assert (early.cost <= target).all() and early.iterations <= 2


def test_mixed_rows_run_each_start_under_its_own_method():
    """A multistart with one start under Newton and one under projected Newton ends where the two
    optimisers end alone (rows of one batch, each with its own variables and active set)."""
    scenes, _ = generate(3, 8, CFG, SyntheticConfig())
    warm = torch.full((3, CFG.dynamics.horizon, 2), 0.3)
    warm[:, :, 0] = -0.99  # near the braking limit, where the two methods' variables differ
    both = multistart(ControlOptimizer(CFG, iterations=5, method="newton"), scenes, [warm, warm],
                      methods=["newton", "pnewton"])
    alone = [ControlOptimizer(CFG, iterations=5, method=m).optimize(scenes, warm).cost for m in ("newton", "pnewton")]
    assert torch.allclose(both.cost, torch.minimum(*alone), rtol=1e-3)
    assert torch.allclose(plan_cost(scenes, both.controls, CFG)["total"], both.cost, rtol=1e-4)
    assert both.controls.abs().max() <= 1.0
    lat = torch.zeros(3, CFG.dynamics.horizon, 2)
    m = mixed(ControlOptimizer(CFG, iterations=3, method="newton"), scenes, warm, lat)
    plans = {"network": warm, "lattice": lat}
    want = multistart(ControlOptimizer(CFG, iterations=3, method="newton"), scenes, [plans[p] for p, _ in MIXED],
                      methods=[k for _, k in MIXED])
    assert torch.equal(m.cost, want.cost)
    with pytest.raises(ValueError, match="one of newton/pnewton per start"):
        multistart(ControlOptimizer(CFG, iterations=1), scenes, [warm], methods=["lbfgs"])
    with pytest.raises(ValueError, match="need a Newton method"):
        multistart(ControlOptimizer(CFG, iterations=1, method="lbfgs"), scenes, [warm], methods=["newton"])


def test_finetune_converges_and_improves():
    torch.manual_seed(0)
    net = PlannerNet(CFG)
    scene, _ = generate(1, 9, CFG, SyntheticConfig())
    r = finetune(net, scene, max_iterations=400, lr=1e-3)
    assert r.cost_history[-1] < r.cost_history[0]
    assert min(r.cost_history) == pytest.approx(float(plan_cost(scene, r.controls, CFG)["total"]), rel=1e-4)
    with pytest.raises(ValueError):
        finetune(net, generate(2, 9, CFG, SyntheticConfig())[0])


def test_lbfgs_makes_progress_on_an_ill_conditioned_scene():
    """Straight single lane, centreline 0.13 m to the left, no objects, v0 12 -> vd 15 m/s.

    At zero controls the steering gradient is ~50x the acceleration's: a
    unit-length gradient step raises the cost even at 1 % of its length, and
    a line search that stopped there left the controls at zero. The optimum
    is known to within the lateral correction: accelerate fully for 5 steps
    (12 -> 15 m/s at 3 m/s^2, dt 0.2) and hold; that plan costs
    11 * sum_t t*|v_t - 15| ~ 132 in speed error plus ~900 cross-track. The
    valley around it is long and flat (L-BFGS needs ~1000 iterations to
    reach it), so 200 iterations must get within 3x of it.
    """
    from planner.scene import Scene

    xs = torch.arange(-5.0, 95.0, 5.0)
    line = torch.stack((xs, torch.full_like(xs, 0.13)), -1)[None]
    mask = torch.zeros(1, CFG.scene.k_objects, dtype=torch.bool)
    scene = Scene(torch.tensor([[12.0, 0.0, 15.0]]), line, line + torch.tensor([0.0, 1.6]),
                  line - torch.tensor([0.0, 1.6]), torch.zeros(1, CFG.scene.k_objects, 2), mask)
    r = ControlOptimizer(CFG, iterations=200, method="lbfgs").optimize(scene)
    accel_then_hold = torch.zeros(1, CFG.dynamics.horizon, 2)
    accel_then_hold[0, :5, 0] = 1.0
    hand = float(plan_cost(scene, accel_then_hold, CFG)["total"])
    assert float(r.history[0]) > 10 * hand          # zero controls: far from the optimum
    assert float(r.cost) < 0.2 * float(r.history[0])
    assert float(r.cost) < 3 * hand


def test_continuation_narrows_to_the_costs_own_smoothing_and_returns_the_best_iterate():
    from planner import cost as C
    from planner.config import CostConfig

    # the smooth |x| itself: sqrt(x^2 + e^2) - e
    assert float(C._sabs(torch.tensor(2.0), 0.5)) == pytest.approx(math.sqrt(4.25) - 0.5)
    opt = ControlOptimizer(CFG, iterations=30, method="pnewton", continuation=(1.0, 0.85))
    assert opt._smoothed(0).cost.abs_smoothing == 1.0
    assert opt._smoothed(10).cost.abs_smoothing == pytest.approx(0.85 ** 10)
    assert opt._smoothed(100).cost.abs_smoothing == CFG.cost.abs_smoothing  # ends on the cost itself
    scenes, _ = generate(6, 5, CFG, SyntheticConfig())
    r = opt.optimize(scenes)
    # history and result are the cost itself (not the smoothed one), the result the best iterate
    assert torch.allclose(plan_cost(scenes, r.controls, CFG)["total"], r.cost, rtol=1e-4)
    assert torch.allclose(r.cost, r.history.amin(0))
    assert (r.cost < 0.7 * r.history[0]).float().mean() >= 0.5
    with pytest.raises(ValueError, match="continuation"):
        ControlOptimizer(CFG, method="lbfgs", continuation=(1.0, 0.85))
    with pytest.raises(Exception, match="abs_smoothing"):
        CostConfig(abs_smoothing=0.0).validate()


def test_freeze_drops_stuck_rows_and_changes_no_cost():
    """``freeze``: a row whose step failed at the largest damping takes no more steps (its later
    steps would be the same failed one), so the Hessians shrink; the result is the same. Row 0:
    on the centerline of an empty straight lane at vd, where holding speed straight is optimal
    (every step fails); rows 1-2: random scenes that keep improving."""
    from planner.scene import Scene

    xs = torch.arange(-5.0, 195.0, 10.0)
    line = torch.stack((xs, torch.zeros_like(xs)), -1)[None]
    still = Scene(torch.tensor([[10.0, 0.0, 10.0]]), line, line + torch.tensor([0.0, 1.75]),
                  line - torch.tensor([0.0, 1.75]), torch.zeros(1, CFG.scene.k_objects, 2),
                  torch.zeros(1, CFG.scene.k_objects, dtype=torch.bool))
    scenes = Scene.cat([still, generate(2, 7, CFG, SyntheticConfig())[0]])
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        full = ControlOptimizer(CFG, iterations=20, tol=0.0, method="pnewton").optimize(scenes)
        opt = ControlOptimizer(CFG, iterations=20, tol=0.0, method="pnewton", freeze=True)
        rows = []
        hess = opt._hess
        opt._hess = lambda z, *rest: (rows.append(z.shape[0]), hess(z, *rest))[1]
        frozen = opt.optimize(scenes)
    finally:
        torch.set_num_threads(before)
    assert rows[0] == 3 and rows[-1] < 3 and rows == sorted(rows, reverse=True)
    assert torch.allclose(frozen.cost, full.cost, rtol=1e-5) and torch.allclose(frozen.history, full.history, rtol=1e-5)
    with pytest.raises(ValueError, match="freeze needs"):
        ControlOptimizer(CFG, method="lbfgs", freeze=True)
