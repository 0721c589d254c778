"""What SUMO's collision flag (``sumo_collision``, ``sumo_collision_steps``) counts, in real SUMO.

SUMO's collision check (no sublane model) is lane-based: two vehicles that
SUMO has on the same lane collide when their extents along the lane overlap,
whatever their lateral positions, and it reports that once, at the step the
overlap begins. So an ego that passes a frozen car beside it on the lane
SUMO maps it to -- a wide lane here; on spreewaldring's ramps and merges,
where ``moveToXY`` maps the ego onto the lane of a car 3-6 m beside it --
gets one ``sumo_collision`` step in a collision-free episode. Our
oriented-box check (``collision``) is the one that ends episodes and scores
them; SUMO's flag is a cross-check only (README, "Metrics").
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from sim.loop import run_episode
from sim.record import compute_metrics
from sim.scenario import from_dict
from sim.sumo import binary

NETS = Path(__file__).parent / "nets"
CAR_REAR = 57.5  # [m] the frozen car's centre 60 m along the lane, 5 m long
FRONT = 3.6  # [m] the ego's front bumper ahead of its rear axle


@pytest.fixture(scope="module")
def wide(tmp_path_factory) -> Path:
    """tests/sim/nets/wide.*: one straight 200 m lane, 8 m wide."""
    path = tmp_path_factory.mktemp("wide") / "wide.net.xml"
    subprocess.run([binary("netconvert"), "--node-files", str(NETS / "wide.nod.xml"), "--edge-files",
                    str(NETS / "wide.edg.xml"), "--output-file", str(path), "--no-warnings", "true"],
                   check=True, capture_output=True)
    return path


def _drive_past(net: Path, lateral: float):
    """The ego at 5 m/s straight along the lane, ``lateral`` [m] off its centre, a frozen car on the centre."""
    sc = from_dict({"name": "wide", "network": str(net), "route": ["W"], "target_lane": 0,
                    "ego": {"lane": 0, "pos": 20.0, "lateral": lateral, "v0": 5.0}, "vd": 5.0,
                    "objects": [{"edge": "W", "lane": 0, "pos": 60.0}], "time_limit": 12.0,
                    "criterion": {"kind": "progress"}}, name="wide")
    rec = run_episode(sc, None, controller=lambda obs, k: (0.0, 0.0))
    return rec, rec.columns()


def test_passing_a_car_on_the_same_lane_is_one_sumo_collision_step_and_no_collision(wide):
    rec, cols = _drive_past(wide, 2.6)  # 0.8 m of clear road between the two boxes
    front = cols["x"] + FRONT
    assert rec.meta["reason"] == "time_limit" and front[-1] > 60.0 + 2.5 + 4.5  # drove past the car
    assert not cols["collision"].any() and cols["clearance"].min() == pytest.approx(0.8, abs=1e-6)
    hit = np.nonzero(cols["sumo_collision"])[0]
    # one step: where the ego's front enters the car's extent along the lane, not the 2 s of overlap after it
    assert len(hit) == 1 and rec.meta["sumo_collisions"] == 1
    assert front[hit[0] - 1] < CAR_REAR <= front[hit[0]]
    m = compute_metrics(cols, rec.meta)
    assert m["sumo_collision_steps"] == 1 and not m["collision"] and m["passed"]


def test_a_real_contact_is_flagged_by_both_at_the_same_step(wide):
    rec, cols = _drive_past(wide, 0.0)
    assert rec.meta["reason"] == "collision"
    assert np.array_equal(np.nonzero(cols["sumo_collision"])[0], [len(cols["t"]) - 1])
    assert cols["collision"][-1] and not cols["collision"][:-1].any()
