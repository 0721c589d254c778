"""Training curve from a run's ``metrics.csv``."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from sim.errors import SimError  # noqa: E402


def plot_training(run_dir: str | Path, out: str | Path) -> Path:
    """Held-out log-cost and cost terms per epoch; returns the written path."""
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        raise SimError(f"{path}: no such file (is {run_dir} a training run?)")
    rows = list(csv.DictReader(open(path)))
    if not rows:
        raise SimError(f"{path}: no epochs recorded yet")
    ep = [int(r["epoch"]) for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    a.plot(ep, [float(r["train_loss"]) for r in rows], label="train loss")
    a.plot(ep, [float(r["eval_log_cost"]) for r in rows], label="held-out mean log(1 + cost/T)")
    a.set_xlabel("epoch")
    a.legend()
    a.grid(alpha=0.3)
    for term in ("cte", "he", "ve", "col", "bnd"):
        b.semilogy(ep, [max(float(r[f"eval_{term}"]), 1e-3) for r in rows], label=term)
    b.set_xlabel("epoch")
    b.set_title("held-out mean weighted cost terms")
    b.legend(ncol=5, fontsize=8)
    b.grid(alpha=0.3)
    fig.suptitle(f"training: {Path(run_dir).name}")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
