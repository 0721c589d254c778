"""A gymnasium environment over the closed loop: :class:`RnnplanEnv`, registered as :data:`ENV_ID`.

The agent takes the planner's place: each :meth:`RnnplanEnv.step` executes
one control for one SUMO step (``step_length``, 0.1 s) through the loop's
own pieces (:class:`sim.loop.ClosedLoop`: :class:`sim.backend.SumoBackend`,
the observation, our collision / off-road / route-end checks and the record
of :mod:`sim.loop`), so an agent sees and is judged exactly as a planner is.

- **Episode** (:meth:`RnnplanEnv.reset`): ``options={"scenario": NAME_OR_PATH}``
  (a shipped scenario or a scenario file, :func:`sim.scenario.load_scenario`),
  or ``{"net": PATH}``: a random episode on any SUMO network
  (:func:`sim.random_episode.random_scenario`: start, route, warm-up
  traffic frozen in place), drawn from the reset's seed. Without options the
  constructor's ``scenario`` / ``net`` (default: the ``follow_lane`` scenario).
  SUMO's seed and the random episode's come from the environment's
  ``np_random``: the same ``seed`` gives the same episode and first observation.
- **Action**: ``Box(-1, 1, (2,))``, ``(a, u)`` as the planner emits them:
  acceleration ``a * max_accel`` [m/s^2] and steering angle ``u * planner.dynamics.MAX_STEER``
  [rad] of the kinematic model (:mod:`planner.dynamics`); clipped to [-1, 1].
- **Observation**: the planner's Scene (:class:`planner.scene.Scene`) for
  the ego, batch dimension dropped, as a ``Dict``: ``state (3,)`` ``[v0 m/s,
  h0 rad, vd m/s]``, ``centerline``, ``left``, ``right`` ``(n, 2) [m]``,
  ``objects (k, 2) [m]`` (float32, unbounded) and ``object_mask (k,)``
  (``MultiBinary``, int8), in the ego frame; ``n``, ``k`` from the planner
  config's ``scene``.
- **Reward**: minus the paper's cost of the executed step: the terms of
  :func:`planner.cost.step_terms` at the state the action reached (the ego at
  the origin of the next observation's frame, heading ``h0``, speed ``v0``,
  against its centerline, boundaries, object points and ``vd``), weighted by
  the cost's coefficients (``alpha*E_cte + beta*E_he + gamma*E_ve +
  mu*E_col + rho*E_bnd``) with step weight 1: the training cost of a
  one-step horizon (no t-weighting, no stop look-ahead). A step SUMO breaks
  off (``sumo_error``) has reward 0.
- **Termination**: ``terminated`` on collision, off-road, the route's end or
  SUMO ending the episode; ``truncated`` at the scenario's ``time_limit``.
  ``info``: ``t`` [s] and the step's ``cost`` terms every step; at the end
  also ``reason`` and ``metrics``, :func:`sim.record.compute_metrics` of the
  episode's record (the score, criteria, executed cost, ... of a planner's
  ``metrics.json``); the environment's ``record`` attribute then holds the
  :class:`sim.loop.EpisodeRecord` (:func:`sim.record.save_episode` writes it
  as an episode folder). SUMO is closed at the end of an episode.

The planner config (``cfg``) defaults to the shipped model's, which every
planner of ``rnnplan episode`` uses. libsumo runs one simulation per
process: one open environment per process (a second one's reset raises);
run several with ``gymnasium.vector.AsyncVectorEnv`` (one process each).
"""

from __future__ import annotations

import math
import weakref
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from planner.config import PlannerConfig
from planner.cost import TERMS, step_terms, weighted_steps
from planner.dynamics import initial_state
from planner.scene import SCENE_FIELDS
from sim.backend import SumoBackend
from sim.errors import SimError
from sim.loop import Act, ClosedLoop, EpisodeRecord, episode_meta
from sim.network import load_network
from sim.observe import Observation
from sim.random_episode import RandomEpisodeConfig, random_scenario
from sim.scenario import Scenario, load_scenario

ENV_ID = "rnnplan/ClosedLoop-v0"
DEFAULT_SCENARIO = "follow_lane"
OPTIONS = ("scenario", "net")
_SEED_RANGE = 2**31 - 1  # SUMO's --seed is an int

_open: weakref.ref | None = None  # the environment whose SUMO simulation is running in this process


