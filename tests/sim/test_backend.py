"""sim.backend.SumoBackend in real SUMO: both ego drivers, and SUMO closed (its FCD written) when set-up fails."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planner.config import PlannerConfig
from sim.backend import SumoBackend, start_state
from sim.errors import SimError
from sim.loop import run_episode
from sim.network import load_network
from sim.planners import SumoDriver
from sim.scenario import ObjectSpec
from tests.sim.conftest import make_scenario

CFG = PlannerConfig()


def _backend(sc, **kw) -> SumoBackend:
    net = load_network(sc.network)
    return SumoBackend(sc, CFG, net, net.route(sc.route, sc.target_lane), **kw)


def test_external_driver_mirrors_our_state():
    sc = make_scenario(ego={"lane": 1, "pos": 20.0, "v0": 5.0, "lateral": 0.4, "h0_deg": 5.0})
    with _backend(sc) as sim:
        start = sim.ego_state()
        assert start == start_state(sc, load_network(sc.network))
        moved = (start[0] + 0.5, start[1] + 0.05, start[2], 5.0)
        assert sim.advance(moved, 20.0) is None
        assert sim.ego_state() == moved  # ours, exactly: SUMO only mirrors it
        assert sim.ego_lane() == "S0_1" and not sim.ego_collided() and sim.stop_signal_ahead() is None


def test_sumo_driver_moves_the_ego_and_the_loop_reads_it_back():
    sc = make_scenario(ego={"lane": 1, "pos": 20.0, "v0": 5.0}, vd=8.0)
    with _backend(sc, ego_driver="sumo") as sim:
        x0, y0, yaw0, v0 = sim.ego_state()
        assert y0 == pytest.approx(-5.25) and yaw0 == pytest.approx(0.0) and v0 == pytest.approx(5.0)
        assert sim.advance((math.nan,) * 4, 20.0) is None  # what we pass is not SUMO's driver's business
        assert sim.ego_state() == (x0, y0, yaw0, v0)  # the first state is the insertion step's
        for _ in range(10):
            assert sim.advance((math.nan,) * 4, 20.0) is None
        x1, _, _, v1 = sim.ego_state()
        assert x1 > x0 + 4.0 and v0 < v1 <= 8.0 + 1e-6


def test_sumo_driver_episode_to_the_route_end():
    sc = make_scenario(route=["S1"], ego={"lane": 1, "pos": 140.0, "v0": 8.0}, vd=10.0, time_limit=20.0)
    rec = run_episode(sc, SumoDriver(CFG), CFG)
    cols = rec.columns()
    assert rec.meta["reason"] == "route_end" and not rec.plans
    assert np.isnan(cols["a"]).all() and np.isnan(cols["plan_ms"]).all()
    assert (np.diff(cols["x"]) > 0).all() and np.abs(cols["lateral"]).max() < 0.05


def test_unknown_ego_driver():
    with pytest.raises(ValueError, match="ego_driver"):
        _backend(make_scenario(), ego_driver="human")


def test_setup_failure_closes_sumo_and_names_its_fcd(tmp_path):
    fcd = tmp_path / "fcd.xml"
    # on top of the ego: validation refuses it (sim.scenario.check_start), so past it, as SUMO sees it
    sc = dataclasses.replace(make_scenario(), objects=(ObjectSpec("S0", 1, 22.0),))
    with pytest.raises(SimError, match="could not insert"):
        _backend(sc, fcd_file=fcd, drop_uninsertable=False)
    text = fcd.read_text()
    assert '<fcd-output value="fcd.xml"/>' in text and text.rstrip().endswith("</fcd-export>")
