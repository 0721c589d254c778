"""Co-simulation benchmark: closed loop on the straight road with frozen vehicles.

``bench_cosim(planner)`` runs the loop for ``steps`` SUMO steps with
``n_vehicles`` frozen vehicles (lanes 0 and 2, the ego follows lane 1) and
reports the loop's throughput and its split, all measured inside the loop.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np


def bench_scenario(n_vehicles: int = 50, steps: int = 500, vd: float = 5.0):
    """The benchmark Scenario: ego on the middle lane of ``straight``, vehicles alternating on lanes 0 and 2."""
    from sim.scenario import from_dict, NETWORK_DIR

    per_lane = (n_vehicles + 1) // 2
    spacing = 390.0 / max(per_lane, 1)
    objects = []
    for i in range(n_vehicles):
        lane = 0 if i % 2 == 0 else 2
        s = 5.0 + spacing * (i // 2) + 3.0
        edge, pos = ("S0", s) if s < 197.0 else ("S1", min(s - 200.0 + 3.0, 197.0))
        objects.append({"edge": edge, "lane": lane, "pos": pos})
    data = {"name": "bench_cosim", "network": str(NETWORK_DIR / "straight.net.xml"), "route": ["S0", "S1"],
            "target_lane": 1, "ego": {"lane": 1, "pos": 5.0, "v0": vd, "h0_deg": 0.0}, "vd": vd,
            "objects": objects, "time_limit": steps * 0.1 + 1e-6, "criterion": {"kind": "follow_lane"}}
    return from_dict(data, name="bench_cosim")


def bench_cosim(planner: Any, steps: int = 500, n_vehicles: int = 50, record_cost: bool = False) -> dict:
    """``{"cosim_steps_per_s", "sumo_step_ms_p50", "observe_ms_p50", "plan_ms_p50", "steps", "n_vehicles"}``.

    Throughput counts the whole loop (SUMO step, observation, plan, checks,
    record) but not SUMO's start-up. ``record_cost`` adds the per-step cost
    terms of the plan (a diagnostic of the record, off by default).
    """
    from sim.loop import run_episode

    sc = bench_scenario(n_vehicles, steps)
    rec = run_episode(sc, planner, record_cost=record_cost, plans_every=1e9)
    cols = rec.columns()
    n = len(rec.rows)
    return {
        "cosim_steps_per_s": n / rec.meta["loop_wall_s"],
        "sumo_step_ms_p50": float(np.nanmedian(cols["sumo_ms"])),
        "observe_ms_p50": float(np.nanmedian(cols["observe_ms"])),
        "plan_ms_p50": float(np.nanmedian(cols["plan_ms"])),
        "steps": n,
        "n_vehicles": n_vehicles,
        "end": rec.meta["reason"],
    }
