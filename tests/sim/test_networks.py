"""The shipped networks rebuild from their plain-XML sources and load."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from sim.network import load_network
from sim.scenario import NETWORK_DIR

spec = importlib.util.spec_from_file_location("networks_build", NETWORK_DIR / "build.py")
build = importlib.util.module_from_spec(spec)
spec.loader.exec_module(build)


@pytest.mark.parametrize("name", build.NETWORKS)
def test_rebuild_and_load(tmp_path: Path, name: str):
    import sumolib

    out = build.build(name, tmp_path)
    net = sumolib.net.readNet(str(out))
    shipped = sumolib.net.readNet(str(NETWORK_DIR / f"{name}.net.xml"))
    assert sorted(e.getID() for e in net.getEdges()) == sorted(e.getID() for e in shipped.getEdges())
    for e in net.getEdges():
        assert e.getLaneNumber() >= 2
        assert all(lane.getWidth() == pytest.approx(3.5) for lane in e.getLanes())
    load_network(out)  # our parser accepts it too


def test_network_facts():
    straight = load_network(NETWORK_DIR / "straight.net.xml").route(["S0", "S1"], 1)
    assert straight.length == pytest.approx(400.0, abs=0.1)
    assert np.allclose(straight.left[:, 1], 0.0) and np.allclose(straight.right[:, 1], -10.5)
    curved = load_network(NETWORK_DIR / "curved.net.xml")
    assert len(curved.car_lanes("C1")) == 3
    tl = load_network(NETWORK_DIR / "junction.net.xml").net.getTrafficLights()
    assert [t.getID() for t in tl] == ["J"]
