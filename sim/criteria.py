"""Pass criteria: pure functions of a saved episode record.

``rows`` is the per-step record (``{column: (S,) array}``, see
:mod:`sim.record`), ``meta`` the episode's metadata (objects with their arc
length along the route, the vehicle, the end reason). Nothing here touches
SUMO, so a report can be recomputed from ``trajectory.csv`` + ``config.json``.

Every kind also requires: no collision (our box test), never off-road, and an
episode that ended by the time limit or at the route's end.

Kinds and their thresholds (defaults are issue 3's numbers):

- ``follow_lane``: mean |cross-track| <= ``max_mean_cte`` (0.3 m) over the
  episode, and |v - vd| <= ``max_speed_error`` (0.5 m/s) at every step from
  ``after`` (3 s) on.
- ``lane_change``: within ``by_time`` (8 s) the ego is within ``within``
  (0.5 m) of the target centerline and stays within it to the end; final
  heading error <= ``max_final_heading_deg`` (5 deg).
- ``avoid_objects``: every object ahead is passed (the ego's rear bumper ends
  beyond the object's front), the box-to-box clearance never drops below
  ``min_clearance`` (0.5 m), final |cross-track| <= ``final_cte`` (0.5 m).
- ``recover_heading``: final speed >= ``min_final_speed`` (3 m/s) forward,
  final heading error <= ``max_final_heading_deg`` (10 deg); whether the ego
  reversed is reported.
- ``stop_at_line``: the front bumper never passes the stop line, final
  |speed| <= ``max_final_speed`` (0.2 m/s), clearance always > 0 (no contact).
- ``progress`` (random episodes, :mod:`sim.random_episode`): making
  progress: the route's end is reached, or the ego advances at least
  ``min_progress`` (5 m) along the route, or it had a reason to stay: a
  frozen vehicle on the route within ``blocked_within`` (15 m) ahead of the
  progress target, or a red light shown at some step.
"""

from __future__ import annotations

import math

import numpy as np

from sim.errors import SimError

DEFAULTS: dict[str, dict[str, float]] = {
    "follow_lane": {"max_mean_cte": 0.3, "max_speed_error": 0.5, "after": 3.0},
    "lane_change": {"within": 0.5, "by_time": 8.0, "max_final_heading_deg": 5.0},
    "avoid_objects": {"min_clearance": 0.5, "final_cte": 0.5},
    "recover_heading": {"min_final_speed": 3.0, "max_final_heading_deg": 10.0},
    "stop_at_line": {"max_final_speed": 0.2},
    "progress": {"min_progress": 5.0, "blocked_within": 15.0},
}
KINDS = tuple(DEFAULTS)
GOOD_ENDINGS = ("time_limit", "route_end")


def check_criterion_spec(spec: dict, where: str = "scenario") -> None:
    """Raise SimError for an unknown kind or unknown/non-numeric thresholds."""
    kind = spec.get("kind") if isinstance(spec, dict) else None
    if not isinstance(spec, dict):
        raise SimError(f"{where}: a criterion must be an object with a 'kind'")
    if kind not in DEFAULTS:
        raise SimError(f"{where}: unknown criterion kind {kind!r}; known: {', '.join(KINDS)}")
    for k, v in spec.items():
        if k == "kind":
            continue
        if k not in DEFAULTS[kind]:
            raise SimError(f"{where}: criterion {kind} has no threshold {k!r} (known: {', '.join(DEFAULTS[kind])})")
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise SimError(f"{where}: criterion threshold {k}={v!r} is not a number")


def thresholds(spec: dict) -> dict[str, float]:
    """The kind's defaults overridden by the spec's values."""
    return {**DEFAULTS[spec["kind"]], **{k: float(v) for k, v in spec.items() if k != "kind"}}


def _check(checks: dict, name: str, value: float, limit: float, ok: bool) -> None:
    checks[name] = {"value": None if value is None or not math.isfinite(value) else float(value),
                    "limit": float(limit), "ok": bool(ok)}


def evaluate(rows: dict[str, np.ndarray], meta: dict, spec: dict) -> dict:
    """``{"passed": bool, "kind": str, "checks": {name: {"value", "limit", "ok"}}, ...}``.

    ``rows`` needs columns t, v, lateral, heading_err, s, s_front, clearance,
    collision, offroad; ``meta`` needs reason, vd, vehicle (length,
    rear_overhang), objects (list of {"s", "length"}), stop_lines (list of s).
    """
    kind = spec["kind"]
    checks: dict = {}
    out: dict = {"kind": kind, "checks": checks}
    collided = bool(np.any(np.asarray(rows["collision"], dtype=bool)))
    offroad = bool(np.any(np.asarray(rows["offroad"], dtype=bool)))
    _check(checks, "no_collision", float(collided), 0, not collided)
    _check(checks, "no_offroad", float(offroad), 0, not offroad)
    reason = meta.get("reason", "")
    checks["ended_well"] = {"value": reason, "limit": "|".join(GOOD_ENDINGS), "ok": reason in GOOD_ENDINGS}
    if len(rows["t"]) == 0:
        checks["has_steps"] = {"value": 0, "limit": 1, "ok": False}
        out["passed"] = False
        return out
    series = {k: np.asarray(rows[k], dtype=float) for k in ("t", "v", "clearance")}
    series["cte"] = np.abs(np.asarray(rows["lateral"], dtype=float))
    series["he"] = np.abs(np.asarray(rows["heading_err"], dtype=float))
    _KIND_CHECKS[kind](rows, series, meta, thresholds(spec), checks, out)
    out["passed"] = all(c["ok"] for c in checks.values())
    return out


