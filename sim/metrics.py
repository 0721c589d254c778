"""Episode metrics in the style of the nuPlan closed-loop score (SPEC section 7), from the saved record alone.

``rows`` is the per-step record (``{column: (S,) array}``, columns
:data:`sim.loop.COLUMNS`, as :func:`sim.record.read_csv` returns them), ``meta``
the episode's ``config.json``. Nothing here touches SUMO; numpy throughout, except that
the executed cost's boundary term calls the planner's own (torch) penalty so both stay one formula.

The score (nuPlan's closed-loop score, adapted to a record without an expert
trajectory)::

    score = 100 * no_collision * drivable_area * driving_direction * making_progress
                * (5*progress + 5*ttc + 4*speed_limit + 2*comfort) / 16

- ``no_collision``: 0 if our box test found a collision at any step, else 1.
- ``drivable_area``: 0 if the ego was ever off-road, else 1.
- ``driving_direction``: the largest decrease of the route arc length ``s``
  over any 1 s window: > 2 m gives 0.5, > 6 m gives 0 (nuPlan's thresholds).
- ``making_progress``: 1 if ``progress_ratio >= 0.2``, else 0.
- ``progress``: ``progress_ratio`` clipped to [0, 1]. nuPlan divides by the
  expert's progress; here the reference is what an ideal driver could make
  (:func:`progress`).
- ``ttc``: 1 if the time to collision is >= 0.95 s at every step where the
  ego moves (:func:`time_to_collision`).
- ``speed_limit``: ``1 - integral(max(0, |v| - limit)) dt / (2.23 m/s * duration)``
  clipped to [0, 1], the limit being the scenario's desired speed ``vd``
  (or the initial speed where that is higher).
- ``comfort``: 1 if every signal of :func:`comfort_signals` stays within
  nuPlan's limits (:data:`COMFORT_LIMITS`), else 0.

Moving traffic (``meta["scenario"]["traffic"]`` ``"moving"`` or ``"extrapolated"``): the other
vehicles' boxes are per step (``meta["_traffic"]``, ``traffic.csv``, which
:func:`sim.record.load_record` reads), the TTC moves them on at their speeds
as it moves the ego, the progress reference stops behind the traffic where
it stood at the end (``meta["objects_end"]``), and a collision says who ran
into whom (:func:`collision_by`).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from planner.config import CostConfig
from planner.cost import boundary_penalty
from sim.boxes import axes as box_axes, corners as box_corners, sat_gap

MULTIPLIERS = ("no_collision", "drivable_area", "driving_direction", "making_progress")
WEIGHTS = {"progress": 5.0, "ttc": 5.0, "speed_limit": 4.0, "comfort": 2.0}
MAKING_PROGRESS_RATIO = 0.2
DIRECTION_WINDOW_S = 1.0
DIRECTION_HALF_M, DIRECTION_ZERO_M = 2.0, 6.0  # [m] backward progress in a window beyond which 0.5, resp. 0
TTC_STEP_S, TTC_HORIZON_S, TTC_MIN_S = 0.1, 1.0, 0.95
MOVING_SPEED = 0.1  # [m/s] TTC is only judged while the ego moves (a standing ego cannot run into anything)
OVERSPEED_SCALE = 2.23  # [m/s] nuPlan's max_overspeed_value_threshold
MIN_PROGRESS_REF = 1.0  # [m] floor of the reference progress, so the ratio stays defined
ROUTE_END_MARGIN = 1.0  # [m] the loop ends an episode when the front bumper is this close to the route's end
BLOCK_LATERAL = 1.5  # [m] a frozen vehicle this close to the target centerline blocks the target lane
BLOCK_GAP = 2.0  # [m] an ideal driver stops this far behind it (IDM's standstill gap)
# [low, high] per signal, inclusive (nuPlan's comfort metrics)
COMFORT_LIMITS = {
    "lon_accel": (-4.05, 2.40),   # [m/s^2]
    "lat_accel": (-4.89, 4.89),   # [m/s^2]
    "yaw_rate": (-0.95, 0.95),    # [rad/s]
    "yaw_accel": (-1.93, 1.93),   # [rad/s^2]
    "lon_jerk": (-4.13, 4.13),    # [m/s^3]
    "jerk": (-8.37, 8.37),        # [m/s^3]
}
COMFORT_KEYS = ("lon_accel_max", "lon_accel_min", "lat_accel_max", "yaw_rate_max", "yaw_accel_max", "lon_jerk_max",
                "jerk_max")
# nuPlan differentiates over 15 samples at 0.1 s (its jerk window); the same 1.5 s span here, for any step length
COMFORT_WINDOW_S = 1.5
COMFORT_POLY_ORDER = 2


def _f(x) -> float | None:
    """A finite float, or None (JSON has no inf/NaN)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _col(rows: dict, name: str, dtype=float) -> np.ndarray:
    return np.asarray(rows[name], dtype=dtype)


