"""Moving traffic (issue 43 item 5): SUMO's drivers keep driving the other vehicles, the ego among them.

Real SUMO on the straight road and on tests/sim/nets/ring; short episodes."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner.config import PlannerConfig
from sim import cli_episode
from sim.errors import SimError
from sim.loop import run_episode
from sim.metrics import collision_by
from sim.observe import vehicle_points
from sim.random_episode import RandomEpisodeConfig, random_scenario
from sim.record import load_record, save_episode
from sim.scenario import NETWORK_DIR

from .conftest import build_test_net, make_scenario

# behind the ego (standing in lane 1 at 100 m) at 10 m/s, and beside it in lane 0 at 8 m/s
TRAFFIC = [{"edge": "S0", "lane": 1, "pos": 40.0, "speed": 10.0, "route": ["S0", "S1"]},
           {"edge": "S0", "lane": 0, "pos": 30.0, "speed": 8.0, "route": ["S0", "S1"]}]


def _standing_ego(traffic: str, seen: list | None = None, time_limit: float = 8.0):
    # frozen: the objects as a scenario file gives them (no speed, no route)
    objects = TRAFFIC if traffic == "moving" else [{k: o[k] for k in ("edge", "lane", "pos")} for o in TRAFFIC]
    sc = make_scenario(ego={"lane": 1, "pos": 100.0, "v0": 0.0}, vd=0.0, objects=objects, time_limit=time_limit,
                       traffic=traffic)

    def still(obs, k):
        if seen is not None:  # the scene's valid object points, back in the world frame
            sc_ = obs.scene
            local = sc_.objects[0][sc_.object_mask[0]].numpy().astype(np.float64)
            c, s = math.cos(obs.frame_yaw), math.sin(obs.frame_yaw)
            seen.append(local @ np.array(((c, s), (-s, c))) + obs.origin)
        return 0.0, 0.0

    return run_episode(sc, None, controller=still)


def test_moving_traffic_drives_on_and_the_observation_follows_it():
    seen: list = []
    rec = _standing_ego("moving", seen)
    t = np.array(rec.traffic)
    assert rec.meta["reason"] == "time_limit" and len(seen) == len(rec.rows) - 1
    for obj in (0, 1):
        x = t[t[:, 1] == obj][:, 2]
        assert x[-1] - x[0] > 50.0  # driven on over the 8 s
    # each step's scene holds the vehicles' object points where they are at that step
    for k in (0, 40, 79):
        boxes = t[t[:, 0] == k][:, 2:7]
        pts = vehicle_points(boxes[:, :2], boxes[:, 2], boxes[:, 3])
        got = seen[k]
        assert len(got) == len(pts)
        assert np.abs(got[:, None] - pts[None]).sum(-1).min(1).max() < 1e-3  # float32 in the Scene
    assert np.abs(seen[0] - seen[40]).max() > 20.0
    assert rec.meta["objects_end"][0]["x"] == pytest.approx(t[t[:, 0] == t[:, 0].max()][0, 2])  # the last step


def test_sumo_drivers_see_the_ego():
    """The car behind the standing ego (10 m/s, 60 m back) brakes or changes lanes: it never runs into it,
    which it would were the ego not a vehicle to SUMO's drivers (our box test would flag that)."""
    rec = _standing_ego("moving", time_limit=12.0)
    cols = rec.columns()
    assert not cols["collision"].any() and cols["clearance"].min() > 0.5
    t = np.array(rec.traffic)
    follower = t[t[:, 1] == 0]
    passed = follower[follower[:, 2] > 105.0]  # ahead of the ego's box: only in another lane
    assert len(passed) == 0 or np.all(np.abs(passed[:, 3] - cols["y"][0]) > 2.0)


def test_frozen_traffic_stands_and_its_record_is_as_before(tmp_path: Path):
    seen: list = []
    rec = _standing_ego("frozen", seen)
    assert rec.traffic == [] and "objects_end" not in rec.meta
    assert all(np.array_equal(s, seen[0]) for s in seen)
    assert "traffic" not in rec.meta["scenario"]
    assert all("speed" not in o and "route" not in o for o in rec.meta["scenario"]["objects"])
    m = save_episode(rec, tmp_path, plot=False)
    assert not (tmp_path / "traffic.csv").exists() and "collision_by" not in m and "traffic" not in m


def test_moving_record_round_trip(tmp_path: Path):
    rec = _standing_ego("moving", time_limit=3.0)
    m = save_episode(rec, tmp_path, plot=False)
    assert m["traffic"] == "moving" and m["collision_by"] is None and not m["collision"]
    rows, meta, _ = load_record(tmp_path)
    assert meta["_traffic"].shape == (len(rec.traffic), 8)
    assert json.loads((tmp_path / "config.json").read_text())["scenario"]["traffic"] == "moving"
    from sim.record import compute_metrics
    assert compute_metrics(rows, meta) == json.loads((tmp_path / "metrics.json").read_text())