def _follow_lane(rows, x, meta, th, checks, out) -> None:
    t, v, cte = x["t"], x["v"], x["cte"]
    _check(checks, "mean_cte", cte.mean(), th["max_mean_cte"], cte.mean() <= th["max_mean_cte"])
    late = t >= t[0] + th["after"]
    err = float(np.max(np.abs(v[late] - meta["vd"]))) if late.any() else math.inf
    _check(checks, "max_speed_error_after", err, th["max_speed_error"], err <= th["max_speed_error"])


def _lane_change(rows, x, meta, th, checks, out) -> None:
    t, cte = x["t"], x["cte"]
    bad = np.nonzero(cte > th["within"])[0]
    settle = t[0] if len(bad) == 0 else (t[bad[-1] + 1] if bad[-1] + 1 < len(t) else math.inf)
    settle_rel = settle - t[0]
    _check(checks, "settled_by", settle_rel, th["by_time"], settle_rel <= th["by_time"])
    fh = math.degrees(x["he"][-1])
    _check(checks, "final_heading_deg", fh, th["max_final_heading_deg"], fh <= th["max_final_heading_deg"])


def _avoid_objects(rows, x, meta, th, checks, out) -> None:
    cte = x["cte"]
    veh = meta["vehicle"]
    rear = float(rows["s"][-1]) - veh["rear_overhang"] * math.cos(float(x["he"][-1]))
    s0 = float(rows["s"][0])
    ahead = [o for o in meta.get("objects", []) if o.get("s") is not None and o["s"] > s0]
    unpassed = [o for o in ahead if rear <= o["s"] + o["length"] / 2]
    _check(checks, "objects_not_passed", len(unpassed), 0, not unpassed and bool(ahead))
    mc = float(np.min(x["clearance"]))
    _check(checks, "min_clearance", mc, th["min_clearance"], mc >= th["min_clearance"])
    _check(checks, "final_cte", cte[-1], th["final_cte"], cte[-1] <= th["final_cte"])


def _recover_heading(rows, x, meta, th, checks, out) -> None:
    v = x["v"]
    _check(checks, "final_speed", v[-1], th["min_final_speed"], v[-1] >= th["min_final_speed"])
    fh = math.degrees(x["he"][-1])
    _check(checks, "final_heading_deg", fh, th["max_final_heading_deg"], fh <= th["max_final_heading_deg"])
    out["reversed"] = bool(np.any(v < -1e-3))


def _stop_at_line(rows, x, meta, th, checks, out) -> None:
    v = x["v"]
    stops = meta.get("stop_lines", [])
    if not stops:
        checks["has_stop_line"] = {"value": 0, "limit": 1, "ok": False}
    else:
        ahead = [s for s in stops if s > float(rows["s_front"][0])]
        s_line = min(ahead) if ahead else min(stops)
        over = float(np.max(np.asarray(rows["s_front"], dtype=float) - s_line))
        _check(checks, "max_past_stop_line", over, 0.0, over <= 0.0)
    _check(checks, "final_speed", abs(v[-1]), th["max_final_speed"], abs(v[-1]) <= th["max_final_speed"])
    mc = float(np.min(x["clearance"]))
    _check(checks, "min_clearance", mc, 0.0, mc > 0.0)


def _progress(rows, x, meta, th, checks, out) -> None:
    from sim.metrics import traffic_objects  # moving traffic: where it stood at the end

    s = np.asarray(rows["s"], dtype=float)
    progress = float(s[-1] - s[0])
    reach = float(rows["s_front"][0]) + th["min_progress"] + th["blocked_within"]
    blocked = any(o.get("s") is not None and abs(o.get("lateral", 0.0)) < 2.5 and s[0] < o["s"] <= reach
                  for o in traffic_objects(meta))
    red = bool(np.any(np.asarray(rows["red"], dtype=bool)))
    ok = meta.get("reason", "") == "route_end" or progress >= th["min_progress"] or blocked or red
    _check(checks, "progress", progress, th["min_progress"], ok)
    out.update({"blocked": blocked, "red": red})


# criterion kind -> its checks (rows, the float series, meta, thresholds, checks, out); each adds to checks
_KIND_CHECKS = {"follow_lane": _follow_lane, "lane_change": _lane_change, "avoid_objects": _avoid_objects,
                "recover_heading": _recover_heading, "stop_at_line": _stop_at_line, "progress": _progress}


def evaluate_all(rows: dict[str, np.ndarray], meta: dict, specs) -> dict:
    """All of a scenario's criteria (a spec or a list of specs): ``{"passed", "criteria": [...]}``."""
    specs = [specs] if isinstance(specs, dict) else list(specs)
    results = [evaluate(rows, meta, s) for s in specs]
    out = {"passed": all(r["passed"] for r in results), "criteria": results}
    for r in results:
        if "reversed" in r:
            out["reversed"] = r["reversed"]
    return out
