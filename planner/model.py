"""The paper's planner network: polyline MLP, object MLP, GRU, tanh head.

Input normalisation is part of the model (positions / ``POS_SCALE``, speeds /
``SPEED_SCALE``, headings as sin/cos).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math

import torch
from torch import Tensor, nn

from planner import cost as cost_mod
from planner import geometry
from planner.config import ConfigError, DynamicsConfig, PlannerConfig, VehicleConfig
from planner.dynamics import initial_state, rollout, step
from planner.jit import compile_or_eager
from planner.scene import Scene, SceneError

POS_SCALE = 20.0      # positions are divided by this before the network [m]: the polylines' -5..90 m to -0.25..4.5
SPEED_SCALE = 10.0    # speeds are divided by this before the network [m/s]: the scenes' 0..15 m/s to 0..1.5
OBJECT_RANGE = 100.0  # object points farther than this from the ego are masked out of the network's input [m]:
#                       beyond the polylines' 90 m reach ahead, where the collision barrier is zero
REVERSE_STEPS = 3     # planned steps a reverse hypothesis (model.reverse_hypotheses) drives in reverse gear, then
#                       forward: 0.6 s at dynamics.dt 0.2 s, the first leg of a three-point turn
REVERSE_SPEED = 0.5   # the reverse gear engages only in plans that start at most this fast (signed) [m/s]: as a
#                       driver shifts into reverse at standstill; at speed the negated controls would be a 'brake
#                       now, go later' plan whose first step the loop executes again and again
REVERSE_MARGIN = 0.2  # a plan in reverse gear is chosen only when it costs less than (1 - this) times the cheapest
#                       forward plan: near-equal plans would otherwise alternate gears from one re-plan to the next
POLY_EMBED = 128      # the polyline MLP's width (both layers) [units]: about its 3 x 20 x 2 = 120 inputs; every
#                       preset, run and stored model has it (the widening trials, docs/history.md stop 30, varied
#                       model.hidden and model.obj_embed)


def check_config(cfg: PlannerConfig) -> None:
    """:meth:`PlannerConfig.validate`, and the config against this module's constants (which
    planner.config cannot import): the object fade inside the object range, a horizon that holds the
    reverse gear's steps. Raises :class:`ConfigError`."""
    cfg.validate()
    m = cfg.model
    if not m.object_fade < OBJECT_RANGE:
        raise ConfigError(f"model.object_fade={m.object_fade} must be below the object range, {OBJECT_RANGE:g} m "
                          f"(planner.model.OBJECT_RANGE)")
    if m.reverse_hypotheses and REVERSE_STEPS > cfg.dynamics.horizon:
        raise ConfigError(f"model.reverse_hypotheses needs dynamics.horizon={cfg.dynamics.horizon} to be at least "
                          f"the {REVERSE_STEPS} steps driven in reverse gear (planner.model.REVERSE_STEPS)")


