"""Plot of a few planned trajectories on synthetic scenes (open loop)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from planner.config import SyntheticConfig  # noqa: E402
from planner.model import PlannerNet, plan_cost, trajectory  # noqa: E402
from planner.optimize import ControlOptimizer  # noqa: E402
from planner.synthetic import generate  # noqa: E402


def plot_plans(net: PlannerNet, seed: int, path: Path, count: int = 8) -> None:
    """A grid of ``count`` scenes: road, objects, the network's plan and the optimised reference."""
    scene, _ = generate(count, seed, net.cfg, SyntheticConfig())
    u = net.plan(scene)
    ref = ControlOptimizer(net.cfg, iterations=100, method="lbfgs").optimize(scene, u).controls
    s_net, s_ref = trajectory(scene, u, net.cfg), trajectory(scene, ref, net.cfg)
    c_net = plan_cost(scene, u, net.cfg)["total"]
    c_ref = plan_cost(scene, ref, net.cfg)["total"]
    cols = 4
    fig, axs = plt.subplots((count + cols - 1) // cols, cols, figsize=(4 * cols, 3.2 * ((count + cols - 1) // cols)))
    for i, ax in enumerate(axs.flat):
        if i >= count:
            ax.axis("off")
            continue
        ax.plot(*scene.left[i].T, "k-", lw=1)
        ax.plot(*scene.right[i].T, "k-", lw=1)
        ax.plot(*scene.centerline[i].T, "g--", lw=1, label="target centerline")
        o = scene.objects[i][scene.object_mask[i]]
        ax.plot(o[:, 0], o[:, 1], "rs", ms=3, label="objects")
        ax.plot(s_ref[i, :, 0], s_ref[i, :, 1], "-", color="orange", lw=1.5, label=f"optimised ({c_ref[i]:.0f})")
        ax.plot(s_net[i, :, 0], s_net[i, :, 1], "b.-", ms=3, lw=1, label=f"network ({c_net[i]:.0f})")
        ax.plot(0, 0, "b^")
        v0, h0, vd = scene.state[i].tolist()
        ax.set_title(f"v0 {v0:.1f}  vd {vd:.1f} m/s  h0 {torch.rad2deg(torch.tensor(h0)):.0f}°", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m] (ego frame)", fontsize=8)
        ax.set_ylabel("y [m]", fontsize=8)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(f"Open-loop plans, seed {seed} (cost in brackets)")
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)
