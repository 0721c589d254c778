"""Planner checkpoints: network weights plus the PlannerConfig that shapes them."""

from __future__ import annotations

from pathlib import Path

import torch

from planner.config import ConfigError, PlannerConfig, from_dict, to_dict
from planner.model import PlannerNet

FORMAT = "rnnplan.planner/1"
DEFAULT_CHECKPOINT = Path(__file__).parent / "models" / "default.pt"


class CheckpointError(ValueError):
    """A checkpoint file is missing, corrupt, or does not match the model it claims."""


def save_planner(net: PlannerNet, path: str | Path, meta: dict | None = None) -> None:
    """Write ``net`` with its config, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": FORMAT, "planner_config": to_dict(net.cfg), "meta": meta or {},
                "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()}}, tmp)
    tmp.replace(path)


def load_planner(path: str | Path | None = None) -> PlannerNet:
    """Load a planner (``None``: the shipped default model), in eval mode."""
    path = Path(path) if path is not None else DEFAULT_CHECKPOINT
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        fmt = payload.get("format") if isinstance(payload, dict) else None
        raise CheckpointError(f"{path}: not an rnnplan planner checkpoint (format {fmt!r})")
    try:
        cfg = from_dict(PlannerConfig, payload["planner_config"])
        net = PlannerNet(cfg)
    except (ConfigError, KeyError, TypeError) as e:
        raise CheckpointError(f"{path}: bad planner config in checkpoint: {e}") from None
    weights = payload.get("state_dict")
    bad = mismatch(net, weights)
    if bad:
        raise CheckpointError(f"{path}: weights do not match the model in its config ({bad})")
    net.load_state_dict(weights)
    net.eval()
    return net


def mismatch(net: torch.nn.Module, weights) -> str | None:
    """How ``weights`` (a state dict) do not fit ``net``, in one line; None when they do.

    Names the first few tensors of another shape, missing and unexpected,
    as torch's own message takes a line per tensor after a header line.
    """
    if not isinstance(weights, dict) or not all(isinstance(v, torch.Tensor) for v in weights.values()):
        return "no tensor weights in it"
    want = net.state_dict()
    groups = {
        "of another shape (file vs config)": [f"{k} {_dims(weights[k])} vs {_dims(v)}" for k, v in want.items()
                                              if k in weights and weights[k].shape != v.shape],
        "missing": [k for k in want if k not in weights],
        "unexpected": [k for k in weights if k not in want],
    }
    return "; ".join(f"{len(ks)} tensor{'s' * (len(ks) > 1)} {what}: {', '.join(ks[:3])}{', ...' * (len(ks) > 3)}"
                     for what, ks in groups.items() if ks) or None


def _dims(t: torch.Tensor) -> str:
    return "x".join(map(str, t.shape)) or "scalar"