class PlannerNet(nn.Module):
    """``plan(scene) -> controls (B, T, 2)`` in [-1, 1]."""

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        check_config(cfg)
        self.cfg = cfg
        m, sc = cfg.model, cfg.scene
        self.poly_mlp = nn.Sequential(
            nn.Linear(3 * sc.n_points * 2, POLY_EMBED), nn.ReLU(),
            nn.Linear(POLY_EMBED, POLY_EMBED), nn.ReLU())
        self.obj_mlp = nn.Sequential(
            nn.Linear(OBJECT_INPUTS + (LANE_INPUTS if m.object_lane else 0), m.obj_embed), nn.ReLU(),
            nn.Linear(m.obj_embed, m.obj_embed), nn.ReLU())
        ctx = STATE_INPUTS + POLY_EMBED + m.obj_embed
        self.ctx_mlp = nn.Sequential(nn.Linear(ctx, m.hidden), nn.ReLU())
        self.h0 = nn.Linear(m.hidden, m.hidden)
        if m.feedback:
            self.cell = nn.GRUCell(m.hidden + 1 + FEEDBACK_FEATURES, m.hidden)
        else:
            self.rnn = nn.GRU(m.hidden + 1, m.hidden, batch_first=True)
        self.head = nn.Linear(m.hidden, 2)
        if m.hypotheses > 1:
            # per-hypothesis offsets of the initial hidden state and (feedback) of the cell's input
            # projection at every step, all zero to start with: hypotheses are grown from a trained plan
            # (planner.grow), which they then plan as it did; training moves only a winner's (ModelConfig.hypotheses)
            def offsets(width: int) -> nn.Parameter:
                return nn.Parameter(torch.zeros(m.hypotheses, width))
            self.hyp_h0 = offsets(m.hidden)
            if m.feedback:
                self.hyp_input = offsets(self.cell.weight_ih.shape[0])
        # start from near-zero controls (hold speed, drive straight): a saturated
        # tanh at initialisation would starve the cost's gradient
        with torch.no_grad():
            self.head.weight.mul_(0.01)
            self.head.bias.zero_()
        t = torch.arange(cfg.dynamics.horizon, dtype=torch.float32) / cfg.dynamics.horizon
        self.register_buffer("time", t[None, :, None], persistent=False)
        if m.reverse_hypotheses:
            # (K, T, 1): -1 where a reverse hypothesis drives in reverse gear (ModelConfig.reverse_hypotheses)
            gear = torch.ones(m.hypotheses, cfg.dynamics.horizon, 1)
            gear[m.hypotheses - m.reverse_hypotheses:, :REVERSE_STEPS] = -1.0
            self.register_buffer("gear", gear, persistent=False)
        else:
            self.register_buffer("gear", None, persistent=False)
        object.__setattr__(self, "_compiled_step", None)  # see compile_training_step

    def encode(self, scene: Scene, segs: geometry.Segments | None = None) -> Tensor:
        """Context vector ``(B, hidden)``; ``segs``: :func:`road_segments` of ``scene`` if already built."""
        m = self.cfg.model
        v0, h0, vd = scene.state.unbind(-1)
        st = torch.stack((v0 / SPEED_SCALE, torch.sin(h0), torch.cos(h0), vd / SPEED_SCALE,
                          (vd - v0) / SPEED_SCALE, (vd == 0).float()), -1)
        polys = torch.cat((scene.centerline, scene.left, scene.right), 1).flatten(1) / POS_SCALE
        obj = scene.objects / POS_SCALE
        dist = torch.linalg.vector_norm(obj, dim=-1, keepdim=True)
        obj = torch.cat((obj, dist), -1)
        if m.object_lane:
            obj = torch.cat((obj, object_lane_offsets(scene, segs)), -1)
        emb = self.obj_mlp(obj) * object_weight(scene, self.cfg)[..., None]  # ReLU output >= 0: masked max-pool
        return self.ctx_mlp(torch.cat((st, self.poly_mlp(polys), emb.amax(1)), -1))

    def forward(self, scene: Scene) -> Tensor:
        """Controls ``(B, T, 2)``: the plan, or with ``model.hypotheses`` K > 1 the chosen of the K (:meth:`select`)."""
        if self.cfg.model.hypotheses == 1:
            return self.proposals(scene)[:, 0]
        return self.select(scene, self.proposals(scene))[0]

    def select(self, scene: Scene, proposals: Tensor, cost: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``proposals (B, K, T, 2)`` -> ``(the chosen (B, T, 2), their costs (B, K))``: the cheapest by the
        network's cost, a plan in reverse gear only by the margin (:meth:`choose`).

        ``cost (B, K)``: the proposals' total costs where the caller has them already.
        The choice carries no gradient; the chosen plan does, so a loss on it trains
        the hypothesis that won each scene (winner-takes-all)."""
        b, k = proposals.shape[:2]
        with torch.no_grad():
            if cost is None:
                cost = plan_cost(repeated(scene, k), proposals.detach().flatten(0, 1), self.cfg)["total"].view(b, k)
            best = self.choose(scene, cost)
        return proposals[torch.arange(b, device=best.device), best], cost

    def choose(self, scene: Scene, cost: Tensor) -> Tensor:
        """``cost (B, K)`` of the hypotheses' plans -> the chosen hypothesis ``(B,)`` (long): the cheapest,
        where a plan in reverse gear must cost less than ``1 - REVERSE_MARGIN`` times the
        cheapest forward one, so near-equal plans do not alternate gears from one re-plan to the next."""
        rank = cost.detach()
        if self.gear is not None:
            rank = torch.where(self.engaged(scene), rank / (1.0 - REVERSE_MARGIN), rank)
        return rank.argmin(1)

    def engaged(self, scene: Scene) -> Tensor:
        """``(B, K)`` bool: which hypotheses start this scene's plan in reverse gear
        (a reverse hypothesis, and ``v0 <= REVERSE_SPEED``); all False without reverse hypotheses."""
        m = self.cfg.model
        b = scene.state.shape[0]
        if self.gear is None:
            return torch.zeros(b, m.hypotheses, dtype=torch.bool, device=scene.state.device)
        slow = scene.state[:, 0] <= REVERSE_SPEED
        return slow[:, None] & (self.gear[None, :, 0, 0] < 0)

    def forward_twin(self) -> "PlannerNet | None":
        """This network without its reverse hypotheses, where each of them repeats a forward one.

        A reverse hypothesis with the same offsets as a forward hypothesis
        (as when the gear was added to a one-plan checkpoint: added offsets
        start at zero) plans exactly that hypothesis's plan wherever
        the gear does not engage (``v0 > REVERSE_SPEED``), and loses the
        tie to it; there the twin plans what this network plans (to float
        rounding: fewer rows, another compiled library) without planning and
        costing the copies. None where the gear hypotheses have offsets of
        their own, or where there is no gear.
        """
        m = self.cfg.model
        if not m.reverse_hypotheses:
            return None
        kf = m.hypotheses - m.reverse_hypotheses
        rows = torch.cat([getattr(self, n).detach() for n in ("hyp_h0", "hyp_input") if hasattr(self, n)], 1)
        if not all(bool((rows[:kf] == r).all(1).any()) for r in rows[kf:]):
            return None
        if kf == 1 and not bool((rows[0] == 0).all()):
            return None  # a one-plan network has no offsets: trained ones of the first hypothesis would be lost
        with torch.random.fork_rng():  # building it must not move the caller's random stream
            twin = PlannerNet(dataclasses.replace(self.cfg, model=dataclasses.replace(m, hypotheses=kf,
                                                                                      reverse_hypotheses=0)))
        own = twin.state_dict()
        twin.load_state_dict({k: (v[:kf] if k in ("hyp_h0", "hyp_input") else v)
                              for k, v in self.state_dict().items() if k in own})
        return twin.train(self.training)

    def _gears(self, scene: Scene) -> Tensor | None:
        """``(B * K, T, 1)``: the sign of every hypothesis's controls at every step (-1: reverse gear)."""
        if self.gear is None:
            return None
        on = self.engaged(scene)[..., None, None]                        # (B, K, 1, 1)
        g = self.gear[None].expand(on.shape[0], -1, -1, -1)
        return torch.where(on, g, torch.ones_like(g)).flatten(0, 1)

    def proposals(self, scene: Scene) -> Tensor:
        """Every hypothesis's plan: ``(B, K, T, 2)`` with ``K = model.hypotheses``."""
        m = self.cfg.model
        k = m.hypotheses
        # the feedback features and the lane offsets project onto the same segments: built once a plan
        segs = road_segments(scene) if m.feedback or m.object_lane else None
        ctx = self.encode(scene, segs)
        gears = self._gears(scene)
        b = ctx.shape[0]
        h_init = self.h0(ctx)
        if k > 1:
            # hypothesis j of scene i at row i * K + j
            ctx, h_init = ctx.repeat_interleave(k, 0), h_init.repeat_interleave(k, 0) + self.hyp_h0.repeat(b, 1)
        if m.feedback:
            if k > 1:
                scene = repeated(scene, k)
                segs = road_segments(scene)
            return self._closed_loop(scene, ctx, segs, h_init, gears).view(b, k, -1, 2)
        bk = ctx.shape[0]
        inp = torch.cat((ctx[:, None, :].expand(bk, self.time.shape[1], ctx.shape[1]),
                         self.time.expand(bk, -1, -1)), -1)
        out, _ = self.rnn(inp, torch.tanh(h_init)[None])
        u = torch.tanh(self.head(out))
        if gears is not None:
            u = u * gears
        return u.view(b, k, -1, 2)

    def _closed_loop(self, scene: Scene, ctx: Tensor, segs: geometry.Segments | None, h_init: Tensor,
                     gears: Tensor | None = None) -> Tensor:
        """Controls ``(B, T, 2)``, one RNN step per control, each fed the pose reached so far;
        ``gears (B, T, 1)``: the sign of each row's controls at each step (:meth:`_gears`), None: forward.

        An open-loop sequence from one context vector has to get every later
        control right without seeing where the earlier ones led; here the
        recurrence is a feedback controller inside the horizon. The pose is
        rolled forward with :func:`planner.dynamics.step`, the same
        integration as the cost's rollout, and gradients flow through it.
        """
        cfg = self.cfg
        k = cfg.model.hypotheses
        state = initial_state(scene.state[:, 0], scene.state[:, 1])
        h = torch.tanh(h_init)
        features = FeedbackFeatures(scene, cfg, segs)
        # The context is the same at every step of a plan and the time adds
        # one scalar times one weight column, so their share of the cell's
        # input projection is computed once per plan (45 % of the per-step
        # multiply-adds of the shipped size); the cell then multiplies only the
        # 13 pose features. Same weights, same sums as nn.GRUCell on the
        # concatenated input.
        w_ih, n_ctx = self.cell.weight_ih, ctx.shape[1]
        gi_ctx = nn.functional.linear(ctx, w_ih[:, :n_ctx], self.cell.bias_ih)
        if k > 1:
            gi_ctx = gi_ctx + self.hyp_input.repeat(ctx.shape[0] // k, 1)
        w_time, w_feat = w_ih[:, n_ctx], w_ih[:, n_ctx + 1:]
        horizon = cfg.dynamics.horizon
        if self._compiled_step is not None and torch.is_grad_enabled():
            steps_fn, chunk = self._compiled_step, TRAINING_CHUNK
        else:
            steps_fn, chunk = feedback_steps, horizon
        gears = None if gears is None else gears.transpose(0, 1)      # (T, B, 1): step by step
        out = []
        for t0 in range(0, horizon, chunk):
            state, h, u = steps_fn(features, state, h, gi_ctx, w_time, self.time[0, t0:t0 + chunk, 0], w_feat,
                                   self.cell.weight_hh, self.cell.bias_hh, self.head.weight, self.head.bias,
                                   cfg.dynamics, cfg.vehicle, None if gears is None else gears[t0:t0 + chunk])
            out.append(u)
        return out[0] if len(out) == 1 else torch.cat(out, 1)

    def compile_training_step(self) -> bool:
        """Run the feedback recurrence under autograd through ``torch.compile`` from now on.

        Returns whether it did (only the feedback recurrence has the step).

        Training spends its time in the 30 feedback steps' forward and
        backward, hundreds of small ops each; Inductor fuses
        ``TRAINING_CHUNK`` steps at a time into a few C++ loops around their
        matrix products (measured at batch 512 on 2 cores: one step per call
        1.55x faster than eager, five per call another 1.3x, ``rnnplan
        bench``). The first call compiles (~1 min; a few seconds from
        PyTorch's disk cache); plans without a gradient (evaluation, the
        closed loop) keep the eager recurrence. Results agree with the eager
        recurrence to float rounding, which the recurrence amplifies where a
        pose sits at a switch of nearest segment or object (measured: plan
        costs within 3e-4 relative, gradients within 0.3 % of their largest).
        """
        if not self.cfg.model.feedback:
            return False
        object.__setattr__(self, "_compiled_step", compile_or_eager(feedback_steps, "the training recurrence"))
        return True

    def check_scene(self, scene: Scene) -> None:
        """Raise :class:`SceneError` naming the mismatch where ``scene``'s sizes are not this network's config's.

        ``n`` (points per polyline) must be ``cfg.scene.n_points`` and ``k``
        (object slots) ``cfg.scene.k_objects``: the eager network fails on
        another ``n`` with a raw shape error, and a compiled library, built
        for exactly these sizes, would read out of bounds (another ``n``: the
        first points or NaN controls; another ``k``: another plan). Shape
        comparisons only (a batch-1 plan takes ~0.4 ms; this, ~1 us).
        """
        sc = self.cfg.scene
        if not isinstance(scene, Scene):
            raise SceneError(f"the network plans a Scene, got {type(scene).__name__}")
        n, k = scene.centerline.shape[1], scene.objects.shape[1]
        if n != sc.n_points or k != sc.k_objects:
            what = [f"n={n} points per polyline, the config has scene.n_points={sc.n_points}"] * (n != sc.n_points)
            what += [f"k={k} object slots, the config has scene.k_objects={sc.k_objects}"] * (k != sc.k_objects)
            raise SceneError("the Scene does not fit the network: " + "; ".join(what)
                             + " (build it with Scene.from_polylines(..., n=, k=) of the config)")

    def plan(self, scene: Scene) -> Tensor:
        """Controls ``(B, T, 2)`` in [-1, 1] (no gradient); a Scene of other sizes than the config's raises
        :class:`SceneError` (:meth:`check_scene`)."""
        self.check_scene(scene)
        with torch.inference_mode():
            return self(scene)


# steps of the recurrence per compiled call in training: one graph of 5 steps ran the training step
# 1.3x faster than 5 calls of a one-step graph (the wrappers' overhead and fusion across steps), 10
# no faster than 5 while taking twice as long to compile (measured, batch 512, 2 cores)
TRAINING_CHUNK = 5


def feedback_steps(features: "FeedbackFeatures", state: Tensor, h: Tensor, gi_ctx: Tensor, w_time: Tensor,
                   times: Tensor, w_feat: Tensor, w_hh: Tensor, b_hh: Tensor, head_w: Tensor, head_b: Tensor,
                   dyn: DynamicsConfig, veh: VehicleConfig,
                   gears: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """``S = len(times)`` steps of :func:`feedback_step` -> ``(state, h, u (B, S, 2))``.

    ``gi_ctx (B, G)``: the cell's input projection of the context plus its
    bias; ``w_time (G,)``: its column for the normalised time; ``times (S,)``:
    those steps' times; ``gears (S, B, 1)``: each step's sign of every row's
    controls (-1: reverse gear), None: all forward. A function of tensors and
    configs only, so that :meth:`PlannerNet.compile_training_step` can compile it.
    """
    us = []
    for i, t in enumerate(times):
        state, h, u = feedback_step(features, state, h, gi_ctx + t * w_time, w_feat, w_hh, b_hh, head_w, head_b,
                                    dyn, veh, None if gears is None else gears[i])
        us.append(u)
    return state, h, torch.stack(us, 1)


def feedback_step(features: "FeedbackFeatures", state: Tensor, h: Tensor, gi_t: Tensor, w_feat: Tensor,
                  w_hh: Tensor, b_hh: Tensor, head_w: Tensor, head_b: Tensor, dyn: DynamicsConfig,
                  veh: VehicleConfig, gear: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """One step of the feedback recurrence: ``(state (B, 4), h (B, H)) -> (state, h, u (B, 2))``.

    ``gi_t (B, G)``: this step's share of the GRU cell's input projection that
    does not depend on the pose (context, time, bias); ``w_feat (G, 13)``:
    the projection's pose-feature columns; ``gear (B, 1)``: the sign of each
    row's controls (-1: reverse gear).
    """
    gi = nn.functional.linear(features(state), w_feat) + gi_t
    gh = nn.functional.linear(h, w_hh, b_hh)
    h = _gru_gates(gi, gh, h)
    u = torch.tanh(nn.functional.linear(h, head_w, head_b))
    if gear is not None:
        u = u * gear
    return step(state, u, dyn, veh, dyn.dt), h, u


def _gru_gates(gi: Tensor, gh: Tensor, h: Tensor) -> Tensor:
    """nn.GRUCell's update from its two projections ``gi, gh (B, 3H)`` -> ``h (B, H)``."""
    i_r, i_z, i_n = gi.chunk(3, 1)
    h_r, h_z, h_n = gh.chunk(3, 1)
    r, z = torch.sigmoid(i_r + h_r), torch.sigmoid(i_z + h_z)
    n = torch.tanh(i_n + r * h_n)
    return n + z * (h - n)



def object_weight(scene: Scene, cfg: PlannerConfig) -> Tensor:
    """How much of each object slot the network sees ``(B, k)`` in [0, 1].

    0 for invalid slots and points beyond ``OBJECT_RANGE``: far points
    (parked cars 150 m back, a parallel road) lie outside what the network was
    trained on; one such point can dominate the max-pool and turn a free road
    into a swerve. With ``model.object_fade`` > 0 the weight ramps linearly
    from 0 at the range to 1 that much nearer, so a vehicle entering range
    grows into the input instead of appearing at full strength (measured: a
    hard cut made the feedback net brake and swerve at a car 99.5 m ahead).
    """
    m = cfg.model
    dist = torch.linalg.vector_norm(scene.objects / POS_SCALE, dim=-1) * POS_SCALE
    if m.object_fade > 0:
        w = ((OBJECT_RANGE - dist) / m.object_fade).clamp(0.0, 1.0)
    else:
        w = (dist < OBJECT_RANGE).to(scene.objects.dtype)
    return w * scene.object_mask


FEEDBACK_FEATURES = 13


STATE_INPUTS = 6  # encode's state features: v0, sin h0, cos h0, vd, vd - v0, vd == 0 (ahead of the embeddings)
OBJECT_INPUTS = 3  # per object point: x, y, distance (normalised)
LANE_INPUTS = 3  # object_lane: and its offsets from the target centerline and both boundaries


def road_segments(scene: Scene) -> geometry.Segments:
    """The target centerline, left and right boundary as one ``(B, 3, n - 1)`` set of segments, ends extended."""
    return geometry.segments(torch.stack((scene.centerline, scene.left, scene.right), 1), extend_ends=True)


def object_lane_offsets(scene: Scene, segs: geometry.Segments | None = None) -> Tensor:
    """``(B, k, 3)``: each object point's signed offsets from the target centerline, the left and the right
    boundary [tanh of m / 4] (the sign of :func:`planner.geometry.project`: positive to the left).
    ``segs``: :func:`road_segments` of ``scene`` if already built."""
    segs = road_segments(scene) if segs is None else segs
    off, _ = geometry.project_onto(scene.objects[:, None], segs)  # (B, 3, k)
    return torch.tanh(off.transpose(1, 2) / 4.0)


class FeedbackFeatures:
    """What a feedback RNN step sees of the pose it has reached: ``(state (B, 4)) -> (B, 13)``.

    Normalised position, heading (sin, cos), speed and speed error; the signed
    offset from the target centerline and the heading error to its nearest
    segment; signed offsets from both boundaries (squashed by tanh over 4 m, so
    a far-off start does not saturate the cell); and the nearest valid object
    point in the body frame at that pose, with a flag (zeros and 0 when none).
    The scene's segments are prepared once, since every step of a plan
    projects onto the same polylines.
    """

    def __init__(self, scene: Scene, cfg: PlannerConfig, segs: geometry.Segments | None = None):
        self.scale, self.speed_scale = POS_SCALE, SPEED_SCALE
        self.vd = scene.state[:, 2]
        self.segs = road_segments(scene) if segs is None else segs
        self.headings = geometry.segment_headings(scene.centerline)
        self.objects = scene.objects
        self.weight = object_weight(scene, cfg)
        self.valid = self.weight > 0
        self.inf = torch.full_like(self.valid, math.inf, dtype=scene.objects.dtype)

    def __call__(self, state: Tensor) -> Tensor:
        yaw, v = state[:, 2], state[:, 3]
        off, seg = geometry.project_onto(state[:, None, None, :2], self.segs)  # (B, 3, 1): centre, left, right
        off = torch.tanh(off[..., 0] / 4.0)
        he = geometry.wrap_angle(yaw - self.headings.gather(-1, seg[:, 0])[:, 0])
        # under autograd the nearest point is chosen without a graph and only it is transformed
        # (the same values; the backward then replays (B, 1, 2) tensors instead of (B, k, 2))
        differentiable = torch.is_grad_enabled() and state.requires_grad
        with torch.no_grad() if differentiable else contextlib.nullcontext():
            rel = geometry.to_frame(self.objects, state[:, :2], yaw)
            near = torch.where(self.valid, torch.linalg.vector_norm(rel, dim=-1), self.inf).argmin(-1, keepdim=True)
        if differentiable:
            rel = geometry.to_frame(self.objects.gather(1, near[..., None].expand(-1, -1, 2)), state[:, :2], yaw)
        else:
            rel = rel.gather(1, near[..., None].expand(-1, -1, 2))
        has = self.weight.gather(1, near)  # (B, 1): 0 when no slot is seen, faded near the range
        obj = rel[:, 0] * (has / self.scale)
        return torch.stack((state[:, 0] / self.scale, state[:, 1] / self.scale, torch.sin(yaw), torch.cos(yaw),
                            v / self.speed_scale, (v - self.vd) / self.speed_scale, off[:, 0], he,
                            off[:, 1], off[:, 2], obj[:, 0], obj[:, 1], has[:, 0]), -1)


class _TensorPlanner(nn.Module):
    """Tensor-in, tensor-out wrapper for tracing."""

    def __init__(self, net: PlannerNet):
        super().__init__()
        self.net = net

    def forward(self, *tensors: Tensor) -> Tensor:
        return self.net(Scene.unchecked(*tensors))


def repeated(scene: Scene, k: int) -> Scene:
    """Each scene ``k`` times in a row (``(B * k, ...)``), for the hypotheses' plans."""
    return Scene.unchecked(*(t.repeat_interleave(k, 0) for t in scene.tensors().values()))


def _example_scene(cfg: PlannerConfig) -> Scene:
    n, k = cfg.scene.n_points, cfg.scene.k_objects
    line = torch.linspace(0, 1, n)[None, :, None] * torch.tensor([50.0, 0.0])
    mask = torch.zeros(1, k, dtype=torch.bool)
    mask[0, 0] = True
    return Scene(torch.tensor([[5.0, 0.0, 5.0]]), line, line + torch.tensor([0.0, 2.0]), line - torch.tensor([0.0, 2.0]),
                 torch.ones(1, k, 2), mask)


def trajectory(scene: Scene, controls: Tensor, cfg: PlannerConfig) -> Tensor:
    """Ego-frame rollout of ``controls (B, T, 2)`` from the scene's state -> ``(B, T, 4)``."""
    return rollout(initial_state(scene.state[:, 0], scene.state[:, 1]), controls, cfg.dynamics, cfg.vehicle)


def plan_cost(scene: Scene, controls: Tensor, cfg: PlannerConfig, compiled: bool = False) -> dict:
    """Cost terms of ``controls`` on ``scene`` (see :func:`planner.cost.evaluate`; ``compiled``: the training loss's)."""
    return cost_mod.evaluate(scene, trajectory(scene, controls, cfg), cfg.cost, cfg.vehicle, compiled)