class RnnplanEnv(gym.Env):
    """The closed loop as a gymnasium environment (module docstring).

    ``scenario``: the default episode, a shipped scenario name, a scenario
    file or a :class:`sim.scenario.Scenario`; ``net``: instead, random
    episodes on this network; ``cfg``: the planner config (observation
    sizes, dynamics, cost; default the shipped model's); ``random_config``:
    the random episodes' :class:`sim.random_episode.RandomEpisodeConfig`.
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | Path | Scenario | None = None, net: str | Path | None = None,
                 cfg: PlannerConfig | None = None, random_config: RandomEpisodeConfig = RandomEpisodeConfig()):
        if scenario is not None and net is not None:
            raise ValueError("give one of scenario and net")
        self.default = {"net": net} if net is not None else {"scenario": scenario or DEFAULT_SCENARIO}
        if cfg is None:
            from planner.checkpoint import load_planner

            cfg = load_planner(None).cfg
        self.cfg, self.random_config = cfg, random_config
        n, k = cfg.scene.n_points, cfg.scene.k_objects

        def box(*shape):
            return spaces.Box(-np.inf, np.inf, shape, np.float32)

        self.observation_space = spaces.Dict({"state": box(3), "centerline": box(n, 2), "left": box(n, 2),
                                              "right": box(n, 2), "objects": box(k, 2),
                                              "object_mask": spaces.MultiBinary(k)})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._sim: SumoBackend | None = None
        self._loop: ClosedLoop | None = None
        self._step: tuple[Observation, dict] | None = None  # the sensed step awaiting its action
        self._action = (0.0, 0.0)
        self.scenario: Scenario | None = None  # the episode's
        self.record: EpisodeRecord | None = None  # the last finished episode's

    # ---- gymnasium API ---------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(OPTIONS))
        if unknown or len(options) > 1:
            raise ValueError(f"reset options: at most one of {', '.join(OPTIONS)}, got {sorted(options)}")
        self.close()
        global _open
        other = _open() if _open is not None else None
        if other is not None and other is not self and other._sim is not None:
            raise SimError("another RnnplanEnv's SUMO simulation is open in this process (libsumo runs one per "
                           "process): close it, or run environments in processes of their own "
                           "(gymnasium.vector.AsyncVectorEnv)")
        which = options or self.default
        episode_seed = int(self.np_random.integers(_SEED_RANGE))
        if "net" in which:
            sc = random_scenario(which["net"], episode_seed, self.cfg, self.random_config)
        else:
            ref = which["scenario"]
            sc = ref if isinstance(ref, Scenario) else load_scenario(ref)
        net = load_network(sc.network)
        route = net.route(sc.route, sc.target_lane)
        self._sim = SumoBackend(sc, self.cfg, net, route, seed=episode_seed, drop_uninsertable="net" in which)
        _open = weakref.ref(self)
        try:
            rec = EpisodeRecord(meta=episode_meta(sc, self.cfg, episode_seed, None, route, self._sim.boxes))
            self._loop = ClosedLoop(self._sim, sc, self.cfg, route, rec,
                                    int(round(sc.time_limit / sc.step_length)))
            self._act = Act(None, lambda obs, k: self._action, self.cfg, sc.step_length, record_cost=False,
                            plans_every=math.inf)
            self._step = self._loop.sense()
            if self._step is None:
                raise SimError(f"scenario {sc.name}: the episode ends at its first step ({self._loop.reason})")
        except BaseException:
            self.close()
            raise
        self.scenario = sc
        obs = self._step[0]
        return observation(obs), {"t": 0.0, "cost": step_cost(obs, self.cfg)}

    def step(self, action):
        if self._step is None:
            raise SimError("the episode has ended (or never started): call reset()")
        a = np.asarray(action, dtype=np.float64).reshape(2)
        if not np.isfinite(a).all():
            raise ValueError(f"action {a.tolist()} is not finite")
        self._action = tuple(np.clip(a, -1.0, 1.0).tolist())
        loop, (obs, row) = self._loop, self._step
        t = loop.k * loop.sc.step_length
        cols, state = self._act(obs, loop.state, loop.k, t, loop.rec.plans)
        loop.record(row, cols, state)
        self._step = loop.sense()
        t += loop.sc.step_length
        if self._step is not None:
            cost = step_cost(self._step[0], self.cfg)
            return observation(self._step[0]), -cost["total"], False, False, {"t": t, "cost": cost}
        # the episode ended at this step: its observation and cost, unless SUMO broke off before observing
        observed = len(loop.rec.rows) > loop.k
        cost = step_cost(loop.obs, self.cfg) if observed else dict.fromkeys(TERMS + ("total",), 0.0)
        self.record = rec = loop.finish()
        info = {"t": t, "cost": cost, "reason": loop.reason, "metrics": _metrics(rec)}
        truncated = loop.reason == "time_limit"
        last = observation(loop.obs)
        self.close()
        return last, -cost["total"], not truncated, truncated, info

    def close(self):
        """Close SUMO (also between episodes); safe to call twice."""
        if self._sim is not None:
            self._sim.close()
        self._sim, self._loop, self._step = None, None, None


# ---- the observation and the reward ------------------------------------------------------------
def observation(obs: Observation) -> dict[str, np.ndarray]:
    """The Scene of ``obs`` as the observation space's arrays: batch dimension dropped, the mask as int8."""
    out = {name: getattr(obs.scene, name)[0].numpy() for name in SCENE_FIELDS}
    out["object_mask"] = out["object_mask"].astype(np.int8)
    return {k: v if k == "object_mask" else v.astype(np.float32, copy=True) for k, v in out.items()}


def step_cost(obs: Observation, cfg: PlannerConfig) -> dict[str, float]:
    """The paper's cost of the ego's state in ``obs`` (the reward's negative): each weighted term of
    :func:`planner.cost.step_terms` (coefficient times step weight 1) and their ``total``."""
    scene = obs.scene
    states = initial_state(scene.state[:, 0], scene.state[:, 1])[:, None, :]  # (1, 1, 4): origin, h0, v0
    with torch.no_grad():
        terms = weighted_steps(cfg.cost, step_terms(scene, states, cfg.cost, cfg.vehicle), 1, states)
    out = {k: float(terms[k][0, 0]) for k in TERMS}
    out["total"] = sum(out.values())
    return out


def _metrics(rec: EpisodeRecord) -> dict:
    from sim.record import compute_metrics, metrics_meta

    return compute_metrics(rec.columns(), metrics_meta(rec))


gym.register(id=ENV_ID, entry_point="sim.gym_env:RnnplanEnv")
