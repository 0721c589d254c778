"""Widening a trained planner without changing a single plan.

A fine-tuning run may start from a checkpoint whose layers are narrower than
its own (``planner.model.hidden``, ``poly_embed``, ``obj_embed``): every old
weight is copied into the top-left block of the wider layer, the weights by
which the *new* units feed the *old* ones are zero, the new units' own rows
keep the wider network's random initialisation, and the head reads nothing
from them. The old units therefore compute exactly what they did, so the
widened network plans as the checkpoint did, while the new units carry a
gradient from the first step (their outputs reach the loss through the head's
new columns, which start at zero but not frozen). This is the function-
preserving growth of Net2Net (Chen et al., 2016) with zero outgoing weights
instead of split units.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from planner.config import ModelConfig
from planner.model import LANE_INPUTS, STATE_INPUTS, PlannerNet

WIDENED = ("hidden", "poly_embed", "obj_embed")
# the model fields a grown checkpoint may change besides WIDENED: more hypotheses, and the reverse gear
GROWN = ("hypotheses", "hypothesis_spread", "reverse_hypotheses", "reverse_steps", "reverse_speed", "reverse_margin")


def narrowed(old: ModelConfig, new: ModelConfig) -> list[str]:
    """The :data:`WIDENED` sizes that ``new`` has smaller than ``old`` (which widening cannot do)."""
    return [name for name in WIDENED if getattr(new, name) < getattr(old, name)]


def widen_state(src: dict[str, Tensor], old: ModelConfig, new: ModelConfig,
                fresh: dict[str, Tensor]) -> dict[str, Tensor]:
    """``src`` (a state dict of the ``old`` model) placed into ``fresh`` (the ``new`` model's initial state).

    ``old`` and ``new`` may differ only in :data:`WIDENED`, each no smaller in
    ``new``. Returns a state dict for the ``new`` model whose plans equal the
    ``old`` model's to float rounding.
    """
    for name in narrowed(old, new):
        raise ValueError(f"model.{name}: {getattr(new, name)} is narrower than the checkpoint's {getattr(old, name)}")
    h, h2 = old.hidden, new.hidden
    idx = torch.arange
    poly, obj = idx(old.poly_embed), idx(old.obj_embed)
    hid = idx(h)
    ctx_in = torch.cat((idx(STATE_INPUTS), STATE_INPUTS + poly, STATE_INPUTS + new.poly_embed + obj))
    gates = lambda n: torch.cat([g * h2 + hid for g in range(n)])  # noqa: E731  rows of stacked gates
    # (rows kept, columns kept) of each 2-D weight in the new layer; its bias takes the same rows
    blocks: dict[str, tuple[Tensor | None, Tensor | None]] = {
        "poly_mlp.0": (poly, None), "poly_mlp.2": (poly, poly),
        "obj_mlp.0": (obj, None), "obj_mlp.2": (obj, obj),
        "ctx_mlp.0": (hid, ctx_in), "h0": (hid, hid), "head": (None, hid),
    }
    for prefix, suffix in (("cell", ""), ("rnn", "_l0")):  # the feedback GRUCell/LSTMCell or the plain GRU/LSTM
        if f"{prefix}.weight_hh{suffix}" not in src:
            continue
        n = src[f"{prefix}.weight_hh{suffix}"].shape[0] // h
        tail = src[f"{prefix}.weight_ih{suffix}"].shape[1] - h  # time (and feedback features) after the context
        blocks[f"{prefix}.weight_ih{suffix}"] = (gates(n), torch.cat((hid, h2 + idx(tail))))
        blocks[f"{prefix}.weight_hh{suffix}"] = (gates(n), hid)
        blocks[f"{prefix}.bias_ih{suffix}"] = (gates(n), None)
        blocks[f"{prefix}.bias_hh{suffix}"] = (gates(n), None)
    out = {}
    for key, value in fresh.items():
        if key not in src:
            raise KeyError(key)
        layer = key.rsplit(".", 1)[0] if key.endswith((".weight", ".bias")) else key
        rows, cols = blocks.get(layer, blocks.get(key, (None, None)))
        w = value.clone()
        s = src[key]
        r = rows if rows is not None else idx(w.shape[0])
        if w.dim() == 1:
            w[r] = s
        else:
            c = cols if cols is not None else idx(w.shape[1])
            w[r] = 0.0  # the old units read nothing from the new ones
            w[r[:, None], c[None, :]] = s
        out[key] = w
    return out


def transfer_state(src: PlannerNet, net: PlannerNet) -> None:
    """Load ``src``'s weights into ``net``, a model grown from it, so that ``net`` plans as ``src`` did.

    ``net`` may have more hypotheses (the added ones keep ``net``'s own offsets,
    seeded, zero with ``hypothesis_spread 0``; the gear adds no weights),
    ``object_lane`` switched on (the new inputs enter with zero weights), and
    wider layers (:func:`widen_state`); the caller checks that nothing else differs.
    """
    m, old = net.cfg.model, src.cfg.model
    state = src.state_dict()
    own = net.state_dict()
    for name in ("hyp_h0", "hyp_input"):
        # added hypotheses keep their own seeded offsets; the source's carry over row by row
        if name in own:
            rows = own[name].clone()
            if name in state:
                rows[:state[name].shape[0]] = state[name]
            state[name] = rows
    if m.object_lane and not old.object_lane:
        w = state["obj_mlp.0.weight"]
        state["obj_mlp.0.weight"] = torch.cat((w, w.new_zeros(w.shape[0], LANE_INPUTS)), 1)
    if any(getattr(m, k) != getattr(old, k) for k in WIDENED):
        state = widen_state(state, old, m, own)
    net.load_state_dict(state)


def grown(src: PlannerNet, seed: int = 0, **model) -> PlannerNet:
    """``src`` with its :class:`ModelConfig` fields changed by ``model`` (``hypotheses``,
    ``hypothesis_spread``, the reverse gear's fields), in eval mode.

    The added hypotheses' offsets are drawn from ``seed`` times the spread, so
    with ``hypothesis_spread=0`` every hypothesis plans the source's plan and a
    reverse hypothesis is its copy in reverse gear (:meth:`PlannerNet.forward_twin`).
    """
    for key in model:
        if key not in GROWN:
            raise ValueError(f"model.{key} cannot change when growing a checkpoint (only {', '.join(GROWN)})")
    cfg = dataclasses.replace(src.cfg, model=dataclasses.replace(src.cfg.model, **model))
    cfg.validate()
    if cfg.model.hypotheses < src.cfg.model.hypotheses:
        raise ValueError(f"model.hypotheses={cfg.model.hypotheses} is fewer than the checkpoint's "
                         f"{src.cfg.model.hypotheses}")
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        net = PlannerNet(cfg)
    transfer_state(src, net)
    return net.eval()
