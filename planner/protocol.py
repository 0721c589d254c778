"""The one interface every planner offers the closed loop, the bench and the study.

A planner is anything with these members (:class:`Planner`, checked with
``isinstance``); :class:`BasePlanner` gives the defaults a stateless planner
needs, so a new planner writes ``plan`` and little else::

    class Straight(BasePlanner):
        def __init__(self, cfg):
            self.cfg = cfg
        def plan(self, scene):
            return torch.zeros(scene.batch, self.cfg.dynamics.horizon, 2)

``plan(scene) -> (B, T, 2)`` controls in [-1, 1] (acceleration, steering; the
loop executes the first); ``info()`` a flat record of what the last batch-1
plan chose (numbers or strings, recorded per step as ``info_<key>`` columns,
the same keys at every step); ``reset()`` forgets what a planner carried from
one plan to the next (a new episode); ``runtime`` names what the plan runs on
(``eager``, ``torchscript``, ``aoti``), recorded with each episode;
``drives_itself``: SUMO's own driver moves the ego and ``plan`` is never called;
``observe``: the rules of the simulator's observation this planner is run with
(``sim.observe.ObserveConfig``, which an ablation changes; None: its defaults),
opaque to ``planner``.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from torch import Tensor

from planner.config import PlannerConfig
from planner.scene import Scene


@runtime_checkable
class Planner(Protocol):
    cfg: PlannerConfig
    runtime: str
    drives_itself: bool
    observe: Any

    def reset(self) -> None: ...

    def plan(self, scene: Scene) -> Tensor: ...

    def info(self) -> dict: ...


class BasePlanner:
    """Defaults of :class:`Planner` for a planner without memory, running eagerly."""

    cfg: PlannerConfig
    runtime = "eager"
    drives_itself = False
    observe = None

    def reset(self) -> None:
        pass

    def info(self) -> dict:
        return {}
