"""sim.gym_env.RnnplanEnv in real SUMO: gymnasium's env_checker, the spaces, rewards, ends, seeding, and that its
episode is the closed loop's own (the same rows as run_episode with the same controls)."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from planner.config import PlannerConfig
from sim.errors import SimError
from sim.gym_env import ENV_ID, RnnplanEnv
from sim.loop import COLUMNS, run_episode
from sim.random_episode import RandomEpisodeConfig
from sim.scenario import NETWORK_DIR
from tests.sim.conftest import make_scenario

CFG = PlannerConfig()  # the default config (the shipped model's loads the checkpoint: tested once, below)
FREE = make_scenario(time_limit=1.0)  # straight road, middle lane, 5 m/s, nothing in the way
BLOCKED = make_scenario(objects=[{"edge": "S0", "lane": 1, "pos": 35.0}], time_limit=5.0)


def _env(**kw) -> RnnplanEnv:
    return RnnplanEnv(cfg=CFG, **kw)


def test_check_env_passes_on_a_tiny_scenario():
    env = _env(scenario=FREE)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # every other warning of the checker is a failure
            warnings.filterwarnings("ignore", message=".*Box observation space (minimum|maximum) value is .*infinity")
            check_env(env, skip_render_check=True)
    finally:
        env.close()


def test_registered_id_makes_the_environment_with_the_shipped_models_config():
    env = gym.make(ENV_ID, scenario=FREE)
    try:
        assert isinstance(env.unwrapped, RnnplanEnv)
        cfg = env.unwrapped.cfg
        assert env.observation_space["centerline"].shape == (cfg.scene.n_points, 2)
        assert env.observation_space["objects"].shape == (cfg.scene.k_objects, 2)
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
    finally:
        env.close()


def test_steps_give_finite_rewards_and_observations_in_the_space_until_the_time_limit():
    env = _env(scenario=FREE)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and info["t"] == 0.0
    rewards = []
    for i in range(100):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and math.isfinite(reward)
        # the reward is minus the cost's weighted terms at the reached state
        assert reward == pytest.approx(-sum(info["cost"][k] for k in ("cte", "he", "ve", "col", "bnd")))
        rewards.append(reward)
        if terminated or truncated:
            break
    # 1 s at 0.1 s: the 10th step reaches the time limit (unless a random action left the road first)
    assert truncated != terminated and (truncated and i == 9 or info["reason"] == "offroad")
    assert info["metrics"]["steps"] == i + 2 and info["metrics"]["reason"] == info["reason"]
    assert env.record is not None and len(env.record.rows) == i + 2
    with pytest.raises(SimError, match="reset"):
        env.step(np.zeros(2, np.float32))
    env.close()


def test_driving_into_a_frozen_car_terminates_with_the_collision_cost():
    env = _env(scenario=BLOCKED)
    env.reset(seed=0)
    costs = []
    while True:
        _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        costs.append(info["cost"])
        if terminated or truncated:
            break
    assert terminated and not truncated and info["reason"] == "collision"
    assert info["metrics"]["collision"] and not info["metrics"]["passed"]
    # E_col at contact: the car's nearest object point lies 1 m inside its end (sim.observe.vehicle_points),
    # so within 1 m of the ego box: at least mu * exp((d0 - 1 m) / s)
    assert costs[-1]["col"] >= CFG.cost.mu * math.exp((CFG.cost.collision_radius - 1.0) / CFG.cost.collision_scale)
    assert reward == pytest.approx(-costs[-1]["total"]) and costs[0]["col"] < costs[-1]["col"] / 10
    env.close()


def test_the_environment_runs_the_loops_own_episode():
    """The same controls through run_episode's controller and through step(): the same rows, column by column."""
    def control(k):
        return (0.5 if k < 20 else -0.3, 0.2 * math.sin(0.2 * k))

    rec = run_episode(BLOCKED, None, cfg=CFG, controller=lambda obs, k: control(k))
    env = _env(scenario=BLOCKED)
    env.reset(seed=5)
    k = 0
    while True:
        *_, terminated, truncated, info = env.step(np.array(control(k), np.float32))
        k += 1
        if terminated or truncated:
            break
    assert info["reason"] == rec.meta["reason"] and len(env.record.rows) == len(rec.rows)
    for c in COLUMNS:
        a, b = env.record.columns()[c], rec.columns()[c]
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), c
    env.close()


def test_reset_with_the_same_seed_gives_the_same_first_observation_of_a_random_episode():
    env = _env(net=str(NETWORK_DIR / "junction.net.xml"), random_config=RandomEpisodeConfig(time_limit=5.0, warmup=20.0))
    try:
        first, _ = env.reset(seed=11)
        scenario = env.scenario
        env.step(np.array([0.3, 0.1], np.float32))
        again, _ = env.reset(seed=11)
        assert env.scenario == scenario and env.scenario.name.startswith("random-junction")
        assert all(np.array_equal(first[k], again[k]) for k in first)
        other, _ = env.reset(seed=12)
        assert env.scenario != scenario and not all(np.array_equal(first[k], other[k]) for k in first)
        # options pick the episode for one reset: a scenario, then the constructor's random one again
        env.reset(seed=11, options={"scenario": FREE})
        assert env.scenario == FREE
        third, _ = env.reset(seed=11)
        assert all(np.array_equal(first[k], third[k]) for k in first)
        with pytest.raises(ValueError, match="reset options"):
            env.reset(options={"scenario": FREE, "net": "x"})
    finally:
        env.close()


def test_one_open_environment_per_process():
    a, b = _env(scenario=FREE), _env(scenario=FREE)
    try:
        a.reset(seed=0)
        with pytest.raises(SimError, match="one per process"):
            b.reset(seed=0)
        a.close()
        obs, _ = b.reset(seed=0)
        assert b.observation_space.contains(obs)
    finally:
        a.close()
        b.close()
