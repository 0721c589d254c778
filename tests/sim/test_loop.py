"""The closed loop in real SUMO with scripted egos (the planner is replaced by a controller)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from sim.loop import BoxChecker, run_episode
from sim.scenario import load_scenario
from tests.sim.conftest import make_scenario


def test_driving_into_a_frozen_vehicle_is_a_collision():
    sc = make_scenario(objects=[{"edge": "S0", "lane": 1, "pos": 40.0}], time_limit=10.0)
    rec = run_episode(sc, None, controller=lambda obs, k: (1.0, 0.0))
    cols = rec.columns()
    assert rec.meta["reason"] == "collision"
    assert cols["collision"][-1] and not cols["collision"][:-1].any()
    # the ego's front bumper reached the vehicle's rear (centre 40 m, length 5 m), not earlier
    front = cols["x"][-1] + 3.6
    assert 37.5 - 0.1 <= front <= 37.5 + 2.0
    assert cols["clearance"][-1] == 0.0 and cols["clearance"][-3] > 0.0


def test_side_swipe_is_a_collision_even_if_sumo_misses_it():
    # ego drifts left into a vehicle standing beside it in the next lane
    sc = make_scenario(ego={"lane": 1, "pos": 30.0, "v0": 1.0}, objects=[{"edge": "S0", "lane": 2, "pos": 37.0}],
                       time_limit=10.0)
    rec = run_episode(sc, None, controller=lambda obs, k: (0.0, 0.3))
    assert rec.meta["reason"] == "collision"
    # measured with SUMO 1.28: SUMO reports no collision here (its check misses lateral overlaps)
    assert "sumo_collision" in rec.rows[-1]


def test_leaving_the_road_is_offroad():
    sc = make_scenario(time_limit=10.0)
    rec = run_episode(sc, None, controller=lambda obs, k: (0.0, 0.5))  # steer left
    cols = rec.columns()
    assert rec.meta["reason"] == "offroad"
    assert cols["offroad_excess"][-1] > 0.3 >= cols["offroad_excess"][-2]
    # the worst corner is ~0.3 m beyond the left boundary (y = 0)
    yaw, x, y = cols["yaw"][-1], cols["x"][-1], cols["y"][-1]
    corners_y = [y + a * math.sin(yaw) + b * math.cos(yaw) for a in (-0.9, 3.6) for b in (-0.9, 0.9)]
    assert 0.3 < max(corners_y) < 0.3 + 0.5


def test_frozen_vehicles_do_not_move_for_400_s(tmp_path):
    objects = [{"edge": "S0", "lane": 0, "pos": 60.0}, {"edge": "S0", "lane": 2, "pos": 120.0},
               {"edge": "S1", "lane": 1, "pos": 30.0}]
    sc = make_scenario(ego={"lane": 1, "pos": 20.0, "v0": 0.0}, vd=0.0, objects=objects, time_limit=400.0)
    fcd = tmp_path / "fcd.xml"
    rec = run_episode(sc, None, controller=lambda obs, k: (0.0, 0.0), fcd_file=fcd)
    assert rec.meta["reason"] == "time_limit" and rec.columns()["t"][-1] == pytest.approx(400.0)
    steps = ET.parse(fcd).getroot().findall("timestep")
    first = {v.get("id"): (float(v.get("x")), float(v.get("y"))) for v in steps[0].findall("vehicle")}
    last = {v.get("id"): (float(v.get("x")), float(v.get("y"))) for v in steps[-1].findall("vehicle")}
    assert float(steps[-1].get("time")) >= 400.0
    for vid in ("obj0", "obj1", "obj2"):
        assert last[vid] == pytest.approx(first[vid], abs=1e-6)
    # and they stand where the scenario put them (box centre = pos, SUMO reports the front bumper)
    assert first["obj0"] == pytest.approx((62.5, -8.75), abs=1e-3)
    assert first["obj2"] == pytest.approx((232.5, -5.25), abs=1e-3)


def test_red_light_becomes_a_row_of_objects_at_the_stop_line():
    seen = []

    def controller(obs, k):
        seen.append(obs)
        return (0.0, 0.0)

    sc = load_scenario("red_light_stop")
    run_episode(sc, None, controller=controller, max_steps=3)
    obs = seen[0]
    assert obs.stop is not None and obs.scene.state[0, 2] == 0.0  # vd = 0 while red
    pts = obs.scene.objects[0][obs.scene.object_mask[0]].numpy().astype(float)
    c, s = math.cos(obs.frame_yaw), math.sin(obs.frame_yaw)
    world = pts @ np.array(((c, s), (-s, c))) + obs.origin
    assert world[:, 0] == pytest.approx(-11.0, abs=1e-3)  # the stop line: end of the W2J lanes
    ys = np.sort(world[:, 1])
    assert ys[0] == pytest.approx(-6.5, abs=1e-3) and ys[-1] <= -0.5 + 1e-3  # across both lanes
    assert np.diff(ys) == pytest.approx(1.5)
    assert len(ys) == 5


def test_red_light_far_ahead_waits_until_a_stop_needs_it_then_stays():
    import dataclasses

    from sim.observe import STOP_DECEL, STOP_LOOKAHEAD

    seen = []

    def controller(obs, k):  # accelerate until the light is shown, then brake hard to a standstill
        seen.append(obs)
        v = float(obs.scene.state[0, 0])
        return (1.0, 0.0) if all(o.stop is None for o in seen) else (-min(1.0, v / 0.3), 0.0)

    sc = load_scenario("red_light_stop")
    sc = dataclasses.replace(sc, ego_pos=5.0, v0=4.0, vd=8.0, time_limit=25.0)
    rec = run_episode(sc, None, controller=controller)
    cols = rec.columns()
    line_x = -11.0  # the stop line; distances are from the rear axle, as in the view rule
    shown = np.array([o.stop is not None for o in seen])
    first = int(np.argmax(shown))
    assert 0 < first and shown[first:].all()  # hidden at first, then kept while braking to a stop
    assert not any(float(o.scene.object_mask.sum()) for o in seen[:first])
    assert all(float(o.scene.state[0, 2]) == 8.0 for o in seen[:first])  # vd untouched by a far light
    assert all(float(o.scene.state[0, 2]) == 0.0 for o in seen[first:])
    # step k decides from its speed and the arc length of step k - 1 (the loop's projection hint)
    def needs(k):
        return line_x - cols["x"][k - 1] <= cols["v"][k] ** 2 / (2 * STOP_DECEL) + STOP_LOOKAHEAD
    assert needs(first) and not needs(first - 1)
    assert cols["v"][-1] == pytest.approx(0.0, abs=0.05) and cols["x"][-1] + 3.6 < line_x  # stopped short


def test_green_light_gives_no_row():
    seen = []
    sc = load_scenario("red_light_stop")
    import dataclasses

    from sim.scenario import SignalSpec

    sc = dataclasses.replace(sc, signals=(SignalSpec("J", "green"),), vd=6.0)
    run_episode(sc, None, controller=lambda obs, k: seen.append(obs) or (0.0, 0.0), max_steps=2)
    assert seen[0].stop is None and not seen[0].scene.object_mask.any()
    assert float(seen[0].scene.state[0, 2]) == 6.0


def test_scene_is_in_the_ego_frame_on_a_curve():
    seen = []
    sc = load_scenario("lane_change_slow")
    run_episode(sc, None, controller=lambda obs, k: seen.append(obs) or (0.0, 0.1), max_steps=40)
    for obs in seen:
        cl = obs.scene.centerline[0].numpy()
        # the centerline passes beside the origin at the reported lateral offset, heading along +x
        i = int(np.argmin(np.abs(cl[:, 0])))
        assert cl[i, 1] == pytest.approx(-obs.lateral, abs=0.05)
        d = cl[i + 1] - cl[i]
        assert abs(math.atan2(d[1], d[0])) < 0.05
        assert (obs.scene.left[0, :, 1] > obs.scene.right[0, :, 1]).all()


def test_box_checker_bound_matches_planner_geometry():
    boxes = np.array([[10.0, 0.0, 0.0, 5.0, 1.8], [0.0, 3.5, 0.3, 5.0, 1.8]])
    chk = BoxChecker(boxes, 4.5, 1.8)
    hit, d, j = chk.check(0.0, 0.0, 0.0)
    assert not hit and j == 1 and 0 < d < 1.7
    hit, d, j = chk.check(6.0, 0.0, 0.0)
    assert hit and d == 0.0 and j == 0


@pytest.mark.parametrize("h", [0.0, 5.0])
@pytest.mark.parametrize("name,steps", [("lane_change_slow", 60), ("right_to_left_avoid_objects", 5),
                                        ("red_light_stop", 3)])
def test_fast_observation_matches_the_reference_scene_constructor(name, steps, h):
    """The loop's cached, numpy observation equals planner.scene.Scene.from_polylines on the raw geometry
    (with ``center_smoothing`` h: the centerline is the mean of three such samplings, h further and nearer)."""
    import torch

    from planner.config import PlannerConfig
    from planner.scene import BACK, Scene
    from sim.network import load_network
    from sim.observe import ObserveConfig, stop_row, vehicle_points

    seen = []
    sc = load_scenario(name)
    pcfg = PlannerConfig()
    rec = run_episode(sc, None, pcfg, controller=lambda obs, k: seen.append(obs) or (0.0, 0.05), max_steps=steps,
                      observe=ObserveConfig(center_smoothing=h))
    assert rec.meta["observe_config"] == {"center_smoothing": h, "blocked_decel": 2.0}
    route = load_network(sc.network).route(sc.route, sc.target_lane)
    cfg = pcfg.scene
    boxes = np.array([[o["x"], o["y"], o["yaw"], o["length"], o["width"]] for o in rec.meta["objects"]]).reshape(-1, 5)
    for obs in seen[:: max(1, len(seen) // 4)]:
        c, s = math.cos(obs.frame_yaw), math.sin(obs.frame_yaw)
        rot = np.array(((c, -s), (s, c)))
        local = [(p - obs.origin) @ rot for p in (route.center, route.left, route.right)]
        pts = vehicle_points(boxes[:, :2], boxes[:, 2], boxes[:, 3]) if len(boxes) else np.zeros((0, 2))
        if obs.stop is not None:
            pts = np.concatenate((pts, stop_row(obs.stop)))

        def ref_scene(back):
            return Scene.from_polylines(obs.scene.state[0].tolist(), *local, objects=(pts - obs.origin) @ rot,
                                        n=cfg.n_points, spacing=cfg.spacing, k=cfg.k_objects, back=back)

        ref = ref_scene(BACK)
        center = (ref.centerline + ref_scene(BACK + h).centerline + ref_scene(BACK - h).centerline) / 3 \
            if h > 0 else ref.centerline
        assert torch.allclose(obs.scene.centerline, center, atol=0.02)
        for key in ("left", "right"):
            assert torch.allclose(getattr(obs.scene, key), getattr(ref, key), atol=0.02), key
        assert torch.equal(obs.scene.object_mask, ref.object_mask)
        assert torch.allclose(obs.scene.objects, ref.objects, atol=1e-3)
