"""The closed loop's optimising planners on a hand-made scene (no SUMO needed)."""

import torch

from planner.config import preset
from planner.lattice import LatticePlanner
from planner.model import PlannerNet, plan_cost
from planner.scene import Scene
from sim.planners import RefinedPlanner

CFG = preset("default").planner


def parked_car_ahead() -> Scene:
    """Two 3.5 m lanes along +x, ego in the right one at 8 m/s, a parked car 15 m ahead in it."""
    car = [[13.5, 0.0], [15.0, 0.0], [16.5, 0.0]]
    return Scene.from_polylines([8.0, 0.0, 8.0], [[-50, 0.0], [400, 0.0]], [[-50, 5.25], [400, 5.25]],
                                [[-50, -1.75], [400, -1.75]], car, n=20, spacing=5.0, k=20)


def test_the_lattice_start_keeps_the_best_of_every_start():
    torch.manual_seed(0)
    net = PlannerNet(CFG).eval()
    scene = parked_car_ahead()

    def cost(u):
        return float(plan_cost(scene, u, CFG)["total"][0])

    without = RefinedPlanner(net, CFG, 5, ("zeros",))
    with_lattice = RefinedPlanner(net, CFG, 5, ("zeros", "lattice"))
    u = with_lattice.plan(scene)
    assert u.shape == (1, CFG.dynamics.horizon, 2) and u.abs().max() <= 1.0
    # the best of the starts after the same iterations: no worse than either start alone
    assert cost(u) <= cost(without.plan(scene)) * (1 + 1e-5)
    assert cost(u) <= cost(LatticePlanner(CFG).plan(scene)) * (1 + 1e-5)
    with_lattice.reset()
    assert with_lattice._lattice._side is None and with_lattice._prev is None
