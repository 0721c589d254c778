"""Growing a trained planner without changing a single plan: more hypotheses and the reverse gear.

``rnnplan grow`` and ``train.reverse_gear`` add hypotheses to a trained
network (the reverse gear is one: a copy of the trained plan driven in
reverse for its first steps, chosen by cost); ``train.init`` may also switch
the lane-relative object inputs on. The added parts start where they change
nothing (zero offsets, zero input weights), so the grown network plans as
the checkpoint did.
"""

from __future__ import annotations

import dataclasses

import torch

from planner.model import LANE_INPUTS, PlannerNet

# the model fields a grown checkpoint may change: more hypotheses, and the reverse gear
GROWN = ("hypotheses", "reverse_hypotheses")


def transfer_state(src: PlannerNet, net: PlannerNet) -> None:
    """Load ``src``'s weights into ``net``, a model grown from it, so that ``net`` plans as ``src`` did.

    ``net`` may have more hypotheses (the added ones keep ``net``'s own offsets,
    zero in a new network; the gear adds no weights) and
    ``object_lane`` switched on (the new inputs enter with zero weights); the
    caller checks that nothing else differs.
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
    net.load_state_dict(state)


def grown(src: PlannerNet, **model) -> PlannerNet:
    """``src`` with its :class:`ModelConfig` fields changed by ``model`` (``hypotheses``,
    ``reverse_hypotheses``), in eval mode.

    The added hypotheses' offsets are zero, so every hypothesis plans the
    source's plan and a reverse hypothesis is its copy in reverse gear
    (:meth:`PlannerNet.forward_twin`).
    """
    for key in model:
        if key not in GROWN:
            raise ValueError(f"model.{key} cannot change when growing a checkpoint (only {', '.join(GROWN)})")
    cfg = dataclasses.replace(src.cfg, model=dataclasses.replace(src.cfg.model, **model))
    cfg.validate()
    if cfg.model.hypotheses < src.cfg.model.hypotheses:
        raise ValueError(f"model.hypotheses={cfg.model.hypotheses} is fewer than the checkpoint's "
                         f"{src.cfg.model.hypotheses}")
    with torch.random.fork_rng():  # its own initial weights are all replaced: building it leaves the caller's stream
        net = PlannerNet(cfg)
    transfer_state(src, net)
    return net.eval()
