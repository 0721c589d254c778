"""Which frozen vehicles the observation shows: those an ego still on the road could touch."""

from __future__ import annotations

import numpy as np

from planner.config import SceneConfig
from sim.network import load_network
from sim.observe import OFFROAD_TOL, Observer
from sim.scenario import NETWORK_DIR


def test_vehicles_beside_the_road_are_observed_only_within_reach():
    # junction network: the W2J road's right boundary is the line y = -7 west of x = -12
    route = load_network(NETWORK_DIR / "junction.net.xml").route(["W2J", "J2E"], 0)
    outside = np.array([0.5, 0.9 + OFFROAD_TOL - 0.01, 0.9 + OFFROAD_TOL + 0.01, 1.5, 2.5])
    pts = np.stack((np.full(len(outside), -50.0), -7.0 - outside), -1)
    seen = Observer(route, SceneConfig(), pts).points
    assert np.array_equal(seen, pts[:2])  # a 1.8 m-wide car's near side 0.3 m outside: the limit
    # a 2.5 m-wide truck reaches 0.35 m further towards the road
    wide = Observer(route, SceneConfig(), pts, np.array([0.9, 0.9, 1.25, 1.25, 1.25])).points
    assert np.array_equal(wide, pts[:4])