def _collision_record(ego_yaw: float, other: tuple) -> tuple[dict, dict]:
    """One colliding step: the ego's rear axle at the origin (4.5 x 1.8 m, 1 m rear overhang), ``other``
    a box (cx, cy, yaw, length, width) it overlaps."""
    rows = {"step": np.array([0.0]), "x": np.array([0.0]), "y": np.array([0.0]), "yaw": np.array([ego_yaw]),
            "collision": np.array([True]), "nearest": np.array([0.0])}
    meta = {"vehicle": {"length": 4.5, "width": 1.8, "rear_overhang": 1.0},
            "scenario": {"traffic": "moving"}, "_traffic": np.array([[0, 0, *other, 5.0]])}
    return rows, meta


def test_collision_by_names_the_front_that_made_contact():
    # the ego's front (x = 3.5 m) into the other's rear: the ego ran into it
    assert collision_by(*_collision_record(0.0, (5.9, 0.0, 0.0, 5.0, 1.8))) == "ego"
    # the other's front into the ego's left side (the other heading -y, its front at y = 0.7)
    assert collision_by(*_collision_record(0.0, (1.5, 3.2, -math.pi / 2, 5.0, 1.8))) == "other"
    # the other's front into the ego's rear
    assert collision_by(*_collision_record(0.0, (-3.4, 0.0, 0.0, 5.0, 1.8))) == "other"
    rows, meta = _collision_record(0.0, (5.9, 0.0, 0.0, 5.0, 1.8))
    rows["collision"] = np.array([False])
    assert collision_by(rows, meta) is None


@pytest.fixture(scope="module")
def ring(tmp_path_factory) -> Path:
    return build_test_net("ring", tmp_path_factory.mktemp("ring"))


def test_random_episode_same_start_frozen_or_moving(ring: Path):
    cfg = PlannerConfig()
    frozen = random_scenario(ring, 4, cfg, RandomEpisodeConfig(time_limit=4.0, warmup=20.0))
    moving = random_scenario(ring, 4, cfg, RandomEpisodeConfig(time_limit=4.0, warmup=20.0, traffic="moving"))
    assert frozen.traffic == "frozen" and moving.traffic == "moving" and len(frozen.objects) >= 3
    assert (frozen.route, frozen.ego_pos) == (moving.route, moving.ego_pos)
    assert [(o.edge, o.lane, o.pos) for o in frozen.objects] == [(o.edge, o.lane, o.pos) for o in moving.objects]
    assert all(o.speed is None and o.route is None for o in frozen.objects)
    assert all(o.route[0] == o.edge for o in moving.objects) and any(o.speed > 1.0 for o in moving.objects)
    rec = run_episode(moving, None, controller=lambda obs, k: (0.0, 0.0), drop_uninsertable=True)
    t = np.array(rec.traffic)
    first, last = t[t[:, 0] == 0], t[t[:, 0] == t[:, 0].max()]
    common = np.intersect1d(first[:, 1], last[:, 1])
    moved = [np.hypot(*(last[last[:, 1] == i][0, 2:4] - first[first[:, 1] == i][0, 2:4])) for i in common]
    assert max(moved) > 10.0


def _args(**over) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    cli_episode.register(p.add_subparsers(dest="cmd"))
    return p.parse_args(over.pop("argv"))


def test_traffic_option_is_for_random_episodes_only():
    with pytest.raises(SimError, match="random episodes only"):
        cli_episode.cmd_episode(_args(argv=["episode", "--scenario", "follow_lane", "--traffic", "moving"]))
    with pytest.raises(SimError, match="random episodes only"):
        cli_episode.cmd_evaluate(_args(argv=["evaluate", "--traffic", "moving"]))
    assert _args(argv=["episode", "--scenario", "follow_lane"]).traffic == "frozen"


def test_resume_reads_a_batch_from_before_the_traffic_option(tmp_path: Path):
    from sim.evaluate import BatchOptions, _batch_doc, _prepare, random_specs

    specs = random_specs([str(NETWORK_DIR / "junction.net.xml")], 1, 0)
    doc = json.loads(json.dumps(_batch_doc(specs, ["lattice"], BatchOptions())))
    old = json.loads(json.dumps(doc))
    del old["options"]["traffic"]
    (tmp_path / "batch.json").write_text(json.dumps(old))
    _prepare(tmp_path, doc, resume=True, overwrite=False, log=lambda m: None)  # the same batch: frozen
    with pytest.raises(SimError, match="same batch"):
        _prepare(tmp_path, _batch_doc(specs, ["lattice"], BatchOptions(traffic="moving")), resume=True,
                 overwrite=False, log=lambda m: None)


