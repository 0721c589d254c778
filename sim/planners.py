"""The planners a closed-loop episode can run, by name.

Every planner has ``cfg`` (a :class:`planner.config.PlannerConfig`: the
vehicle, dynamics and cost it plans with) and ``plan(scene) -> (1, T, 2)``
controls in [-1, 1]; the loop executes the first. The ``sumo`` baseline has
no ``plan``: ``drives_itself`` tells :func:`sim.loop.run_episode` to let
SUMO's own driver move the ego.

- ``default``: the network plans one trajectory per explicit mode (lateral
  target, pass-and-return, speed fraction) in one batch, the lattice's exact
  contact and drivable-area checks judge, analytic emergency stops
  (:class:`planner.modes.ModePlanner`);
- ``rnn``: the network (AOTInductor or TorchScript-frozen; ``--runtime onnx``: its ONNX graph through
  onnxruntime, :data:`RUNTIMES`);
- ``rnn+opt``: the network's plan refined by a few L-BFGS iterations on the
  controls (:data:`RNN_OPT_ITERATIONS`);
- ``optimizer``: the quality reference: L-BFGS on the controls run to
  convergence every step from four starts at once (the network's plan, the
  previous step's solution shifted by one loop step, zeros, and the
  lattice's chosen candidate), best kept;
- ``lattice``: the rule-based sampling planner :class:`planner.lattice.LatticePlanner`;
- ``sumo``: SUMO's driver (IDM car following, LC2013 lane changes, 0.1 s steps).

Ablations (:data:`ABLATIONS`) change the cost a planner plans with, or
turn off one of the observation's rules (:class:`sim.observe.ObserveConfig`):
its blocked-road speed cap (``no_blocked_cap``) or its centerline smoothing
(``no_smoothing``), named
as ``planner[ablation]`` (e.g. ``lattice[midpoint_cte]``); for ``rnn`` the
cost ablations only change the recorded cost, since the network's weights
carry its training cost — compare trained variants with ``--variant NAME=CHECKPOINT``.
Every planner :func:`make_planner` builds carries the observation it is run
with as ``observe``, which :func:`sim.loop.run_episode` applies.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any

import torch

from planner.runtime.compiled import fast_plan
from planner.config import PlannerConfig, preset
from planner.lattice import LatticePlanner
from planner.model import PlannerNet
from planner.optimize import ControlOptimizer, multistart
from planner.protocol import BasePlanner
from sim.errors import SimError
from sim.observe import ObserveConfig

PLANNERS = ("default", "rnn", "rnn+opt", "optimizer", "lattice", "sumo")
# what `rnnplan episode` and `rnnplan evaluate` run without --planner(s): the shipped network's mode plans,
# judged exactly (ModeNetPlanner); it superseded rnn+lanes and rnn+look (docs/history.md)
DEFAULT_PLANNER = "default"
RNN_OPT_ITERATIONS = 8
OPTIMIZER_ITERATIONS = 40
# what the rnn planner plans through: torch (the AOTInductor library where `rnnplan compile` cached one,
# else TorchScript) or onnx (the network's ONNX graph through onnxruntime, planner.runtime.onnx_plan)
RUNTIMES = ("torch", "onnx")


def _cost(**change):
    return lambda cfg, obs: (dataclasses.replace(cfg, cost=dataclasses.replace(cfg.cost, **change)), obs)


def _observe(**change):
    return lambda cfg, obs: (cfg, dataclasses.replace(obs, **change))


ABLATIONS = {  # name -> (PlannerConfig, ObserveConfig) -> (PlannerConfig, ObserveConfig)
    "midpoint_cte": _cost(cte="midpoint"),
    "exact_cte": _cost(cte="exact"),
    "no_t_weight": _cost(time_weighting=False),
    "flat_boundary": _cost(boundary_weighting="flat"),
    "paper_cost": lambda cfg, obs: (dataclasses.replace(cfg, cost=preset("paper").planner.cost), obs),
    "no_blocked_cap": _observe(blocked_decel=0.0),
    "no_smoothing": _observe(center_smoothing=0.0),
}
_NAME = re.compile(r"^(?P<base>[a-z+]+)(\[(?P<abl>[a-z_]+)\])?$")


class NetPlanner(BasePlanner):
    """``rnn``: the network's fastest ``plan`` (:func:`planner.runtime.compiled.fast_plan`), or with
    ``runtime`` ``"onnx"`` its ONNX graph through onnxruntime (:func:`planner.runtime.onnx_plan.onnx_plan`)."""

    def __init__(self, net: Any, cfg: PlannerConfig | None = None, runtime: str = "torch"):
        self.net = net
        self.cfg = cfg or net.cfg
        if runtime == "onnx":
            from planner.runtime.onnx_plan import onnx_plan

            self._plan = onnx_plan(net)
        elif runtime == "torch":
            self._plan = fast_plan(net) if isinstance(net, PlannerNet) else net.plan
        else:
            raise SimError(f"unknown runtime {runtime!r}; expected one of {', '.join(RUNTIMES)}")
        # what batch-1 plans run on (aoti / torchscript / eager): recorded in each episode's config.json
        self.runtime = getattr(self._plan, "runtime", "eager")

    def plan(self, scene):
        return self._plan(scene)


class ModeNetPlanner(NetPlanner):
    """``default``: the network's plan for every explicit mode, judged exactly (:class:`planner.modes.ModePlanner`)."""

    def __init__(self, net: Any, cfg: PlannerConfig | None = None):
        from planner.runtime.compiled import load_step
        from planner.modes import ModePlanner

        super().__init__(net, cfg)
        # the whole step compiled by `rnnplan compile` judges with the network's own cost: an ablation's
        # cost runs eagerly, the modes as one TorchScript batch
        step = load_step(net) if self.cfg == net.cfg else None
        self.modes = ModePlanner(self._plan, self.cfg, step=step)
        self.runtime = "aoti" if step is not None else "torchscript" if self.runtime != "eager" else "eager"

    def reset(self) -> None:
        self.modes.reset()

    def plan(self, scene):
        return self.modes.plan(scene)

    def info(self) -> dict:
        return self.modes.info()


