"""Tier 2: the ahead-of-time compiled batch-1 plan (AOTInductor), compiled for real on a tiny network."""

import dataclasses
import shutil

import pytest
import torch

from planner.runtime.compiled import fast_plan
from planner.runtime import compiled
from planner.config import PlannerConfig, SyntheticConfig
from planner.model import PlannerNet
from planner.modes import ModePlanner, ModeStep
from planner.synthetic import generate


def tiny_cfg():
    cfg = PlannerConfig()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, hidden=16, obj_embed=8,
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
    fast = fast_plan(fresh)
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
    assert fast_plan(other).runtime == "torchscript"


def test_a_broken_cache_entry_falls_back(cache, tmp_path, monkeypatch):
    net, _ = cache
    monkeypatch.setenv("RNNPLAN_CACHE", str(tmp_path))
    path = compiled.cache_path(net)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not a package")
    assert compiled.load_runner(net) is None
    fresh = PlannerNet(net.cfg).eval()
    fresh.load_state_dict(net.state_dict())
    assert fast_plan(fresh).runtime == "torchscript"


def test_a_library_that_fails_its_check_is_not_cached_and_leaves_nothing_behind(cache, tmp_path, monkeypatch):
    """The real library, copied in place of a compile (no second compile): refused by a check it cannot
    pass, nothing left in the cache; passed by the real check, cached."""
    net, _ = cache
    saved = shutil.copy(compiled.cache_path(net), tmp_path / "plan.pt2")
    monkeypatch.setenv("RNNPLAN_CACHE", str(tmp_path / "fresh"))
    compiled.cache_dir().mkdir(parents=True)
    monkeypatch.setattr(compiled, "_compile_module", lambda module, example, path, autotune: shutil.copy(saved, path))
    with pytest.raises(RuntimeError, match="differs from the network"):
        compiled.timed_compile(net, autotune=False, tolerance=-1.0)
    assert not compiled.cache_path(net).exists() and not list(compiled.cache_dir().glob("*.pt2"))
    res = compiled.timed_compile(net, autotune=False)
    assert compiled.cached(compiled.cache_path(net)) and res["max_abs_diff"] < 1e-4
    assert not list(compiled.cache_dir().glob("*.check.pt2")) and not list(compiled.cache_dir().glob("*.tmp.pt2"))


@pytest.fixture(scope="module")
def step(cache):
    """The tiny network's default-planner step (every mode's plan, the tracked plan, the stops and the
    judge) compiled for real as one call."""
    net, _ = cache
    return net, compiled.timed_compile_step(net, autotune=False)


def test_the_compiled_default_step_judges_as_the_eager_planner(step):
    """On scenes other than the compile check's, every candidate's first violation and controls are equal to
    float rounding, every clean one's cost too; the planner built on it chooses what the eager one chooses."""
    net, res = step
    assert res["max_abs_diff"] < 1e-4
    run = compiled.load_step(net)
    assert run is not None
    eager = ModeStep(net, net.cfg)
    scenes, _ = generate(6, 91, net.cfg, SyntheticConfig(p_objects=1.0, p_stop_row=0.3))
    fast_planner, slow_planner = (ModePlanner(net, net.cfg, step=s) for s in (run, None))
    for i in range(scenes.batch):
        u, cost, first = run(scenes[i])
        with torch.inference_mode():
            u0, cost0, first0 = eager(*scenes[i].tensors().values())
        assert torch.equal(first, first0)
        clean = first0 == net.cfg.dynamics.horizon    # the costs the choice compares (see _check_step)
        assert torch.allclose(cost[clean], cost0[clean], rtol=1e-4) and torch.allclose(u, u0, atol=1e-4)
        assert torch.allclose(fast_planner.plan(scenes[i]), slow_planner.plan(scenes[i]), atol=1e-4)
        f, e = fast_planner.last, slow_planner.last       # the emergency stop's speed is NaN: compared as text
        assert repr(dataclasses.replace(f, cost=0.0)) == repr(dataclasses.replace(e, cost=0.0))
        assert f.cost == pytest.approx(e.cost, rel=1e-4)
