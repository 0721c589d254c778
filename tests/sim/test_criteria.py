"""Pass criteria are pure functions of a record (no SUMO)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.criteria import evaluate, evaluate_all

META = {"reason": "time_limit", "vd": 5.0, "vehicle": {"length": 4.5, "rear_overhang": 0.9},
        "objects": [], "stop_lines": []}


def rows(n=101, dt=0.1, **cols):
    t = np.arange(n) * dt
    base = {"t": t, "v": np.full(n, 5.0), "lateral": np.zeros(n), "heading_err": np.zeros(n),
            "s": 20 + 5 * t, "s_front": 23.6 + 5 * t, "clearance": np.full(n, np.inf),
            "collision": np.zeros(n, bool), "offroad": np.zeros(n, bool)}
    base.update({k: np.asarray(v) for k, v in cols.items()})
    return base


def test_follow_lane():
    spec = {"kind": "follow_lane"}
    assert evaluate(rows(), META, spec)["passed"]
    assert not evaluate(rows(lateral=np.full(101, 0.31)), META, spec)["passed"]
    v = np.full(101, 5.0)
    v[:30] = 3.0  # slow only during the first 3 s: allowed
    assert evaluate(rows(v=v), META, spec)["passed"]
    v[30] = 4.4
    assert not evaluate(rows(v=v), META, spec)["passed"]


def test_collision_and_offroad_always_fail():
    c = np.zeros(101, bool)
    c[50] = True
    assert not evaluate(rows(collision=c), META, {"kind": "follow_lane"})["passed"]
    assert not evaluate(rows(offroad=c), META, {"kind": "follow_lane"})["passed"]
    assert not evaluate(rows(), {**META, "reason": "sumo_error: x"}, {"kind": "follow_lane"})["passed"]


def test_lane_change_settles_and_stays():
    lat = np.linspace(3.5, 0.0, 101)  # reaches 0.5 m at ~8.6 s: too late
    assert not evaluate(rows(lateral=lat), META, {"kind": "lane_change"})["passed"]
    lat = np.concatenate((np.linspace(3.5, 0.0, 60), np.zeros(41)))  # ~5.2 s
    r = evaluate(rows(lateral=lat), META, {"kind": "lane_change"})
    assert r["passed"] and r["checks"]["settled_by"]["value"] < 8.0
    lat[90] = 0.6  # leaves the lane again
    assert not evaluate(rows(lateral=lat), META, {"kind": "lane_change"})["passed"]
    he = np.zeros(101)
    he[-1] = math.radians(6)
    assert not evaluate(rows(lateral=np.zeros(101), heading_err=he), META, {"kind": "lane_change"})["passed"]


def test_avoid_objects():
    meta = {**META, "objects": [{"s": 50.0, "length": 5.0}]}
    clear = np.linspace(5, 0.6, 101)
    assert evaluate(rows(clearance=clear), meta, {"kind": "avoid_objects"})["passed"]  # rear ends at ~69 m
    clear[40] = 0.4
    assert not evaluate(rows(clearance=clear), meta, {"kind": "avoid_objects"})["passed"]
    far = {**META, "objects": [{"s": 80.0, "length": 5.0}]}  # never passed
    assert not evaluate(rows(), far, {"kind": "avoid_objects"})["passed"]


def test_recover_heading_reports_reversing():
    v = np.concatenate((np.linspace(0, -2, 30), np.linspace(-2, 4, 71)))
    r = evaluate_all(rows(v=v), META, [{"kind": "recover_heading"}])
    assert r["passed"] and r["reversed"]
    assert not evaluate(rows(v=np.full(101, 2.0)), META, {"kind": "recover_heading"})["passed"]


def test_stop_at_line():
    meta = {**META, "stop_lines": [139.0]}
    sf = np.minimum(120 + np.arange(101) * 0.5, 138.5)
    v = np.concatenate((np.full(50, 3.0), np.zeros(51)))
    assert evaluate(rows(s_front=sf, v=v), meta, {"kind": "stop_at_line"})["passed"]
    assert not evaluate(rows(s_front=sf + 1.0, v=v), meta, {"kind": "stop_at_line"})["passed"]
    assert not evaluate(rows(s_front=sf, v=v + 0.3), meta, {"kind": "stop_at_line"})["passed"]
    with pytest.raises(KeyError):
        evaluate(rows(), META, {"kind": "nope"})
