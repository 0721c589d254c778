"""Tier 2: the ahead-of-time compiled batch-1 plan (AOTInductor), compiled for real on a tiny network."""

import dataclasses

import pytest
import torch

from planner import compiled
from planner.config import PlannerConfig, SyntheticConfig
from planner.model import PlannerNet
from planner.synthetic import generate


def tiny_cfg():
    cfg = PlannerConfig()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, hidden=16, poly_embed=16, obj_embed=8,
                                                              feedback=True),
                               dynamics=dataclasses.replace(cfg.dynamics, horizon=3))


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("RNNPLAN_CACHE", str(tmp_path_factory.mktemp("cache")))
    torch.manual_seed(0)
    net = PlannerNet(tiny_cfg()).eval()
    res = compiled.timed_compile(net, autotune=False)
    yield net, res
    mp.undo()


def test_compiled_plan_is_the_network_at_batch_1_and_torchscript_elsewhere(cache, monkeypatch):
    net, res = cache
    assert res["max_abs_diff"] < 1e-4 and compiled.cache_path(net).is_file()
    traces = []  # the TorchScript path is built only once a plan needs it (it slows the library's plans)
    trace = torch.jit.trace
    monkeypatch.setattr(torch.jit, "trace", lambda *a, **k: traces.append(1) or trace(*a, **k))
    fresh = PlannerNet(net.cfg).eval()
    fresh.load_state_dict(net.state_dict())
    fast = fresh.compiled()
    assert fast.runtime == "aoti"
    scenes, _ = generate(6, 21, net.cfg, SyntheticConfig())
    for i in range(scenes.batch):
        assert torch.allclose(fast(scenes[i]), fresh.plan(scenes[i]), atol=1e-5)
    assert not traces
    assert torch.allclose(fast(scenes), fresh.plan(scenes), atol=1e-5)  # batch 6: the traced path
    assert len(traces) == 1


def test_other_weights_do_not_pick_up_the_library(cache):
    net, _ = cache
    other = PlannerNet(net.cfg).eval()
    other.load_state_dict(net.state_dict())
    with torch.no_grad():
        other.head.bias.add_(0.1)
    assert compiled.network_key(other) != compiled.network_key(net)
    assert other.compiled().runtime == "torchscript"


def test_a_broken_cache_entry_falls_back(cache, tmp_path, monkeypatch):
    net, _ = cache
    monkeypatch.setenv("RNNPLAN_CACHE", str(tmp_path))
    path = compiled.cache_path(net)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not a package")
    assert compiled.load_runner(net) is None
    fresh = PlannerNet(net.cfg).eval()
    fresh.load_state_dict(net.state_dict())
    assert fresh.compiled().runtime == "torchscript"


def test_the_compiled_judge_rates_the_lane_choice_as_the_eager_one_does(cache, tmp_path):
    """The look-ahead's judge (cost and clean checks of its three 2-horizon plans), compiled for the
    tiny network's cost: loaded by LanePlanner(compiled=True), the same choices as eager at batch 1;
    another clearance is another library; a broken entry falls back to eager."""
    from planner.lanes import CLEARANCE, LanePlanner

    net, _ = cache
    eager = LanePlanner(net, segments=2)
    shape = eager.judge_shape
    assert shape == (3, 2 * net.cfg.dynamics.horizon) and eager._judge is None
    assert compiled.load_judge(net.cfg, *shape, CLEARANCE) is None
    res = compiled.timed_compile_judge(net.cfg, *shape, CLEARANCE)
    assert res["max_rel_diff"] < 1e-3 and compiled.judge_path(net.cfg, *shape, CLEARANCE).is_file()
    fast = LanePlanner(net, segments=2, compiled=True)
    assert fast._judge is not None
    scenes, _ = generate(8, 31, net.cfg, SyntheticConfig(p_close=0.5))
    for i in range(scenes.batch):
        u0, c0, lane0 = eager.choose(scenes[i])
        u1, c1, lane1 = fast.choose(scenes[i])
        assert torch.equal(lane0, lane1) and torch.allclose(c0, c1, rtol=1e-3) and torch.equal(u0, u1)
    assert compiled.load_judge(net.cfg, *shape, CLEARANCE + 0.5) is None
    assert LanePlanner(net, segments=1, compiled=True)._judge is None          # no library for that shape
    path = compiled.judge_path(net.cfg, *shape, CLEARANCE)
    path.write_bytes(b"not a package")
    assert LanePlanner(net, segments=2, compiled=True)._judge is None