def test_extrapolated_points_move_each_car_ahead_at_constant_velocity_and_keep_clear_of_the_ego():
    from planner.config import VehicleConfig
    from sim.loop import EXTRAPOLATE_AHEAD, extrapolated_points, object_points

    veh = VehicleConfig()
    # ahead and driving away at 5 m/s; behind and closing at 10 m/s; ahead and oncoming at 10 m/s
    boxes = np.array([[20.0, 0.0, 0.0, 4.5, 1.8], [-20.0, 0.0, 0.0, 4.5, 1.8], [15.0, 3.5, math.pi, 4.5, 2.0]])
    speeds = np.array([5.0, 10.0, 10.0])
    pts, half = extrapolated_points(boxes, speeds, (0.0, 0.0, 0.0, 3.0), 6.0, veh)
    now, _ = object_points(boxes)
    assert np.array_equal(pts[:9], now)                        # where they are now comes first, all of them
    more = pts[9:]
    away = more[np.abs(more[:, 1]) < 1e-9]
    assert np.allclose(np.sort(np.unique(away[:, 0].round(6)))[1::3], 20.0 + 5.0 * np.arange(1, 7))  # centres
    assert not (more[:, 0] < 0).any()                          # the car behind is not extrapolated onto the ego
    oncoming = more[np.abs(more[:, 1] - 3.5) < 1e-9]
    assert oncoming[:, 0].min() > veh.front_offset + EXTRAPOLATE_AHEAD and len(oncoming) < 6 * 3
    assert np.all(half[9:][np.abs(more[:, 1] - 3.5) < 1e-9] == 1.0)   # each moved point keeps its car's half width
    # nothing ahead: the points of now alone
    alone, _ = extrapolated_points(boxes[1:2], speeds[1:2], (0.0, 0.0, 0.0, 3.0), 6.0, veh)
    assert np.array_equal(alone, now[3:6])


def test_extrapolated_traffic_drives_as_moving_and_the_planner_sees_where_the_car_ahead_goes(tmp_path: Path):
    car = [{"edge": "S0", "lane": 1, "pos": 130.0, "speed": 5.0, "route": ["S0", "S1"]}]
    runs = {}
    for traffic in ("moving", "extrapolated"):
        seen: list = []
        sc = make_scenario(ego={"lane": 1, "pos": 100.0, "v0": 0.0}, vd=0.0, objects=car, time_limit=2.0,
                           traffic=traffic)

        def still(obs, k, seen=seen):
            s = obs.scene
            local = s.objects[0][s.object_mask[0]].numpy().astype(np.float64)
            c, sn = math.cos(obs.frame_yaw), math.sin(obs.frame_yaw)
            seen.append(local @ np.array(((c, sn), (-sn, c))) + obs.origin)
            return 0.0, 0.0

        runs[traffic] = (run_episode(sc, None, controller=still), seen)
    (moving, seen_m), (extra, seen_x) = runs["moving"], runs["extrapolated"]
    assert np.array_equal(np.array(moving.traffic), np.array(extra.traffic))   # SUMO drives the car the same
    ego_x = moving.rows[0]["x"]
    assert len(seen_m[0]) == 3 and len(seen_x[0]) > 3
    _, _, car_x, _, _, length, _, v = np.array(moving.traffic)[0]
    # up to 6 s on at its speed then (the Scene keeps its 20 nearest points)
    assert 5 * v < seen_x[0][:, 0].max() - car_x <= 6 * v + length / 2 + 1e-3 and seen_x[0][:, 0].min() > ego_x
    m = save_episode(extra, tmp_path, plot=False)
    assert m["traffic"] == "extrapolated" and (tmp_path / "traffic.csv").is_file()


def test_a_car_closing_from_behind_starts_no_faster_than_it_can_slow_to_the_egos_speed():
    from sim.network import load_network
    from sim.random_episode import CLOSING_DECEL, CLOSING_MARGIN, CLOSING_REACTION, _no_closing_start

    cfg = PlannerConfig()
    net = load_network(NETWORK_DIR / "straight.net.xml")
    car = {"length": 5.0, "width": 1.8, "route": ["S0", "S1"]}
    objects = [{**car, "edge": "S0", "lane": 1, "pos": 80.0, "speed": 15.0},    # 20 m behind, closing
               {**car, "edge": "S0", "lane": 1, "pos": 20.0, "speed": 15.0},    # 80 m behind: time to slow
               {**car, "edge": "S0", "lane": 0, "pos": 80.0, "speed": 15.0},    # beside, in the next lane
               {**car, "edge": "S0", "lane": 1, "pos": 130.0, "speed": 15.0},   # ahead
               {**car, "edge": "S0", "lane": 1, "pos": 90.0, "speed": 4.0}]     # behind, slower than the ego
    out = _no_closing_start(net, net.route(("S0", "S1"), 1), objects, "S0", 1, 100.0, 5.0, cfg)
    assert [(o["edge"], o["lane"], o["pos"]) for o in out] == [(o["edge"], o["lane"], o["pos"]) for o in objects]
    gap = (100.0 - cfg.vehicle.rear_overhang) - (80.0 + 2.5) - CLOSING_MARGIN      # its front to our rear, less
    x = out[0]["speed"] - 5.0
    assert 0 < x < 10.0 and x * CLOSING_REACTION + x * x / (2 * CLOSING_DECEL) == pytest.approx(gap)
    assert [o["speed"] for o in out[1:]] == [15.0, 15.0, 15.0, 4.0]
    frozen = random_scenario(NETWORK_DIR / "straight.net.xml", 4, cfg, RandomEpisodeConfig(time_limit=2.0,
                                                                                           warmup=20.0))
    assert all(o.speed is None for o in frozen.objects)                         # frozen: nothing to calm
