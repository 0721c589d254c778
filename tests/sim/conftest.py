"""Shared fixtures for the SUMO-side tests (real SUMO, no mocks)."""

from __future__ import annotations

import pytest
import torch

from sim.scenario import NETWORK_DIR, from_dict


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def make_scenario(**over):
    """A scenario on the straight road (ego middle lane at 20 m), with fields overridden."""
    data = {"name": "test", "network": str(NETWORK_DIR / "straight.net.xml"), "route": ["S0", "S1"],
            "target_lane": 1, "ego": {"lane": 1, "pos": 20.0, "v0": 5.0, "h0_deg": 0.0}, "vd": 5.0,
            "objects": [], "time_limit": 5.0, "criterion": {"kind": "follow_lane", "after": 0.5}}
    data.update(over)
    return from_dict(data, name=data["name"])
