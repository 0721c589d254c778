"""Co-simulation benchmark: closed loop on the straight road with frozen vehicles.

``bench_cosim(planner)`` runs the loop for ``steps`` SUMO steps with
``n_vehicles`` frozen vehicles (lanes 0 and 2, the ego follows lane 1) and
reports the loop's throughput and its split, all measured inside the loop.
"""

from __future__ import annotations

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


def bench_cosim(planner: Any, steps: int = 500, n_vehicles: int = 50, record_cost: bool = False,
                quick: bool = False) -> dict:
    """``{"cosim_steps_per_s", "sumo_step_ms_p50", "observe_ms_p50", "plan_ms_p50", "cosim_steps", ...}``.

    Throughput counts the whole loop (SUMO step, observation, plan, checks,
    record) but not SUMO's start-up. ``record_cost`` adds the per-step cost
    terms of the plan (a diagnostic of the record, off by default).
    ``planner``: a PlannerNet (its fast plan, :func:`planner.runtime.compiled.fast_plan`, is used, as
    in ``rnnplan episode``) or any object with ``plan(scene)`` and ``cfg``.
    ``quick``: 150 steps (for tests).
    """
    import torch

    from planner.model import PlannerNet
    from sim.planners import NetPlanner
    from sim.loop import run_episode

    if quick:
        steps = min(steps, 150)
    if isinstance(planner, PlannerNet):
        planner = NetPlanner(planner)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the planner runs on one thread (issue 3's speed target)

    sc = bench_scenario(n_vehicles, steps)
    # an episode that ends early (off-road, collision) is restarted, so every
    # planner is measured over the same number of steps
    n, wall, ends = 0, 0.0, []
    cols: dict[str, list] = {"sumo_ms": [], "observe_ms": [], "plan_ms": []}
    try:
        for _ in range(50):
            rec = run_episode(sc, planner, record_cost=record_cost, plans_every=1e9, max_steps=steps - n)
            c = rec.columns()
            for key in cols:
                cols[key].append(c[key])
            n += len(rec.rows)
            wall += rec.timing["loop_wall_s"]
            ends.append(rec.meta["reason"])
            if n >= steps:
                break
    finally:
        torch.set_num_threads(threads)
    med = {k: float(np.nanmedian(np.concatenate(v))) for k, v in cols.items()}
    return {
        "cosim_steps_per_s": n / wall,
        "sumo_step_ms_p50": med["sumo_ms"],
        "observe_ms_p50": med["observe_ms"],
        "plan_ms_p50": med["plan_ms"],
        "cosim_steps": n,
        "cosim_vehicles": n_vehicles,
        "cosim_episodes": len(ends),
        "cosim_early_ends": sum(e not in ("time_limit",) for e in ends),
    }
