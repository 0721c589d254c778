"""Episode records on disk and the metrics computed from them.

A run folder holds:

- ``trajectory.csv``: one row per SUMO step, columns :data:`sim.loop.COLUMNS`
  (SI units, radians; booleans 0/1; ``lane`` is SUMO's lane id) and the
  planner's ``info_*``;
- ``timing.csv``: per step ``step`` and the wall-clock
  :data:`sim.loop.TIMING_COLUMNS` [ms] (``plan_ms``, ``observe_ms``,
  ``sumo_ms``), kept apart so that ``trajectory.csv``, ``config.json`` and
  ``metrics.json`` are byte-identical when the same command runs twice;
- ``config.json``: the resolved scenario, planner config, seed, vehicle,
  frozen boxes, route geometry (world polylines), end reason;
- ``plans.json``: a few planned horizons (world frame) for the plot;
- ``traffic.csv`` (moving traffic only): per step the vehicles near the ego,
  columns :data:`sim.loop.TRAFFIC_COLUMNS`; :func:`load_record` hands them to
  the metrics as ``meta["_traffic"]`` (``(K, 8)``, not in ``config.json``);
- ``metrics.json``: :func:`compute_metrics` of the two above (no timings);
- ``timing.json``: :func:`timing_metrics` (plan/observe/SUMO step
  percentiles [ms]) and ``loop_wall_s``;
- ``fcd.xml``: SUMO's FCD output (its header comment names the file
  ``fcd.xml``, not the temporary folder it was written in, and holds
  SUMO's time of writing), and ``vtypes.add.xml`` with the vehicle
  types it refers to;
- ``replay.sumocfg`` (beside ``fcd.xml``): ``sumo-gui -c replay.sumocfg``
  replays the episode with SUMO's fcd-replay device (:mod:`sim.replay`);
- ``plot.png``: :func:`sim.plot.plot_episode`.

Metrics are pure functions of ``trajectory.csv`` + ``config.json``
(:func:`load_record` then :func:`compute_metrics`), never live SUMO queries.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from sim import criteria, metrics
from sim.errors import SimError
from sim.loop import COLUMNS, TIMING_COLUMNS, TRAFFIC_COLUMNS, EpisodeRecord
from sim.replay import write_replay

STRING_COLUMNS = ("lane",)
BOOL_COLUMNS = ("collision", "offroad", "sumo_collision", "red", "reversed")


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def write_json(path: Path, data) -> None:
    Path(path).write_text(json.dumps(_jsonable(data), indent=2) + "\n")


def _pct(a: np.ndarray, q: float) -> float | None:
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if len(a) else None


def compute_metrics(rows: dict[str, np.ndarray], meta: dict) -> dict:
    """Episode metrics from the record columns and metadata (pure).

    Keys: passed (and its alias success), collision, offroad, reason, steps,
    duration_s, distance_m, cte_mean/p95 [m], heading_err_mean/p95 [deg],
    speed_err_mean [m/s], min_clearance [m], reversed, sumo_collision_steps (SUMO's lane-based check,
    a cross-check: 1 where the ego passes a car SUMO has on its lane, collision-free,
    ``tests/sim/test_sumo_collision_flag.py``),
    cost_mean (median of the plans' costs), criteria (per-criterion checks),
    and :func:`sim.metrics.episode_metrics`: score (0..100, nuPlan-style),
    score_multipliers, score_terms, progress_m, progress_ref_m [m],
    progress_ratio, min_ttc_s [s], backward_1s_max_m [m], comfort, jerk_p95
    [m/s^3], speed_over_limit_mean [m/s], collisions_per_km, executed_cost,
    executed_cost_terms. No wall-clock figure (:func:`timing_metrics`): the
    same record gives the same metrics, byte for byte.
    """
    t = np.asarray(rows["t"], dtype=float)
    cte = np.abs(np.asarray(rows["lateral"], dtype=float))
    he = np.degrees(np.abs(np.asarray(rows["heading_err"], dtype=float)))
    v = np.asarray(rows["v"], dtype=float)
    vd = np.asarray(rows["vd"], dtype=float)
    crit = criteria.evaluate_all(rows, meta, meta["scenario"]["criterion"])
    clear = np.asarray(rows["clearance"], dtype=float)
    out = {
        "scenario": meta["scenario"]["name"],
        "passed": bool(crit["passed"]),
        "collision": bool(np.any(np.asarray(rows["collision"], bool))),
        "offroad": bool(np.any(np.asarray(rows["offroad"], bool))),
        "reason": meta.get("reason"),
        "steps": int(len(t)),
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "distance_m": metrics.path_length(rows),
        "cte_mean": float(cte.mean()) if len(t) else None, "cte_p95": _pct(cte, 95),
        "heading_err_mean_deg": float(he.mean()) if len(t) else None, "heading_err_p95_deg": _pct(he, 95),
        "speed_err_mean": float(np.abs(v - vd).mean()) if len(t) else None,
        "min_clearance": float(clear.min()) if len(t) and np.isfinite(clear).any() else None,
        "final_speed": float(v[-1]) if len(t) else None,
        "reversed": bool(np.any(v < -1e-3)),
        "sumo_collision_steps": int(np.sum(np.asarray(rows["sumo_collision"], bool))),
        "cost_mean": _pct(rows["cost_total"], 50) if np.isfinite(np.asarray(rows["cost_total"], float)).any()
        else None,
        "criteria": crit["criteria"],
    }
    out["success"] = out["passed"]
    out.update(metrics.episode_metrics(rows, meta))
    return out


def timing_metrics(rows: dict[str, np.ndarray]) -> dict:
    """Wall-clock figures of a record's steps [ms]: plan_ms_p50/p95/max, observe_ms_p50, sumo_step_ms_p50
    (None where a record has none: an old one, or a planner that never planned)."""
    def col(c):
        return rows[c] if c in rows else np.zeros(0)

    return {"plan_ms_p50": _pct(col("plan_ms"), 50), "plan_ms_p95": _pct(col("plan_ms"), 95),
            "plan_ms_max": _pct(col("plan_ms"), 100),
            "observe_ms_p50": _pct(col("observe_ms"), 50), "sumo_step_ms_p50": _pct(col("sumo_ms"), 50)}


def write_csv(path: Path, rec: EpisodeRecord, columns: tuple | None = None) -> None:
    """``trajectory.csv`` (:data:`COLUMNS` and the ``info_*``), or the given ``columns`` (``timing.csv``)."""
    cols = COLUMNS + tuple(rec.info_columns()) if columns is None else tuple(columns)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rec.rows:
            out = []
            for c in cols:
                val = r.get(c, math.nan)
                if c in BOOL_COLUMNS:
                    out.append(int(bool(val)))
                elif isinstance(val, str):
                    out.append(val)
                elif isinstance(val, (int, np.integer)) and not isinstance(val, bool):
                    out.append(int(val))
                else:
                    out.append(repr(float(val)))
            w.writerow(out)


def read_csv(path: Path, columns: tuple = COLUMNS) -> dict[str, np.ndarray]:
    """``trajectory.csv`` -> ``{column: (S,) array}`` (floats, bools, strings for ``lane``).

    ``columns`` must be there; ``info_*`` and timing columns (records
    written before ``timing.csv``) are read too. Raises :class:`SimError`
    naming the file and row for a damaged file (a row cut short or too
    long, a missing column, a number that is not one).
    """
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        header = list(reader.fieldnames or [])
    missing = [c for c in columns if c not in header]
    if missing:
        raise SimError(f"{path}: no column {', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''}")
    for i, r in enumerate(rows):
        if None in r or None in r.values():
            raise SimError(f"{path}: row {i + 2} has {len(r) - (None in r) - sum(v is None for v in r.values())}"
                           f" fields for {len(header)} columns (a truncated or damaged file)")
    out = {}
    extra = [c for c in header if c.startswith("info_") or (c in TIMING_COLUMNS and c not in columns)]
    for c in tuple(columns) + tuple(extra):
        vals = [r[c] for r in rows]
        if c in STRING_COLUMNS:
            out[c] = np.array(vals, dtype=object)
        elif c in BOOL_COLUMNS:
            out[c] = np.array([v not in ("0", "", "False") for v in vals], dtype=bool)
        else:
            try:
                out[c] = np.array([float(v) for v in vals], dtype=float)
            except ValueError:
                i = next(i for i, v in enumerate(vals) if not _is_float(v))
                raise SimError(f"{path}: row {i + 2}, column {c}: {vals[i]!r} is not a number") from None
    return out


def _is_float(v: str) -> bool:
    try:
        float(v)
    except ValueError:
        return False
    return True


def load_record(run_dir: str | Path) -> tuple[dict[str, np.ndarray], dict, list]:
    """``(columns, meta, plans)`` of a run folder, for recomputing metrics and plots.

    The columns hold ``timing.csv``'s (:data:`TIMING_COLUMNS`) merged by
    step (a ``timing.csv`` of other steps raises :class:`SimError`); a
    record without timings has them NaN.
    """
    d = Path(run_dir)
    meta = json.loads((d / "config.json").read_text())
    plans = json.loads((d / "plans.json").read_text()) if (d / "plans.json").is_file() else []
    rows = read_csv(d / "trajectory.csv")
    if (d / "timing.csv").is_file():
        timing = read_csv(d / "timing.csv", ("step",) + TIMING_COLUMNS)
        if not np.array_equal(timing["step"], rows["step"]):
            raise SimError(f"{d / 'timing.csv'}: its {len(timing['step'])} steps are not trajectory.csv's "
                           f"{len(rows['step'])}")
        rows.update({c: timing[c] for c in TIMING_COLUMNS})
    for c in TIMING_COLUMNS:
        rows.setdefault(c, np.full(len(rows["step"]), math.nan))
    if (d / "traffic.csv").is_file():
        t = read_csv(d / "traffic.csv", TRAFFIC_COLUMNS)
        meta["_traffic"] = np.stack([t[c] for c in TRAFFIC_COLUMNS], -1).reshape(-1, len(TRAFFIC_COLUMNS))
    return rows, meta, plans


def traffic_array(rec: EpisodeRecord) -> np.ndarray:
    """``rec.traffic`` as ``(K, 8)`` floats, columns :data:`sim.loop.TRAFFIC_COLUMNS` (as in ``traffic.csv``)."""
    return np.array(rec.traffic, dtype=np.float64).reshape(-1, len(TRAFFIC_COLUMNS))


def metrics_meta(rec: EpisodeRecord, meta: dict | None = None) -> dict:
    """The ``meta`` that :func:`compute_metrics` takes for ``rec``: with moving traffic's ``_traffic``."""
    meta = rec.meta if meta is None else meta
    return {**meta, "_traffic": traffic_array(rec)} if metrics.moving(meta) else meta


def save_episode(rec: EpisodeRecord, run_dir: str | Path, extra_config: dict | None = None,
                 plot: bool = True) -> dict:
    """Write trajectory.csv, timing.csv, config.json, plans.json, metrics.json, timing.json, vtypes.add.xml,
    replay.sumocfg (where ``run_dir`` holds the episode's fcd.xml already) and plot.png into ``run_dir``;
    returns the metrics with the timing figures (:func:`timing_metrics`) added."""
    d = Path(run_dir)
    d.mkdir(parents=True, exist_ok=True)
    write_csv(d / "trajectory.csv", rec)
    write_csv(d / "timing.csv", rec, ("step",) + TIMING_COLUMNS)
    meta = {**rec.meta, **(extra_config or {})}
    write_json(d / "config.json", meta)
    write_json(d / "plans.json", rec.plans)
    if metrics.moving(meta):
        write_traffic(d / "traffic.csv", rec)
    write_vtypes(d / "vtypes.add.xml", meta)
    write_replay(d, meta)
    cols = rec.columns()
    scores = compute_metrics(cols, metrics_meta(rec, meta))
    write_json(d / "metrics.json", scores)
    timing = {**timing_metrics(cols), **rec.timing}
    write_json(d / "timing.json", timing)
    if plot:
        from sim.plot import plot_episode
        plot_episode(cols, meta, rec.plans, d / "plot.png", metrics=scores)
    return {**scores, **timing}


def write_traffic(path: Path, rec: EpisodeRecord) -> None:
    """``traffic.csv``: ``rec.traffic``'s rows, :data:`sim.loop.TRAFFIC_COLUMNS` (step and object as integers)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRAFFIC_COLUMNS)
        for r in rec.traffic:
            w.writerow([int(r[0]), int(r[1]), *(repr(float(x)) for x in r[2:])])


def write_vtypes(path: Path, meta: dict) -> None:
    """The vehicle types ``fcd.xml`` refers to, so ``--device.fcd-replay.file`` can replay it."""
    from sim.backend import EGO_TYPE, FROZEN_TYPE

    veh = meta["vehicle"]
    sizes = sorted({(o["length"], o["width"]) for o in meta.get("objects", [])})  # as in sim.backend.SumoBackend._vehicle_types
    lines = [f'    <vType id="{EGO_TYPE}" length="{veh["length"]}" width="{veh["width"]}" minGap="0" color="red"/>']
    lines += [f'    <vType id="{FROZEN_TYPE}{j}" length="{length}" width="{width}" minGap="0" color="grey"/>'
              for j, (length, width) in enumerate(sizes)]
    Path(path).write_text("<additional>\n" + "\n".join(lines) + "\n</additional>\n")


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def atomic_dir(final: str | Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``final``; on success it replaces ``final``, on error it is removed.

    The folder gets the mode a ``mkdir`` would give it (0777 less the umask).

    So a failed run never leaves a half-written run folder. It replaces a
    folder only (callers decide which: :func:`sim.checks.output_dir`); a
    file at ``final`` raises :class:`SimError` before anything is written.
    """
    final = Path(final).resolve()
    if final.exists() and not final.is_dir():
        raise SimError(f"{final}: is a file, not a folder; not replaced")
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    tmp.chmod(0o777 & ~_umask())  # mkdtemp makes it private (0700); a record is a folder like any other
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if final.exists():
        old = final.with_name(f".{final.name}.old.{os.getpid()}")
        final.rename(old)
    tmp.rename(final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
