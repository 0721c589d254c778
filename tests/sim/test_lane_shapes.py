"""The lane geometry we parse with sumolib (:mod:`sim.network`) is the running simulation's, lane for lane.

The observation, the route geometry and the off-road test read lane shapes,
lengths and widths from sumolib's parse of the ``.net.xml`` (it must work
without SUMO running: scenes, training, random starts), while SUMO places
and reports the vehicles on its own copy. This test holds the two equal, to
the bit, on every lane (internal lanes included) of every network of the
tests (``networks/``, ``tests/sim/nets/``) and of the eclipse-sumo wheel's
examples (``tools/game``, ``tools/sumolib/scenario``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim import sumo
from sim.errors import SimError
from sim.network import load_network
from sim.scenario import NETWORK_DIR
from sim.wheel_nets import label, sumo_package_dir, wheel_networks

from .conftest import build_test_net

TEST_NETS = ("chain", "ring", "nocar", "turns")  # tests/sim/nets/<name>.{nod,edg[,con]}.xml


def _networks() -> list:
    shipped = [pytest.param(p, id=f"networks-{p.name}") for p in sorted(NETWORK_DIR.glob("*.net.xml"))]
    tests = [pytest.param(name, id=f"tests-{name}") for name in TEST_NETS]
    root = sumo_package_dir()
    wheel = [pytest.param(p, id=label(p, root)) for p in wheel_networks(root)]
    return shipped + tests + wheel


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Path]:
    """tests/sim/nets/ built by netconvert, as the tests that use them build them."""
    out = tmp_path_factory.mktemp("shape_nets")
    return {name: build_test_net(name, out) for name in TEST_NETS}


@pytest.mark.parametrize("net", _networks())
def test_sumolib_lanes_equal_libsumo_lanes(net, built):
    path = built[net] if isinstance(net, str) else net
    try:
        ours = load_network(path)
    except SimError:  # no passenger lane (rails, nocar): sim.network refuses it, its parse is the same call
        ours = None
    parsed = ours.net if ours is not None else sumo.module("sumolib").net.readNet(str(path), withInternal=True)
    lanes = {lane.getID(): lane for edge in parsed.getEdges(withInternal=True) for lane in edge.getLanes()}
    api = sumo.start(path)
    try:
        ids = api.lane.getIDList()
        assert ids and sorted(ids) == sorted(lanes)
        for lane_id in ids:
            lane = lanes[lane_id]
            shape = np.array(api.lane.getShape(lane_id), dtype=np.float64).reshape(-1, 2)
            assert np.array_equal(np.array(lane.getShape(), dtype=np.float64).reshape(-1, 2), shape), lane_id
            assert lane.getLength() == api.lane.getLength(lane_id), lane_id
            assert lane.getWidth() == api.lane.getWidth(lane_id), lane_id
            if ours is not None:  # what the observation reads: the shape less repeated points
                keep = np.concatenate(([True], np.linalg.norm(np.diff(shape, axis=0), axis=1) > 1e-6))
                assert np.array_equal(ours.lane_shape(lane_id), shape[keep] if len(shape) > 1 else shape), lane_id
    finally:
        sumo.close(api)
