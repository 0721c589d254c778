"""The paper's planner network: polyline MLP, object MLP, RNN, tanh head.

Input normalisation is part of the model (positions / ``pos_scale``, speeds /
``speed_scale``, headings as sin/cos), so a checkpoint carries it.
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor, nn

from planner import cost as cost_mod
from planner.config import PlannerConfig
from planner.dynamics import initial_state, rollout
from planner.scene import Scene


class PlannerNet(nn.Module):
    """``plan(scene) -> controls (B, T, 2)`` in [-1, 1]."""

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        m, sc = cfg.model, cfg.scene
        self.poly_mlp = nn.Sequential(
            nn.Linear(3 * sc.n_points * 2, m.poly_embed), nn.ReLU(),
            nn.Linear(m.poly_embed, m.poly_embed), nn.ReLU())
        self.obj_mlp = nn.Sequential(
            nn.Linear(3, m.obj_embed), nn.ReLU(),
            nn.Linear(m.obj_embed, m.obj_embed), nn.ReLU())
        ctx = 6 + m.poly_embed + m.obj_embed
        self.ctx_mlp = nn.Sequential(nn.Linear(ctx, m.hidden), nn.ReLU())
        self.h0 = nn.Linear(m.hidden, m.hidden)
        cell = nn.GRU if m.rnn == "gru" else nn.LSTM
        self.rnn = cell(m.hidden + 1, m.hidden, batch_first=True)
        self.head = nn.Linear(m.hidden, 2)
        # start from near-zero controls (hold speed, drive straight): a saturated
        # tanh at initialisation would starve the cost's gradient
        with torch.no_grad():
            self.head.weight.mul_(0.01)
            self.head.bias.zero_()
        t = torch.arange(cfg.dynamics.horizon, dtype=torch.float32) / cfg.dynamics.horizon
        self.register_buffer("time", t[None, :, None], persistent=False)

    def encode(self, scene: Scene) -> Tensor:
        """Context vector ``(B, hidden)``."""
        m = self.cfg.model
        v0, h0, vd = scene.state.unbind(-1)
        st = torch.stack((v0 / m.speed_scale, torch.sin(h0), torch.cos(h0), vd / m.speed_scale,
                          (vd - v0) / m.speed_scale, (vd == 0).float()), -1)
        polys = torch.cat((scene.centerline, scene.left, scene.right), 1).flatten(1) / m.pos_scale
        obj = scene.objects / m.pos_scale
        dist = torch.linalg.vector_norm(obj, dim=-1, keepdim=True)
        obj = torch.cat((obj, dist), -1)
        # far points (parked cars 150 m back, a parallel road) lie outside what the MLP was
        # trained on; one such point can dominate the max-pool and turn a free road into a swerve
        mask = scene.object_mask & (dist[..., 0] * m.pos_scale < m.object_range)
        emb = self.obj_mlp(obj) * mask[..., None]  # ReLU output >= 0: masked max-pool
        return self.ctx_mlp(torch.cat((st, self.poly_mlp(polys), emb.amax(1)), -1))

    def forward(self, scene: Scene) -> Tensor:
        ctx = self.encode(scene)
        b = ctx.shape[0]
        inp = torch.cat((ctx[:, None, :].expand(b, self.time.shape[1], ctx.shape[1]),
                         self.time.expand(b, -1, -1)), -1)
        h = torch.tanh(self.h0(ctx))[None]
        if isinstance(self.rnn, nn.LSTM):
            out, _ = self.rnn(inp, (h, torch.zeros_like(h)))
        else:
            out, _ = self.rnn(inp, h)
        return torch.tanh(self.head(out))

    def plan(self, scene: Scene) -> Tensor:
        """Controls ``(B, T, 2)`` in [-1, 1] (no gradient)."""
        with torch.inference_mode():
            return self(scene)

    def compiled(self):
        """A faster ``plan``: the network traced and frozen by TorchScript.

        Freezing folds the weights into the graph and fuses the small ops; at
        batch 1 on one thread it cuts the per-plan Python overhead by about a
        quarter (``rnnplan bench`` reports the latency). Returns a callable
        ``scene -> controls (B, T, 2)``; falls back to :meth:`plan` where
        tracing is unavailable.
        """
        if getattr(self, "_compiled", None) is not None:
            return self._compiled
        self.eval()
        example = tuple(_example_scene(self.cfg).tensors().values())
        try:
            with torch.inference_mode(), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                traced = torch.jit.freeze(torch.jit.trace(_TensorPlanner(self), example, check_trace=False).eval())
        except Exception:  # tracing is an optimisation only
            traced = None

        def fast(scene: Scene) -> Tensor:
            if traced is None:
                return self.plan(scene)
            with torch.inference_mode():
                return traced(*scene.tensors().values())

        object.__setattr__(self, "_compiled", fast)
        return fast


class _TensorPlanner(nn.Module):
    """Tensor-in, tensor-out wrapper for tracing."""

    def __init__(self, net: PlannerNet):
        super().__init__()
        self.net = net

    def forward(self, *tensors: Tensor) -> Tensor:
        return self.net(Scene.unchecked(*tensors))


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


def plan_cost(scene: Scene, controls: Tensor, cfg: PlannerConfig) -> dict:
    """Cost terms of ``controls`` on ``scene`` (see :func:`planner.cost.evaluate`)."""
    return cost_mod.evaluate(scene, trajectory(scene, controls, cfg), cfg.cost, cfg.vehicle)
