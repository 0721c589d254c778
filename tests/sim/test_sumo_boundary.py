"""SUMO boundary facts (SPEC section 3), measured in real SUMO."""

from __future__ import annotations

import math

import pytest

from sim import sumo
from sim.errors import SimError
from sim.backend import from_sumo_pose, to_sumo_pose
from sim.scenario import NETWORK_DIR

FRONT = 3.6  # rear axle to front bumper of the default ego [m]


@pytest.fixture
def api():
    api = sumo.start(NETWORK_DIR / "straight.net.xml")
    api.route.add("r", ["S0", "S1"])
    api.vehicletype.copy("DEFAULT_VEHTYPE", "ego")
    api.vehicletype.setLength("ego", 4.5)
    api.vehicle.add("ego", "r", typeID="ego", depart="now", departLane="1", departPos="20", departSpeed="0")
    api.simulationStep()
    yield api
    sumo.close(api)


def test_sumo_home_is_found_without_user_setup():
    home = sumo.sumo_home()
    assert home and sumo.binary("sumo").startswith(home)


def test_get_position_is_the_front_bumper(api):
    assert api.vehicle.getPosition("ego") == pytest.approx((20.0, -5.25))  # departPos is the front bumper
    assert api.vehicle.getAngle("ego") == pytest.approx(90.0)  # east = 90 deg (0 = north, clockwise)


@pytest.mark.parametrize("x,y,yaw", [(30.0, -5.25, 0.0), (35.0, -4.1, 0.5), (40.0, -6.0, -0.9),
                                     (45.0, -3.0, 2.8), (50.0, -7.0, -2.5), (55.0, -5.0, math.pi / 2)])
def test_pose_round_trip_through_move_to_xy(api, x, y, yaw):
    xf, yf, ang = to_sumo_pose(x, y, yaw, FRONT)
    api.vehicle.moveToXY("ego", "S0", 1, xf, yf, ang, keepRoute=2)
    api.simulationStep()
    gx, gy = api.vehicle.getPosition("ego")
    rx, ry, ryaw = from_sumo_pose(gx, gy, api.vehicle.getAngle("ego"), FRONT)
    assert (rx, ry) == pytest.approx((x, y), abs=1e-6)  # keepRoute=2 keeps the exact pose, off-centre too
    assert math.remainder(ryaw - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)


def test_keep_route_1_snaps_to_the_lane_centre(api):
    xf, yf, ang = to_sumo_pose(30.0, -4.5, 0.0, FRONT)
    api.vehicle.moveToXY("ego", "S0", 1, xf, yf, ang, keepRoute=1)
    api.simulationStep()
    assert api.vehicle.getPosition("ego")[1] == pytest.approx(-5.25)


def test_move_applies_at_the_next_step_and_previous_speed_is_reported(api):
    api.vehicle.setSpeedMode("ego", 0)
    xf, yf, ang = to_sumo_pose(30.0, -5.0, 0.0, FRONT)
    api.vehicle.moveToXY("ego", "S0", 1, xf, yf, ang, keepRoute=2)
    assert api.vehicle.getPosition("ego")[0] == pytest.approx(20.0)  # not yet
    api.simulationStep()
    assert api.vehicle.getPosition("ego")[0] == pytest.approx(xf)
    # reported speed is displacement per step, capped at the lane limit
    assert api.vehicle.getSpeed("ego") <= 13.89 * 1.2 + 1e-6
    api.vehicle.setPreviousSpeed("ego", 4.2)
    assert api.vehicle.getSpeed("ego") == pytest.approx(4.2)


def test_sumo_failing_to_start_is_one_clear_error(tmp_path):
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge id='x'/></net>")  # XML, but not a usable network
    with pytest.raises(SimError, match="SUMO failed to start") as e:
        sumo.start(bad)
    assert "\n" not in str(e.value)
