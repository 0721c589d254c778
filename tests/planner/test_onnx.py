"""Tier 2: the network's ONNX graph (planner.runtime.onnx_plan) run by onnxruntime against the torch network."""

import dataclasses
import sys

import numpy as np
import pytest
import torch

from planner.runtime import onnx_plan
from planner.checkpoint import load_planner
from planner.config import PlannerConfig, SyntheticConfig
from planner.model import PlannerNet
from planner.scene import SCENE_FIELDS
from planner.synthetic import generate

ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")


def tiny_cfg(**model):
    cfg = PlannerConfig()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, hidden=16, obj_embed=8,
                                                              **model),
                               dynamics=dataclasses.replace(cfg.dynamics, horizon=5))


def tiny_net(**model) -> PlannerNet:
    """A tiny network whose head is not the near-zero one of initialisation (PlannerNet scales it by 0.01),
    so its controls span [-1, 1] and a difference in them means something; hypotheses 2.. with offsets of
    their own (a new network's are zero), so that they plan apart."""
    torch.manual_seed(0)
    net = PlannerNet(tiny_cfg(**model)).eval()
    with torch.no_grad():
        net.head.weight.normal_(0.0, 2.0)
        net.head.bias.normal_(0.0, 0.3)
        for name in ("hyp_h0", "hyp_input"):
            if hasattr(net, name):
                getattr(net, name)[1:].normal_(0.0, 0.3)
    return net


def ort_max_abs_diff(net, path, seed=31, count=8):
    """onnxruntime's controls against the eager network's, straight from an InferenceSession: each scene at
    batch 1, all at once, and the same scenes from standstill (where a reverse gear engages)."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    scenes, _ = generate(count, seed, net.cfg, SyntheticConfig())
    still = dataclasses.replace(scenes, state=scenes.state * torch.tensor([0.0, 1.0, 1.0]))
    err = spread = 0.0
    for batch in (scenes, still):
        parts = [batch[i] for i in range(batch.batch)] + [batch]
        for s in parts:
            got = sess.run(None, {n: getattr(s, n).numpy() for n in SCENE_FIELDS})[0]
            want = net.plan(s).numpy()
            assert got.shape == want.shape == (s.batch, net.cfg.dynamics.horizon, 2)
            err = max(err, float(np.abs(got - want).max()))
            spread = max(spread, float(np.abs(want).max()))
    assert spread > 0.3  # controls of some size: their difference is a test
    return err


@pytest.mark.parametrize("model", [dict(feedback=True), dict(feedback=False),
                                   dict(feedback=True, hypotheses=3, reverse_hypotheses=1)],
                         ids=["feedback_gru", "gru", "hypotheses_reverse"])
def test_onnxruntime_plans_what_torch_plans(tmp_path, model):
    net = tiny_net(**model)
    path = tmp_path / "net.onnx"
    res = onnx_plan.export(net, path)
    assert path.is_file() and [p.name for p in tmp_path.iterdir()] == ["net.onnx"]
    err = ort_max_abs_diff(net, path)
    print(f"{model}: max abs difference onnxruntime vs torch {err:.3g} (export's check {res['max_abs_diff']:.3g})")
    assert err <= 1e-4 and res["max_abs_diff"] <= 1e-4 and res["max_abs_diff_batch"] <= 1e-4


def test_the_shipped_network_exports_within_1e_4(tmp_path):
    net = load_planner()
    path = tmp_path / "shipped.onnx"
    res = onnx_plan.export(net, path)
    err = ort_max_abs_diff(net, path, count=4)
    print(f"shipped network: max abs difference onnxruntime vs torch {err:.3g} (export's check on 16 scenes "
          f"{res['max_abs_diff']:.3g}, batched {res['max_abs_diff_batch']:.3g}; export {res['export_s']} s)")
    assert err <= 1e-4 and res["max_abs_diff"] <= 1e-4 and res["horizon"] == 30


def test_a_graph_that_plans_otherwise_is_not_written(tmp_path, monkeypatch):
    net = tiny_net(feedback=False)
    monkeypatch.setattr(onnx_plan, "check", lambda *a, **k: {"max_abs_diff": 0.5, "max_abs_diff_batch": 0.0})
    with pytest.raises(onnx_plan.OnnxError, match="plans otherwise"):
        onnx_plan.export(net, tmp_path / "net.onnx")
    assert list(tmp_path.iterdir()) == []


def test_the_cached_runner_exports_once_and_checks_the_sizes(tmp_path, monkeypatch):
    monkeypatch.setenv("RNNPLAN_CACHE", str(tmp_path))
    net = tiny_net(feedback=True)
    plan = onnx_plan.onnx_plan(net)
    assert plan.runtime == "onnx" and onnx_plan.cache_path(net).is_file()
    scenes, _ = generate(3, 5, net.cfg, SyntheticConfig())
    assert torch.allclose(plan(scenes), net.plan(scenes), atol=1e-4)
    exports = []
    monkeypatch.setattr(onnx_plan, "_write", lambda *a: exports.append(a))
    onnx_plan.onnx_plan(net)  # the cached graph passes its check: no export
    assert not exports
    from planner.scene import SceneError

    bad = generate(1, 5, dataclasses.replace(net.cfg, scene=dataclasses.replace(net.cfg.scene, k_objects=7)),
                   SyntheticConfig())[0]
    with pytest.raises(SceneError, match="k=7 object slots"):
        plan(bad)


def test_without_onnxruntime_one_line_names_the_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    with pytest.raises(onnx_plan.OnnxError, match=r"pip install 'rnnplan\[onnx\]'"):
        onnx_plan.require()
    assert not onnx_plan.available()
