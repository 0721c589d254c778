"""Tier 2: the ahead-of-time compiled batch-1 plan (AOTInductor), compiled for real on a tiny network."""

import dataclasses
import shutil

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


def test_the_compiled_judge_rates_the_lane_choice_as_the_eager_one_does(cache, tmp_path, monkeypatch):
    """The look-ahead's judge (cost and clean checks of its three 2-horizon plans), compiled for the
    tiny network's cost: it rates random controls as the eager judge does (clean flags of both kinds
    included); LanePlanner(compiled=True) uses it for batch-1 choices only, with the eager choices;
    another clearance or cost is another library; a broken entry falls back to eager; a library that
    fails its check is not cached and leaves nothing behind."""
    from planner.lanes import CLEARANCE, LanePlanner, judge

    net, _ = cache
    eager = LanePlanner(net, segments=2)
    shape = eager.judge_shape
    assert shape == (3, 2 * net.cfg.dynamics.horizon) and eager.judge_runtime == "eager"
    assert compiled.load_judge(net.cfg, *shape, CLEARANCE) is None
    res = compiled.timed_compile_judge(net.cfg, *shape, CLEARANCE)
    assert res["max_rel_diff"] < 1e-3 and compiled.cached(compiled.judge_path(net.cfg, *shape, CLEARANCE))

    run = compiled.load_judge(net.cfg, *shape, CLEARANCE)
    scenes, _ = generate(8, 31, net.cfg, SyntheticConfig(p_close=0.5))
    g = torch.Generator().manual_seed(5)
    flags = []
    for i in range(scenes.batch):
        ahead = torch.rand(*shape, 2, generator=g) * 2 - 1
        assert run.accepts(scenes[i], ahead) and not run.accepts(scenes[i], ahead[:, :-1])
        c0, ok0 = judge(scenes[i], ahead, net.cfg, CLEARANCE)
        c1, ok1 = run(scenes[i], ahead)
        assert torch.allclose(c0, c1, rtol=1e-3) and torch.equal(ok0, ok1)
        flags.append(ok0)
    flags = torch.cat(flags)
    assert bool(flags.any()) and not bool(flags.all())

    fast = LanePlanner(net, segments=2, compiled=True)
    calls = []
    inner = fast._judge
    fast._judge = lambda *a: calls.append(1) or inner(*a)
    fast._judge.accepts = inner.accepts
    assert fast.judge_runtime == "aoti"
    for i in range(scenes.batch):
        u0, c0, lane0 = eager.choose(scenes[i])
        u1, c1, lane1 = fast.choose(scenes[i])
        assert torch.equal(lane0, lane1) and torch.allclose(c0, c1, rtol=1e-3) and torch.equal(u0, u1)
    assert len(calls) == scenes.batch
    u0, _, lane0 = eager.choose(scenes)
    u1, _, lane1 = fast.choose(scenes)                     # batch 8: the eager judge, not the library
    assert len(calls) == scenes.batch and torch.equal(lane0, lane1) and torch.equal(u0, u1)

    assert compiled.load_judge(net.cfg, *shape, CLEARANCE + 0.5) is None
    other = dataclasses.replace(net.cfg, cost=dataclasses.replace(net.cfg.cost, mu=net.cfg.cost.mu + 1))
    assert compiled.judge_key(other, *shape, CLEARANCE) != compiled.judge_key(net.cfg, *shape, CLEARANCE)
    assert LanePlanner(net, segments=1, compiled=True)._judge is None          # no library for that shape
    # a library that fails its check (the real one, copied in place of a compile: no second compile)
    built = compiled.judge_path(net.cfg, *shape, CLEARANCE)
    saved = shutil.copy(built, tmp_path / "judge.pt2")
    built.unlink()
    monkeypatch.setattr(compiled, "_compile_module", lambda module, example, path, autotune: shutil.copy(saved, path))
    with pytest.raises(RuntimeError, match="differs from the eager one"):
        compiled.timed_compile_judge(net.cfg, *shape, CLEARANCE, tolerance=-1.0)
    assert not built.exists()
    res = compiled.timed_compile_judge(net.cfg, *shape, CLEARANCE)    # the copy passes the real check
    assert built.is_file() and res["max_rel_diff"] < 1e-3
    assert not list(compiled.cache_dir().glob("*.check.pt2")) and not list(compiled.cache_dir().glob("*.tmp.pt2"))
    path = compiled.judge_path(net.cfg, *shape, CLEARANCE)
    path.write_bytes(b"not a package")
    assert not compiled.cached(path) and LanePlanner(net, segments=2, compiled=True)._judge is None