class RefinedPlanner(BasePlanner):
    """``rnn+opt`` and ``optimizer``: L-BFGS on the control sequence from one or several starts.

    ``starts``: ``net`` (the network's plan), ``previous`` (the last solution
    advanced by one loop step of ``loop_dt`` [s]), ``zeros`` and ``lattice``
    (the lattice planner's chosen candidate); all run as one batch, the
    lowest final cost wins.
    """

    def __init__(self, net: Any, cfg: PlannerConfig, iterations: int, starts: tuple[str, ...],
                 loop_dt: float = 0.1):
        self.net = net
        self.cfg = cfg
        self.opt = ControlOptimizer(cfg, iterations=iterations, method="lbfgs", tol=1e-6)
        self.starts = starts
        self.shift = loop_dt / cfg.dynamics.dt  # plan steps per loop step
        self._prev: torch.Tensor | None = None
        self._lattice = None
        if "lattice" in starts:
            # a start in another basin: the lattice's paths go around objects the
            # network's and the previous plan's basins brake behind
            self._lattice = LatticePlanner(cfg)

    def _advanced(self, u: torch.Tensor) -> torch.Tensor:
        """``u (1, T, 2)`` as seen ``shift`` plan steps later (linear interpolation, last control held)."""
        t = u.shape[1]
        pos = torch.arange(t, dtype=torch.float32) + self.shift
        i0 = pos.floor().long().clamp_max(t - 1)
        i1 = (i0 + 1).clamp_max(t - 1)
        w = (pos - pos.floor())[None, :, None]
        return u[:, i0] * (1 - w) + u[:, i1] * w

    def plan(self, scene):
        inits = []
        for s in self.starts:
            if s == "net":
                inits.append(self.net.plan(scene))
            elif s == "previous" and self._prev is not None:
                inits.append(self._advanced(self._prev))
            elif s == "zeros":
                inits.append(torch.zeros(1, self.cfg.dynamics.horizon, 2))
            elif s == "lattice":
                inits.append(self._lattice.plan(scene))
        self._prev = multistart(self.opt, scene, inits).controls.detach()
        return self._prev

    def reset(self) -> None:
        self._prev = None
        if self._lattice is not None:
            self._lattice.reset()


