"""Every planner the CLI can name offers the one interface (planner.protocol.Planner)."""

import torch

from planner.protocol import BasePlanner, Planner
from sim.planners import PLANNERS, make_planner


def test_every_named_planner_implements_the_protocol():
    for name in PLANNERS:
        p = make_planner(name)
        assert isinstance(p, Planner), name
        assert isinstance(p.runtime, str) and isinstance(p.drives_itself, bool), name
        p.reset()
        assert isinstance(p.info(), dict), name
    assert make_planner("sumo").drives_itself and not make_planner("rnn").drives_itself


def test_a_new_planner_needs_only_plan():
    class Straight(BasePlanner):
        def __init__(self, cfg):
            self.cfg = cfg

        def plan(self, scene):
            return torch.zeros(scene.batch, self.cfg.dynamics.horizon, 2)

    p = Straight(make_planner("lattice").cfg)
    assert isinstance(p, Planner) and p.info() == {} and p.runtime == "eager"


def test_the_default_planner_reports_its_mode():
    from planner.model import _example_scene

    p = make_planner("default")
    p.reset()
    assert p.info() == {}
    p.plan(_example_scene(p.cfg))
    info = p.info()
    assert set(info) == {"mode_offset", "mode_speed", "mode_return", "mode_clean", "mode_tracked"}