def step_length(rows: dict, meta: dict) -> float:
    """The record's step [s]: ``meta["step_length"]``, else the median time step, else 0.1 s."""
    if meta.get("step_length"):
        return float(meta["step_length"])
    t = _col(rows, "t")
    return float(np.median(np.diff(t))) if len(t) > 1 else 0.1


def _desired_speed(meta: dict) -> float:
    return float(meta["vd"] if "vd" in meta else meta["scenario"]["vd"])


# ---- smoothing and derivatives ---------------------------------------------------
def savgol(y: np.ndarray, dt: float, window: int, order: int = 2, deriv: int = 0) -> np.ndarray:
    """Savitzky–Golay smoothing / differentiation of a uniformly sampled ``y: (S,)``; returns ``(S,)``.

    Each sample gets the ``deriv``-th derivative (per ``dt`` [s]) of the
    least-squares polynomial of degree ``order`` through the ``window`` samples
    around it. Near the ends the window is shifted inside the record and the
    polynomial evaluated off-centre (scipy's ``mode="interp"``), so the ends
    are not padded with invented samples. Records shorter than ``window`` use
    one window over the whole record (and a lower degree if needed).
    """
    y = np.asarray(y, dtype=float)
    n = len(y)
    w = min(int(window), n)
    order = min(order, w - 1)
    if n == 0 or deriv > order:
        return np.zeros(n)
    u = np.arange(w) - (w - 1) / 2.0  # centred sample positions keep the fit well conditioned
    powers = np.arange(order + 1)
    fit = np.linalg.pinv(u[:, None] ** powers)  # (order+1, w): polynomial coefficients from the samples
    falling = np.array([math.perm(int(m), deriv) for m in powers], dtype=float)  # d^k/du^k u^m = m!/(m-k)! u^(m-k)
    dpoly = falling * u[:, None] ** np.maximum(powers - deriv, 0)  # (w, order+1)
    coef = dpoly @ fit  # (w positions, w samples)
    idx = np.arange(n)
    lo = np.clip(idx - w // 2, 0, n - w)
    out = np.einsum("ij,ij->i", coef[idx - lo], y[lo[:, None] + np.arange(w)])
    return out / dt ** deriv


def comfort_signals(rows: dict, meta: dict) -> dict[str, np.ndarray]:
    """Per-step comfort signals ``(S,)``: lon_accel, lat_accel [m/s^2], yaw_rate [rad/s], yaw_accel [rad/s^2],
    lon_jerk, jerk [m/s^3].

    Each derivative is a first-order Savitzky–Golay derivative
    (:func:`savgol`, degree 2, :data:`COMFORT_WINDOW_S` wide) of the signal
    before it: ``v -> lon_accel -> lon_jerk``, unwrapped ``yaw -> yaw_rate ->
    yaw_accel``. ``lat_accel = v * yaw_rate``: the record's ``v`` is the speed
    along the heading at the rear axle, which in the kinematic model does not
    slip sideways, so this is its exact centripetal acceleration (positions
    differentiated twice would only add noise). ``jerk`` is the
    derivative of the acceleration magnitude, as nuPlan's ``ego_jerk``.
    """
    dt = step_length(rows, meta)
    window = max(3, int(round(COMFORT_WINDOW_S / dt)))

    def d(y):
        return savgol(y, dt, window, COMFORT_POLY_ORDER, deriv=1)

    v = _col(rows, "v")
    lon_accel = d(v)
    yaw_rate = d(np.unwrap(_col(rows, "yaw")))
    lat_accel = v * yaw_rate
    return {"lon_accel": lon_accel, "lat_accel": lat_accel, "yaw_rate": yaw_rate, "yaw_accel": d(yaw_rate),
            "lon_jerk": d(lon_accel), "jerk": d(np.hypot(lon_accel, lat_accel))}


def comfort(rows: dict, meta: dict) -> tuple[dict, float, bool]:
    """``(extremes, jerk_p95 [m/s^3], comfortable)`` of :func:`comfort_signals`.

    ``extremes``: lon_accel_max, lon_accel_min [m/s^2], and the largest
    magnitudes lat_accel_max, yaw_rate_max, yaw_accel_max, lon_jerk_max,
    jerk_max. ``comfortable``: every signal within :data:`COMFORT_LIMITS`
    (limits inclusive) at every step. ``jerk_p95``: 95th percentile of ``|jerk|``.
    """
    sig = comfort_signals(rows, meta)
    ok = all(bool(np.all((sig[k] >= lo) & (sig[k] <= hi))) for k, (lo, hi) in COMFORT_LIMITS.items())
    ext = {"lon_accel_max": sig["lon_accel"].max(), "lon_accel_min": sig["lon_accel"].min()}
    ext.update({f"{k}_max": np.abs(sig[k]).max() for k in ("lat_accel", "yaw_rate", "yaw_accel", "lon_jerk", "jerk")})
    return {k: _f(ext[k]) for k in COMFORT_KEYS}, float(np.percentile(np.abs(sig["jerk"]), 95)), ok


# ---- progress, direction, speed ------------------------------------------------------
def progress(rows: dict, meta: dict) -> tuple[float, float, float]:
    """``(progress_m, progress_ref_m, progress_ratio)``: the ego's advance along the route [m], the reference.

    ``progress_m = s[-1] - s[0]`` (rear axle, route arc length).
    ``progress_ref_m`` is what an ideal driver could make: the smaller of the
    distance to where the loop ends at the route's end (``route length -
    s_front[0] - 1 m``) and ``vd * time_limit``; if a red light is shown at
    the last step, at most up to its stop line (``stop_s[-1] - s_front[0]``);
    in random episodes, at most up to the frozen traffic in the target lane
    (:func:`_blocking_stop`); never below 1 m.
    """
    s, s_front = _col(rows, "s"), _col(rows, "s_front")
    ref = min(float(meta["route"]["length"]) - s_front[0] - ROUTE_END_MARGIN,
              _desired_speed(meta) * float(meta["scenario"]["time_limit"]))
    red, stop_s = _col(rows, "red", bool), _col(rows, "stop_s")
    if red[-1] and math.isfinite(stop_s[-1]):
        ref = min(ref, stop_s[-1] - s_front[0])
    blocked = _blocking_stop(rows, meta)
    if blocked is not None:
        ref = min(ref, blocked - s_front[0])
    ref = max(ref, MIN_PROGRESS_REF)
    prog = float(s[-1] - s[0])
    # the route's end is all there was to reach (a heading offset at the start makes s and s_front differ a little)
    ratio = max(prog / ref, 1.0) if meta.get("reason") == "route_end" else prog / ref
    return prog, float(ref), ratio


def _blocking_stop(rows: dict, meta: dict) -> float | None:
    """Random episodes (criterion ``progress``): where an ideal driver stops behind frozen traffic.

    The route arc length [m] ``BLOCK_GAP`` behind the first frozen vehicle
    ahead that stands in the target lane (its centre within
    ``BLOCK_LATERAL`` of the target centerline); None if there is none or the
    episode has an explicit task (the paper suite's avoid-object scenarios
    expect the ego to go round, so there the free-road reference stays).
    A planner that gets past the queue still scores a ratio of 1 at most.
    """
    crit = meta["scenario"].get("criterion", [])
    kinds = {c["kind"] for c in (crit if isinstance(crit, list) else [crit])}
    if kinds != {"progress"}:
        return None
    s0 = float(_col(rows, "s_front")[0])
    ahead = [o["s"] - o["length"] / 2 for o in traffic_objects(meta)
             if o.get("s") is not None and abs(o.get("lateral", 0.0)) < BLOCK_LATERAL and o["s"] - o["length"] / 2 > s0]
    return min(ahead) - BLOCK_GAP if ahead else None


def backward_progress(rows: dict, meta: dict, window_s: float = DIRECTION_WINDOW_S) -> float:
    """The largest decrease of ``s`` [m] over a window of ``window_s`` [s] (0 if ``s`` never decreases).

    Windows end at every step and start ``window_s`` earlier (at the first
    step for the first second), as nuPlan's driving-direction metric sums the
    progress over its look-back window.
    """
    s = _col(rows, "s")
    w = max(1, int(round(window_s / step_length(rows, meta))))
    start = np.maximum(np.arange(len(s)) - w, 0)
    return float(max(0.0, np.max(s[start] - s)))


def direction_multiplier(back_m: float) -> float:
    """nuPlan's driving-direction compliance from the backward progress [m] over 1 s."""
    return 0.0 if back_m > DIRECTION_ZERO_M else 0.5 if back_m > DIRECTION_HALF_M else 1.0


def speed_over_limit(rows: dict, meta: dict) -> np.ndarray:
    """``max(0, |v| - limit) (S,) [m/s]``, limit = ``max(vd, |v[0]|)``.

    ``vd`` (the scenario's desired speed) stands for the speed limit; a start
    that is already faster (``lane_change_slow``: 10 m/s for vd 3) raises the
    limit to the initial speed, since that over-speed is the scenario's, not
    the planner's (the speed error metrics still see it).
    """
    v = np.abs(_col(rows, "v"))
    limit = max(_desired_speed(meta), float(v[0]) if len(v) else 0.0)
    return np.maximum(0.0, v - limit)


def speed_limit_term(rows: dict, meta: dict) -> float:
    """nuPlan's speed-limit compliance in [0, 1].

    Each row stands for one step, so the integral over the episode divided
    by its duration is the mean over-speed: ``1 - mean(over) / 2.23 m/s``.
    """
    return float(np.clip(1.0 - speed_over_limit(rows, meta).mean() / OVERSPEED_SCALE, 0.0, 1.0))


# ---- time to collision -----------------------------------------------------------------
def moving_traffic(traffic: str) -> bool:
    """Whether SUMO's drivers drive the other vehicles (``traffic`` one of :data:`sim.scenario.TRAFFIC_MODES`)."""
    return traffic != "frozen"


def moving(meta: dict) -> bool:
    """Whether the record's other vehicles drove (moving traffic) rather than stood frozen."""
    return moving_traffic((meta.get("scenario") or {}).get("traffic", "frozen"))


def traffic_objects(meta: dict) -> list[dict]:
    """The other vehicles as ``meta["objects"]`` entries where they stood at the end: the set-up boxes in
    frozen traffic, the last step's (``objects_end``) in moving traffic."""
    return meta.get("objects_end", []) if moving(meta) else meta.get("objects", [])


def _traffic(meta: dict) -> np.ndarray:
    """Moving traffic's per-step boxes ``(K, 8)``: step, object, x, y, yaw, length, width, v."""
    t = meta.get("_traffic")
    return np.zeros((0, 8)) if t is None else np.asarray(t, dtype=float).reshape(-1, 8)


def _object_boxes(meta: dict) -> np.ndarray:
    objs = meta.get("objects") or []
    return np.array([[o["x"], o["y"], o["yaw"], o["length"], o["width"]] for o in objs], float).reshape(-1, 5)


def ego_box_centres(rows: dict, meta: dict) -> np.ndarray:
    """Ego box centres ``(S, 2) [m]``: rear axle + (length/2 - rear_overhang) along the heading."""
    veh = meta["vehicle"]
    off = veh["length"] / 2 - veh["rear_overhang"]
    yaw = _col(rows, "yaw")
    return np.stack((_col(rows, "x") + off * np.cos(yaw), _col(rows, "y") + off * np.sin(yaw)), -1)


def time_to_collision(rows: dict, meta: dict) -> np.ndarray:
    """Per-step time to collision ``(S,) [s]`` with the frozen boxes (``inf``: none within 1 s).

    The ego box is moved on at its current signed speed along its current
    heading (backwards when ``v < 0``), in steps of 0.1 s from 0 to 1 s; the
    TTC is the first of these times at which it overlaps a frozen box
    (:func:`sim.boxes.sat_gap` <= 0). A step already in contact has TTC 0.
    Moving traffic: each step's boxes (``meta["_traffic"]``), each moved on the same way at its speed.
    """
    v, yaw = _col(rows, "v"), _col(rows, "yaw")
    ttc = np.full(len(v), np.inf)
    veh = meta["vehicle"]
    centre = ego_box_centres(rows, meta)
    taus = np.arange(0.0, TTC_HORIZON_S + 1e-9, TTC_STEP_S)
    ego_r = 0.5 * math.hypot(veh["length"], veh["width"])
    if moving(meta):
        if len(v) == 0:
            return ttc
        t, steps = _traffic(meta), _col(rows, "step")
        idx = np.minimum(np.searchsorted(steps, t[:, 0]), len(v) - 1)  # each box's row (rows ordered by step)
        ok = steps[idx] == t[:, 0]
        t, step = t[ok], idx[ok]
        b, bv = t[:, 2:7], t[:, 7]
        reach = (np.abs(v[step]) + np.abs(bv)) * TTC_HORIZON_S + ego_r + 0.5 * np.hypot(b[:, 3], b[:, 4])
        near = np.linalg.norm(centre[step] - b[:, :2], axis=-1) <= reach
        step, b, bv = step[near], b[near], bv[near]
    else:
        boxes = _object_boxes(meta)
        if len(boxes) == 0 or len(v) == 0:
            return ttc
        # only pairs whose circumcircles can meet within the horizon need the box test
        reach = np.abs(v)[:, None] * TTC_HORIZON_S + (ego_r + 0.5 * np.hypot(boxes[:, 3], boxes[:, 4]))[None]
        step, obj = np.nonzero(np.linalg.norm(centre[:, None] - boxes[None, :, :2], axis=-1) <= reach)
        b, bv = boxes[obj], None
    if len(step) == 0:
        return ttc
    heading = np.stack((np.cos(yaw[step]), np.sin(yaw[step])), -1)  # (P, 2)
    moved = centre[step, None] + (v[step, None] * taus)[..., None] * heading[:, None]  # (P, K, 2)
    k = len(taus)
    ego = box_corners(moved[..., 0].ravel(), moved[..., 1].ravel(), np.repeat(yaw[step], k),
                      veh["length"], veh["width"]).reshape(len(step), k, 4, 2)
    ego_ax = np.broadcast_to(box_axes(yaw[step])[:, None], (len(step), k, 2, 2))  # sat_gap broadcasts over axes
    if bv is None:
        other = box_corners(b[:, 0], b[:, 1], b[:, 2], b[:, 3], b[:, 4])[:, None]
    else:  # each vehicle moved on along its heading at its speed, as the ego is
        ob = b[:, 2:3] * np.ones(k)  # (P, K) yaw
        ox = b[:, 0:1] + bv[:, None] * taus * np.cos(b[:, 2:3])
        oy = b[:, 1:2] + bv[:, None] * taus * np.sin(b[:, 2:3])
        other = box_corners(ox.ravel(), oy.ravel(), ob.ravel(), np.repeat(b[:, 3], k),
                            np.repeat(b[:, 4], k)).reshape(len(step), k, 4, 2)
    hit = sat_gap(ego, ego_ax, other, box_axes(b[:, 2])[:, None]) <= 0.0  # (P, K)
    first = np.where(hit.any(-1), taus[np.argmax(hit, -1)], np.inf)
    np.minimum.at(ttc, step, first)
    return ttc


def collision_by(rows: dict, meta: dict) -> str | None:
    """Moving traffic, a record that ends in a collision: whose front made contact, ``"ego"`` or
    ``"other"`` (None without a collision, or without the other's box at that step).

    The contact point: the mean of the corners of each box that lie inside the other (the boxes'
    centres' midpoint where none does); the vehicle whose front face (the segment between its two
    front corners) is nearer that point ran into the other. A rear-end collision by the ego, or a
    vehicle that drove into the ego's side, is decided by the front face that touches the other's box.
    """
    hit = np.flatnonzero(_col(rows, "collision", bool))
    if not len(hit):
        return None
    i = int(hit[0])
    step, obj = float(_col(rows, "step")[i]), float(_col(rows, "nearest")[i])
    t = _traffic(meta)
    sel = t[(t[:, 0] == step) & (t[:, 1] == obj)]
    if not len(sel):
        return None
    veh = meta["vehicle"]
    yaw = float(_col(rows, "yaw")[i])
    c = ego_box_centres(rows, meta)[i]
    ego = box_corners(np.array([c[0]]), np.array([c[1]]), np.array([yaw]), veh["length"], veh["width"])[0]
    ob = sel[0, 2:7]
    other = box_corners(ob[0:1], ob[1:2], ob[2:3], ob[3:4], ob[4:5])[0]
    inside = [p for p in ego if _inside(p, ob)] + [p for p in other if _inside(p, (c[0], c[1], yaw, veh["length"],
                                                                                   veh["width"]))]
    contact = np.mean(inside, axis=0) if inside else (c + ob[:2]) / 2

    def front_distance(cx, cy, yw, length, width):
        d, n = np.array((math.cos(yw), math.sin(yw))), np.array((-math.sin(yw), math.cos(yw)))
        mid = np.array((cx, cy)) + length / 2 * d
        u = float(np.clip(np.dot(contact - mid, n), -width / 2, width / 2))
        return float(np.linalg.norm(contact - (mid + u * n)))

    ego_d = front_distance(c[0], c[1], yaw, veh["length"], veh["width"])
    return "ego" if ego_d <= front_distance(*ob) else "other"


def _inside(p, box) -> bool:
    """Whether point ``p (2,)`` lies inside ``box`` ``(cx, cy, yaw, length, width)``."""
    cx, cy, yaw, length, width = box
    dx, dy = p[0] - cx, p[1] - cy
    along, across = dx * math.cos(yaw) + dy * math.sin(yaw), -dx * math.sin(yaw) + dy * math.cos(yaw)
    return abs(along) <= length / 2 + 1e-9 and abs(across) <= width / 2 + 1e-9


def min_ttc(rows: dict, meta: dict) -> float:
    """The smallest :func:`time_to_collision` [s] over the steps with ``|v| > 0.1 m/s`` (``inf`` if none)."""
    moving = np.abs(_col(rows, "v")) > MOVING_SPEED
    ttc = time_to_collision(rows, meta)[moving]
    return float(ttc.min()) if len(ttc) else math.inf


# ---- the score ---------------------------------------------------------------------------
def nuplan_score(rows: dict, meta: dict) -> dict:
    """The nuPlan-style closed-loop score of an episode (see the module docstring).

    Returns score (0..100), score_multipliers {no_collision, drivable_area,
    driving_direction, making_progress}, score_terms {progress, ttc,
    speed_limit, comfort} (each in [0, 1]) and the quantities behind them:
    progress_m, progress_ref_m [m], progress_ratio, min_ttc_s [s] (None: no
    frozen box within reach while moving), backward_1s_max_m [m], comfort
    (:func:`comfort` extremes), jerk_p95 [m/s^3], speed_over_limit_mean [m/s].
    A record without rows scores 0, with None for everything else.
    """
    if len(_col(rows, "t")) == 0:  # SUMO failed before the first step: nothing was driven
        return {"score": 0.0, "score_multipliers": dict.fromkeys(MULTIPLIERS), "score_terms": dict.fromkeys(WEIGHTS),
                **dict.fromkeys(("progress_m", "progress_ref_m", "progress_ratio", "min_ttc_s", "backward_1s_max_m",
                                 "jerk_p95", "speed_over_limit_mean")),
                "comfort": dict.fromkeys(COMFORT_KEYS)}
    prog_m, ref_m, ratio = progress(rows, meta)
    back = backward_progress(rows, meta)
    ttc = min_ttc(rows, meta)
    extremes, jerk_p95, comfortable = comfort(rows, meta)
    mult = {"no_collision": 0.0 if _col(rows, "collision", bool).any() else 1.0,
            "drivable_area": 0.0 if _col(rows, "offroad", bool).any() else 1.0,
            "driving_direction": direction_multiplier(back),
            "making_progress": 1.0 if ratio >= MAKING_PROGRESS_RATIO else 0.0}
    terms = {"progress": float(np.clip(ratio, 0.0, 1.0)), "ttc": 1.0 if ttc >= TTC_MIN_S else 0.0,
             "speed_limit": speed_limit_term(rows, meta), "comfort": 1.0 if comfortable else 0.0}
    weighted = sum(WEIGHTS[k] * terms[k] for k in WEIGHTS) / sum(WEIGHTS.values())
    return {"score": 100.0 * math.prod(mult.values()) * weighted, "score_multipliers": mult, "score_terms": terms,
            "progress_m": prog_m, "progress_ref_m": ref_m, "progress_ratio": ratio, "min_ttc_s": _f(ttc),
            "backward_1s_max_m": back, "comfort": extremes, "jerk_p95": jerk_p95,
            "speed_over_limit_mean": float(speed_over_limit(rows, meta).mean())}


# ---- the training objective on the executed states -------------------------------------------
def executed_cost_terms(rows: dict, meta: dict) -> dict[str, float] | None:
    """The training cost's weighted per-step terms on the executed states, each the mean over steps.

    ``{cte, he, ve, col, bnd, total}``: ``alpha*|lateral|``,
    ``beta*|heading_err|`` (wrapped), ``gamma*|v - vd|`` (``vd`` the row's
    desired speed, 0 at a red light), ``mu*exp((d0 - clearance)/s)`` and
    ``rho*boundary_penalty(-offroad_excess)`` (:func:`planner.cost.boundary_penalty`);
    weights and d0, s, the boundary form from ``meta["planner_config"]["cost"]``. None
    without a planner config or without rows.

    Approximations of :mod:`planner.cost` (the record keeps no per-object
    points): the collision term uses the box-to-box distance to the nearest
    frozen vehicle only (the training term sums object points' distances to
    the ego box), and the boundary term the worst corner on the worse side
    only. The horizon's t-weighting does not apply to executed steps.
    """
    cost = (meta.get("planner_config") or {}).get("cost")
    if not cost or len(_col(rows, "t")) == 0:
        return None
    he = np.abs((_col(rows, "heading_err") + math.pi) % (2 * math.pi) - math.pi)
    with np.errstate(over="ignore"):  # clearance inf -> exp(-inf) = 0
        col = np.exp((cost["collision_radius"] - _col(rows, "clearance")) / cost["collision_scale"])
    bcfg = CostConfig(**{k: cost[k] for k in ("boundary_margin",) if k in cost})
    bnd = boundary_penalty(torch.from_numpy(-_col(rows, "offroad_excess").astype(np.float64)), bcfg).numpy()
    terms = {"cte": cost["alpha"] * np.abs(_col(rows, "lateral")), "he": cost["beta"] * he,
             "ve": cost["gamma"] * np.abs(_col(rows, "v") - _col(rows, "vd")), "col": cost["mu"] * col,
             "bnd": cost["rho"] * bnd}
    out = {k: float(np.mean(a)) for k, a in terms.items()}
    out["total"] = sum(out.values())
    return out


def executed_cost(rows: dict, meta: dict) -> float | None:
    """Mean per step of the training objective on the executed states (:func:`executed_cost_terms` total)."""
    terms = executed_cost_terms(rows, meta)
    return None if terms is None else terms["total"]


def path_length(rows: dict) -> float:
    """Length [m] of the driven (x, y) polyline."""
    xy = np.stack((_col(rows, "x"), _col(rows, "y")), -1)
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def collisions_per_km(rows: dict) -> float | None:
    """Collisions per km driven (an episode ends at its first collision, so 0 or 1 per episode); None under 1 m."""
    dist = path_length(rows)
    if dist < 1.0:
        return None
    return float(_col(rows, "collision", bool).any()) / (dist / 1000.0)


def episode_metrics(rows: dict, meta: dict) -> dict:
    """Every record metric beside :func:`sim.record.compute_metrics`'s own: JSON-able (None for inf/NaN).

    :func:`nuplan_score`'s keys plus collisions_per_km [1/km],
    executed_cost (mean per step) and executed_cost_terms (its parts).
    """
    out = nuplan_score(rows, meta)
    terms = executed_cost_terms(rows, meta)
    out.update({"collisions_per_km": collisions_per_km(rows),
                "executed_cost": None if terms is None else _f(terms["total"]),
                "executed_cost_terms": None if terms is None else {k: _f(v) for k, v in terms.items()}})
    if moving(meta):  # only there: frozen records' metrics stay as they were (a frozen car never runs into one)
        out.update({"traffic": meta["scenario"]["traffic"], "collision_by": collision_by(rows, meta)})
    return {k: _f(v) if isinstance(v, float) else v for k, v in out.items()}


# ---- aggregates over episodes --------------------------------------------------------------------
# two-sided 95% quantiles of Student's t for 1..30 degrees of freedom
_T975 = (12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622, 2.2281, 2.2010, 2.1788,
         2.1604, 2.1448, 2.1314, 2.1199, 2.1098, 2.1009, 2.0930, 2.0860, 2.0796, 2.0739, 2.0687, 2.0639,
         2.0595, 2.0555, 2.0518, 2.0484, 2.0452, 2.0423)


def t975(df: int) -> float:
    """The 97.5% quantile of Student's t with ``df`` degrees of freedom.

    A table up to 30; beyond, the Cornish-Fisher expansion around the normal
    quantile, within 1e-4 of the exact value there.
    """
    if df < 1:
        raise ValueError("t975 needs df >= 1")
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959964
    return (z + (z ** 3 + z) / (4 * df) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * df ** 2)
            + (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / (384 * df ** 3))


def wilson_ci(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval ``(lo, hi)`` for ``k`` successes in ``n`` trials (95% at z = 1.96).

    Unlike the normal approximation it stays inside [0, 1] and is not empty
    at k = 0 or k = n. ``n = 0`` gives the uninformative ``(0, 1)``.
    """
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z / den * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def mean_ci(values) -> tuple[float | None, float | None, float | None]:
    """``(mean, lo, hi)``: the mean of the finite values and its 95% t-interval (``mean +- t * sd / sqrt(n)``).

    None and NaN entries are dropped. One value gives ``(x, x, x)`` (no
    spread to estimate); none gives ``(None, None, None)``.
    """
    a = np.array([v for v in values if v is not None], dtype=float)
    a = a[np.isfinite(a)]
    if len(a) == 0:
        return None, None, None
    m = float(a.mean())
    if len(a) == 1:
        return m, m, m
    half = t975(len(a) - 1) * float(a.std(ddof=1)) / math.sqrt(len(a))
    return m, m - half, m + half