class SumoDriver(BasePlanner):
    """``sumo``: SUMO's own driver moves the ego (see :data:`sim.backend.SUMO_DRIVER_OPTIONS`)."""

    drives_itself = True

    def __init__(self, cfg: PlannerConfig):
        self.cfg = cfg

    def plan(self, scene):
        raise RuntimeError("the sumo planner drives itself: the loop never asks it for a plan")


def parse_name(name: str) -> tuple[str, str | None]:
    """``"lattice[midpoint_cte]"`` -> ``("lattice", "midpoint_cte")``; SimError for unknown names."""
    m = _NAME.match(name)
    if not m or m["base"] not in PLANNERS:
        raise SimError(f"unknown planner {name!r}; expected one of {', '.join(PLANNERS)} "
                       f"(optionally with [ablation], ablations: {', '.join(ABLATIONS)})")
    if m["abl"] is not None and m["abl"] not in ABLATIONS:
        raise SimError(f"unknown ablation {m['abl']!r} in {name!r}; known: {', '.join(ABLATIONS)}")
    return m["base"], m["abl"]


def check_runtime(name: str, runtime: str) -> None:
    """SimError unless planner ``name`` can plan through ``runtime`` (:data:`RUNTIMES`): ``onnx`` is the
    network alone (``rnn``), and needs onnxruntime (the error names the install command)."""
    if runtime not in RUNTIMES:
        raise SimError(f"unknown runtime {runtime!r}; expected one of {', '.join(RUNTIMES)}")
    if runtime == "torch":
        return
    if parse_name(name)[0] != "rnn":
        raise SimError(f"--runtime {runtime} plans through the network alone: it applies to planner rnn, not {name!r}")
    from planner.runtime.onnx_plan import OnnxError, require

    try:
        require()
    except OnnxError as e:
        raise SimError(str(e)) from None


def make_planner(name: str, checkpoint: str | None = None, runtime: str = "torch") -> Any:
    """The planner called ``name`` (see the module docstring); ``checkpoint``: the network (None: shipped);
    ``runtime``: what ``rnn`` plans through (:data:`RUNTIMES`; other planners take ``torch`` only). Its
    ``observe``: the observation's rules it runs with (an ablation's, else the defaults)."""
    from planner.checkpoint import CheckpointError, load_planner
    from planner.runtime.onnx_plan import OnnxError

    check_runtime(name, runtime)
    base, ablation = parse_name(name)
    try:
        net = load_planner(checkpoint)
    except CheckpointError as e:
        raise SimError(str(e)) from None
    cfg, observe = net.cfg, ObserveConfig()
    if ablation is not None:
        cfg, observe = ABLATIONS[ablation](cfg, observe)
    if base == "default":
        planner = ModeNetPlanner(net, cfg)
    elif base == "rnn":
        try:
            planner = NetPlanner(net, cfg, runtime)
        except OnnxError as e:
            raise SimError(str(e)) from None
    elif base == "rnn+opt":
        planner = RefinedPlanner(net, cfg, RNN_OPT_ITERATIONS, ("net",))
    elif base == "optimizer":
        planner = RefinedPlanner(net, cfg, OPTIMIZER_ITERATIONS, ("net", "previous", "zeros", "lattice"))
    elif base == "lattice":
        planner = LatticePlanner(cfg)
    else:
        planner = SumoDriver(cfg)
    planner.observe = observe
    return planner
