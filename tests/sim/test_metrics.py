"""Episode metrics on hand-made records with hand-computed answers, and once on a real SUMO episode."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim import metrics
from sim.metrics import (comfort, episode_metrics, executed_cost, executed_cost_terms, mean_ci, min_ttc,
                         nuplan_score, progress, savgol, t975, time_to_collision, wilson_ci)

DT = 0.1
FRONT = 3.6  # rear axle to front bumper: length 4.5 - rear overhang 0.9
COST = {"alpha": 15.0, "beta": 9.0, "gamma": 11.0, "mu": 100.0, "rho": 30.0, "collision_radius": 5.0,
        "collision_scale": 1.0, "boundary_margin": 0.25}


def drive(v, yaw_rate=0.0, vd=5.0, time_limit=10.0, route_length=1000.0, objects=(), **cols):
    """``(rows, meta)`` of a drive from the origin along +x with speeds ``v (S,)`` [m/s] (Euler, as the loop)."""
    v = np.asarray(v, dtype=float)
    n = len(v)
    yaw = np.arange(n) * DT * yaw_rate
    x, y = np.zeros(n), np.zeros(n)
    for k in range(n - 1):
        x[k + 1] = x[k] + v[k] * DT * math.cos(yaw[k])
        y[k + 1] = y[k] + v[k] * DT * math.sin(yaw[k])
    rows = {"t": np.arange(n) * DT, "x": x, "y": y, "yaw": (yaw + math.pi) % (2 * math.pi) - math.pi, "v": v,
            "vd": np.full(n, vd), "s": x.copy(), "s_front": x + FRONT, "lateral": np.zeros(n),
            "heading_err": np.zeros(n), "clearance": np.full(n, np.inf), "collision": np.zeros(n, bool),
            "offroad": np.zeros(n, bool), "offroad_excess": np.full(n, -1.0), "red": np.zeros(n, bool),
            "stop_s": np.full(n, np.nan)}
    rows.update({k: np.asarray(c) for k, c in cols.items()})
    meta = {"vd": vd, "step_length": DT, "scenario": {"name": "t", "time_limit": time_limit, "vd": vd},
            "vehicle": {"length": 4.5, "width": 1.8, "rear_overhang": 0.9, "wheelbase": 2.7},
            "objects": [dict(o) for o in objects], "route": {"length": route_length},
            "planner_config": {"cost": dict(COST)}}
    return rows, meta


def box(x, y=0.0, length=5.0, width=1.8):
    return {"x": x, "y": y, "yaw": 0.0, "length": length, "width": width, "s": x, "lateral": y}


def straight(n=101, speed=5.0, **kw):
    return drive(np.full(n, speed), **kw)


# ---- the whole score --------------------------------------------------------------------------
def test_straight_drive_at_the_desired_speed_scores_100():
    rows, meta = straight()  # 10 s at 5 m/s: 50 m of the 50 m an ideal driver makes
    r = nuplan_score(rows, meta)
    assert r["progress_m"] == pytest.approx(50.0) and r["progress_ref_m"] == pytest.approx(50.0)
    assert r["progress_ratio"] == pytest.approx(1.0)
    assert r["score_multipliers"] == {"no_collision": 1.0, "drivable_area": 1.0, "driving_direction": 1.0,
                                      "making_progress": 1.0}
    assert r["score_terms"] == pytest.approx({"progress": 1.0, "ttc": 1.0, "speed_limit": 1.0, "comfort": 1.0})
    assert r["score"] == pytest.approx(100.0)
    assert r["min_ttc_s"] is None and r["speed_over_limit_mean"] == 0.0
    assert all(abs(v) < 1e-9 for v in r["comfort"].values()) and r["jerk_p95"] == pytest.approx(0.0, abs=1e-9)


def test_collision_and_offroad_zero_the_score():
    for col in ("collision", "offroad"):
        flag = np.zeros(101, bool)
        flag[-1] = True
        rows, meta = straight(**{col: flag})
        r = nuplan_score(rows, meta)
        key = {"collision": "no_collision", "offroad": "drivable_area"}[col]
        assert r["score_multipliers"][key] == 0.0 and r["score"] == 0.0
        assert sum(r["score_multipliers"].values()) == 3.0  # the other multipliers are untouched


def _from_vd(v_after, n=101, vd=5.0):
    """Speeds starting at ``vd`` and then ``v_after`` (a start above vd raises the limit, see below)."""
    v = np.full(n, float(v_after))
    v[0] = vd
    return drive(v, vd=vd)


def test_speeding_lowers_the_speed_term_as_nuplan():
    rows, meta = _from_vd(7.0)  # 2 m/s over vd = 5 from the second step on
    r = nuplan_score(rows, meta)
    expected = 1 - 2.0 * 100 / 101 / 2.23
    assert r["speed_over_limit_mean"] == pytest.approx(200 / 101)
    assert r["score_terms"]["speed_limit"] == pytest.approx(expected)
    # half the time 2 m/s over: half the violation
    v = np.where((np.arange(101) < 50) & (np.arange(101) > 0), 7.0, 5.0)
    rows, meta = drive(v)
    assert nuplan_score(rows, meta)["score_terms"]["speed_limit"] == pytest.approx(1 - 49 * 2.0 / 101 / 2.23)
    # 3 m/s over is beyond nuPlan's 2.23 m/s scale: clipped at 0; reversing that fast counts as well
    assert nuplan_score(*_from_vd(8.0))["score_terms"]["speed_limit"] == 0.0
    assert nuplan_score(*_from_vd(-8.0))["score_terms"]["speed_limit"] == 0.0
    # a start already above vd is the scenario's: the limit is the initial speed
    assert nuplan_score(*straight(speed=7.0))["score_terms"]["speed_limit"] == 1.0
    v = np.linspace(10.0, 3.0, 101)  # lane_change_slow: 10 m/s for vd 3, braking
    assert nuplan_score(*drive(v, vd=3.0))["score_terms"]["speed_limit"] == 1.0


# ---- progress ---------------------------------------------------------------------------------
def test_progress_reference_is_the_ideal_drivers():
    rows, meta = straight(n=21, speed=2.0)  # 4 m in 2 s
    assert progress(rows, meta) == pytest.approx((4.0, 50.0, 0.08))  # vd * time_limit = 5 * 10
    # a short route: up to 1 m before its end, from the front bumper's start (3.6 m)
    _, ref, _ = progress(*straight(n=21, speed=2.0, route_length=30.0))
    assert ref == pytest.approx(30.0 - 3.6 - 1.0)
    # a red light at the last step: up to its stop line
    red = np.zeros(21, bool)
    red[-1] = True
    _, ref, _ = progress(*straight(n=21, speed=2.0, red=red, stop_s=np.full(21, 20.0)))
    assert ref == pytest.approx(20.0 - 3.6)
    # no red at the last step: the stop line does not limit
    red = np.zeros(21, bool)
    red[3] = True
    assert progress(*straight(n=21, speed=2.0, red=red, stop_s=np.full(21, 20.0)))[1] == pytest.approx(50.0)
    # vd = 0 (red light scenario): the floor of 1 m
    assert progress(*straight(n=21, speed=2.0, vd=0.0))[1] == 1.0
    # random episodes: frozen traffic in the target lane ends the ideal drive 2 m behind it ...
    rows, meta = straight(n=21, speed=2.0, objects=[box(30.0), box(20.0, y=3.5)])
    meta["scenario"]["criterion"] = [{"kind": "progress"}]
    assert progress(rows, meta)[1] == pytest.approx(30.0 - 2.5 - 2.0 - 3.6)   # not the car one lane over
    # ... but not where the scenario asks to go round it
    meta["scenario"]["criterion"] = [{"kind": "avoid_objects"}]
    assert progress(rows, meta)[1] == pytest.approx(50.0)


def test_making_progress_multiplier_and_progress_term():
    slow = nuplan_score(*straight(speed=0.9))  # 9 m of 50: ratio 0.18 < 0.2
    assert slow["progress_ratio"] == pytest.approx(0.18)
    assert slow["score_multipliers"]["making_progress"] == 0.0 and slow["score"] == 0.0
    ok = nuplan_score(*straight(speed=1.1))  # 11 m: ratio 0.22
    assert ok["score_multipliers"]["making_progress"] == 1.0
    assert ok["score_terms"]["progress"] == pytest.approx(0.22)
    assert ok["score"] == pytest.approx(100 * (5 * 0.22 + 5 + 4 + 2) / 16)
    assert nuplan_score(*straight(speed=8.0, vd=8.0, time_limit=5.0))["score_terms"]["progress"] == 1.0  # ratio 1.6


# ---- driving direction --------------------------------------------------------------------------
@pytest.mark.parametrize("speed,back,mult", [(-1.5, 1.5, 1.0), (-3.0, 3.0, 0.5), (-7.0, 7.0, 0.0)])
def test_reversing_against_the_route(speed, back, mult):
    v = np.concatenate((np.full(20, speed), np.full(31, 5.0)))  # 2 s backwards, then forwards
    rows, meta = drive(v)
    r = nuplan_score(rows, meta)
    assert r["backward_1s_max_m"] == pytest.approx(back)  # |v| m over each 1 s window of the reverse
    assert r["score_multipliers"]["driving_direction"] == mult


def test_backward_progress_is_net_over_the_window_as_nuplan():
    # 2.5 m back in the first 0.5 s: the first windows start at the first step, so it counts
    r = nuplan_score(*drive(np.concatenate((np.full(5, -5.0), np.full(30, 5.0)))))
    assert r["backward_1s_max_m"] == pytest.approx(2.5) and r["score_multipliers"]["driving_direction"] == 0.5
    # 2.5 m forward then 2.5 m back within 1 s: no net backward progress over any 1 s window
    r = nuplan_score(*drive(np.concatenate((np.full(5, 5.0), np.full(5, -5.0), np.full(25, 5.0)))))
    assert r["backward_1s_max_m"] == pytest.approx(0.0, abs=1e-9)
    assert r["score_multipliers"]["driving_direction"] == 1.0


# ---- time to collision ----------------------------------------------------------------------------
def test_ttc_constant_speed_towards_a_box():
    # front bumper at 3.6 m; box of length 5: its rear 2.25 m ahead at 5 m/s touches between 0.4 and 0.5 s
    rows, meta = straight(n=1, objects=[box(3.6 + 2.25 + 2.5)])
    assert time_to_collision(rows, meta)[0] == pytest.approx(0.5)
    rows, meta = straight(n=1, objects=[box(3.6 + 4.75 + 2.5)])  # 4.75 m: at 1.0 s
    assert time_to_collision(rows, meta)[0] == pytest.approx(1.0)
    assert nuplan_score(rows, meta)["score_terms"]["ttc"] == 1.0  # 1.0 >= 0.95
    rows, meta = straight(n=1, objects=[box(3.6 + 5.25 + 2.5)])  # 5.25 m: not within 1 s
    assert time_to_collision(rows, meta)[0] == math.inf
    # in the next lane, 3.5 m to the side: never
    assert time_to_collision(*straight(n=1, objects=[box(5.0, y=3.5)]))[0] == math.inf
    # already touching: 0
    assert time_to_collision(*straight(n=1, objects=[box(3.6 + 2.5 - 0.01)]))[0] == 0.0


def test_ttc_reversing_looks_backwards():
    # rear bumper at -0.9 m; a box whose front is 2.25 m behind it
    behind = box(-0.9 - 2.25 - 2.5)
    assert time_to_collision(*straight(n=1, speed=-5.0, objects=[behind]))[0] == pytest.approx(0.5)
    assert time_to_collision(*straight(n=1, speed=5.0, objects=[behind]))[0] == math.inf


def test_ttc_ignores_a_standing_ego():
    rows, meta = straight(n=3, speed=0.05, objects=[box(3.6 + 2.5 + 0.001)])
    assert time_to_collision(rows, meta)[0] == pytest.approx(0.1)  # 1 mm ahead: it touches within 0.1 s
    assert min_ttc(rows, meta) == math.inf  # but |v| <= 0.1 m/s
    assert nuplan_score(rows, meta)["score_terms"]["ttc"] == 1.0


@pytest.mark.parametrize("decel,ttc", [(2.5, 0.7), (0.5, None)])
def test_ttc_of_a_drive_that_stops_short_of_a_box(decel, ttc):
    """Braking at ``decel`` to stop 0.5 m short: the constant-speed TTC is ``v / (2 decel) + 0.5 / v``.

    Its minimum over ``v`` is ``1 / sqrt(decel)``, plus 0.05 s because the Euler steps (``v * dt`` from
    the step's start speed) leave ``v * dt / 2`` more gap: 0.68 s at 2.5 m/s^2 (0.7 s on the 0.1 s grid,
    below 0.95 s), 1.46 s at 0.5 m/s^2 (beyond the 1 s horizon).
    """
    v = np.maximum(5.0 - decel * np.arange(0, 12.0, DT), 0.0)
    rows, _ = drive(v)
    stop_front = rows["x"][-1] + FRONT
    rows, meta = drive(v, objects=[box(stop_front + 0.5 + 2.5)], time_limit=12.0)
    got = nuplan_score(rows, meta)
    assert got["min_ttc_s"] == (None if ttc is None else pytest.approx(ttc))
    assert got["score_terms"]["ttc"] == (1.0 if ttc is None else 0.0)
    # per step, against the 1-D answer: the first 0.1 s multiple at which v * tau covers the gap
    gap = stop_front + 0.5 - (rows["x"] + FRONT)
    with np.errstate(divide="ignore"):
        k = np.ceil(gap / (v * DT) - 1e-9)
    expect = np.where((v > 0) & (k <= 10), k * DT, np.inf)
    assert time_to_collision(rows, meta) == pytest.approx(expect)


# ---- comfort ---------------------------------------------------------------------------------------
def test_savgol_matches_the_textbook_coefficients():
    impulse = np.zeros(11)
    impulse[5] = 1.0
    # window 5, degree 2: smoothing (-3, 12, 17, 12, -3) / 35
    assert savgol(impulse, 1.0, 5, 2)[3:8] * 35 == pytest.approx([-3, 12, 17, 12, -3])
    # a quadratic is reproduced exactly, derivatives too, also at the ends
    t = np.arange(0, 2.01, 0.1)
    y = 3 * t ** 2 + 2 * t + 1
    assert savgol(y, 0.1, 15, 2) == pytest.approx(y)
    assert savgol(y, 0.1, 15, 2, deriv=1) == pytest.approx(6 * t + 2)
    assert savgol(y, 0.1, 15, 2, deriv=2) == pytest.approx(np.full_like(t, 6.0))
    # shorter than the window: one fit over the record
    assert savgol(y[:4], 0.1, 15, 2, deriv=1) == pytest.approx(6 * t[:4] + 2)
    assert savgol(np.array([1.0]), 0.1, 15, 2, deriv=1) == pytest.approx([0.0])


def test_hard_brake_is_uncomfortable_a_gentle_one_is_not():
    t = np.arange(0, 4.01, DT)
    hard = comfort(*drive(np.maximum(10.0 - 5.0 * t, 0.0)))  # -5 m/s^2 < -4.05 for 2 s
    assert hard[0]["lon_accel_min"] == pytest.approx(-5.0) and hard[0]["lon_accel_max"] == pytest.approx(0.0)
    assert not hard[2]
    gentle = comfort(*drive(np.maximum(4.0 - 2.0 * t, 0.0)))
    assert gentle[0]["lon_accel_min"] == pytest.approx(-2.0) and gentle[2]
    # the step from -2 m/s^2 to 0, spread over the 1.5 s window, is a jerk well below 4.13 m/s^3
    assert 0.5 < gentle[0]["lon_jerk_max"] < 4.13
    r = nuplan_score(*drive(np.maximum(10.0 - 5.0 * t, 0.0), vd=10.0))
    assert r["score_terms"]["comfort"] == 0.0


@pytest.mark.parametrize("yaw_rate,ok", [(0.5, True), (1.0, False)])
def test_turning_yaw_rate_and_lateral_acceleration(yaw_rate, ok):
    # 10 s on a circle at 3 m/s: the heading wraps past pi and must be unwrapped
    ext, _, comfortable = comfort(*drive(np.full(101, 3.0), yaw_rate=yaw_rate))
    assert ext["yaw_rate_max"] == pytest.approx(yaw_rate)
    assert ext["lat_accel_max"] == pytest.approx(3.0 * yaw_rate)
    assert ext["yaw_accel_max"] == pytest.approx(0.0, abs=1e-6)
    assert ext["jerk_max"] == pytest.approx(0.0, abs=1e-6)  # |a| is constant on the circle
    assert comfortable is ok


def test_lateral_acceleration_limit():
    # 0.9 rad/s (allowed) at 6 m/s: 5.4 m/s^2 > 4.89
    ext, _, comfortable = comfort(*drive(np.full(101, 6.0), yaw_rate=0.9))
    assert ext["lat_accel_max"] == pytest.approx(5.4) and not comfortable


# ---- the training cost on the executed states -------------------------------------------------------
def test_executed_cost_by_hand():
    n = 11
    rows, meta = straight(n=n, speed=5.0, vd=4.0, lateral=np.full(n, -0.2), heading_err=np.full(n, 0.1),
                          clearance=np.full(n, 3.0), offroad_excess=np.full(n, -0.15))
    h = 0.25 - 0.15
    terms = executed_cost_terms(rows, meta)
    expect = {"cte": 15 * 0.2, "he": 9 * 0.1, "ve": 11 * 1.0, "col": 100 * math.exp(5.0 - 3.0),
              "bnd": 30 * (h + h * h)}
    assert terms == pytest.approx({**expect, "total": sum(expect.values())})
    assert executed_cost(rows, meta) == pytest.approx(sum(expect.values()))
    # far inside the road, no vehicle near, on the line at the desired speed: zero
    assert executed_cost(*straight(n=n)) == pytest.approx(0.0)
    # a heading error of 2*pi - 0.1 is 0.1 after wrapping
    rows, meta = straight(n=n, heading_err=np.full(n, 2 * math.pi - 0.1))
    assert executed_cost(rows, meta) == pytest.approx(0.9)
    # the run's boundary margin: h = m - d, d = -offroad_excess
    rows, meta = straight(n=n, offroad_excess=np.full(n, 0.1))
    meta["planner_config"]["cost"].update(boundary_margin=0.5)
    assert executed_cost_terms(rows, meta)["bnd"] == pytest.approx(30 * (0.6 + 0.6 * 0.6))
    # the red light's vd = 0 rows count against the row's vd, not the scenario's
    rows, meta = straight(n=n, speed=2.0, vd=5.0)
    rows["vd"] = np.zeros(n)
    assert executed_cost_terms(rows, meta)["ve"] == pytest.approx(22.0)
    meta.pop("planner_config")
    assert executed_cost(rows, meta) is None


# ---- episode_metrics: keys and JSON -------------------------------------------------------------------
CONTRACT_KEYS = {"score", "score_multipliers", "score_terms", "progress_m", "progress_ref_m", "progress_ratio",
                 "min_ttc_s", "collisions_per_km", "comfort", "jerk_p95", "speed_over_limit_mean", "executed_cost"}
COMFORT_KEYS = {"lon_accel_max", "lon_accel_min", "lat_accel_max", "yaw_rate_max", "yaw_accel_max",
                "lon_jerk_max", "jerk_max"}


def _strict_json(obj):
    return json.loads(json.dumps(obj, allow_nan=False))


def test_episode_metrics_keys_and_collisions_per_km():
    hit = np.zeros(101, bool)
    hit[-1] = True
    m = episode_metrics(*straight(collision=hit, objects=[box(60.0)]))  # 50 m driven, one collision
    assert CONTRACT_KEYS <= set(m) and set(m["comfort"]) == COMFORT_KEYS
    assert m["collisions_per_km"] == pytest.approx(20.0)
    assert m["executed_cost"] == pytest.approx(m["executed_cost_terms"]["total"])
    assert _strict_json(m) == m
    assert episode_metrics(*straight())["collisions_per_km"] == 0.0
    assert episode_metrics(*straight(n=5, speed=1.0))["collisions_per_km"] is None  # 0.4 m: too short to say


def test_a_record_without_rows_scores_zero():
    rows, meta = straight(n=0)
    m = episode_metrics(rows, meta)
    assert m["score"] == 0.0 and CONTRACT_KEYS <= set(m) and set(m["comfort"]) == COMFORT_KEYS
    assert m["progress_m"] is None and m["collisions_per_km"] is None and m["executed_cost"] is None
    assert _strict_json(m) == m


# ---- aggregates ----------------------------------------------------------------------------------------
def test_wilson_interval_known_values():
    assert wilson_ci(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_ci(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_ci(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_ci(81, 263) == pytest.approx((0.2553, 0.3662), abs=1e-4)
    assert wilson_ci(0, 0) == (0.0, 1.0)


def test_mean_interval_known_values():
    assert mean_ci([1, 2, 3, 4, 5]) == pytest.approx((3.0, 1.0368, 4.9632), abs=1e-4)
    assert mean_ci([2.0, None, float("nan"), 4.0]) == pytest.approx((3.0, 3.0 - 12.7062, 3.0 + 12.7062))
    assert mean_ci([7.5]) == (7.5, 7.5, 7.5)
    assert mean_ci([]) == (None, None, None)
    # beyond the table the expansion is within 1e-4 of the exact quantiles
    assert [t975(df) for df in (31, 40, 100, 1000)] == pytest.approx([2.0395, 2.0211, 1.9840, 1.9623], abs=1e-4)


# ---- a real episode ------------------------------------------------------------------------------------
def test_metrics_of_a_real_sumo_episode(tmp_path):
    from sim.loop import run_episode
    from sim.record import compute_metrics, load_record, save_episode
    from tests.sim.conftest import make_scenario

    sc = make_scenario(time_limit=2.0, objects=[{"edge": "S0", "lane": 1, "pos": 60.0}])
    rec = run_episode(sc, None, controller=lambda obs, k: (0.0, 0.0))  # hold 5 m/s = vd, straight
    save_episode(rec, tmp_path, plot=False)
    text = (tmp_path / "metrics.json").read_text()
    m = json.loads(text, parse_constant=lambda c: pytest.fail(f"metrics.json holds {c}"))
    assert CONTRACT_KEYS | {"success", "offroad", "passed"} <= set(m)
    assert m["success"] is m["passed"] is True and m["reason"] == "time_limit"
    assert m["progress_m"] == pytest.approx(10.0) and m["progress_ref_m"] == pytest.approx(10.0)
    assert m["score"] == pytest.approx(100.0)
    assert m["min_ttc_s"] is None  # the vehicle at 60 m is out of reach within 1 s
    assert m["collisions_per_km"] == 0.0 and m["executed_cost"] is not None
    # recomputed from the files alone: the same
    rows, meta, _ = load_record(tmp_path)
    assert _strict_json(compute_metrics(rows, meta)) == m
    assert metrics.path_length(rows) == pytest.approx(m["distance_m"])
