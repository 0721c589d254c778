"""Scene-generation benchmark: ``scenes_per_s`` for ``rnnplan bench``.

Generates scenes from the shipped OSM-derived ``spreewaldring`` network
(3.5 km of track with ramps, edges from 1 m to 1.4 km) on one thread. The
route pool is warmed by a first call, so the figure is the steady-state rate
that a training run drawing scene files repeatedly sees; the first (cold)
call's rate, which includes building the route geometry, is reported beside it.
"""

from __future__ import annotations

import torch


def bench_scenes(cfg, quick: bool = False) -> dict:
    """``{"scenes_per_s", "scenes_per_s_cold", "scenes_bench_count"}`` for ``cfg: PlannerConfig``."""
    from sim.scenario import NETWORK_DIR
    from sim.scenes import generate

    torch.set_num_threads(1)
    count = 1000 if quick else 5000
    net = str(NETWORK_DIR / "spreewaldring.net.xml")
    _, cold = generate([net], count, 1, cfg)
    _, warm = generate([net], count, 2, cfg)
    return {"scenes_per_s": warm["scenes_per_s"], "scenes_per_s_cold": cold["scenes_per_s"],
            "scenes_bench_count": count}
