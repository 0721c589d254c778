"""The planner network as an ONNX graph, planned through onnxruntime.

:func:`export` writes the network's whole ``plan`` (the Scene's six tensors
``state, centerline, left, right, objects, object_mask`` -> ``controls (B,
T, 2)``, the batch dimension dynamic) with PyTorch's TorchScript-based
exporter (``torch.onnx.export(..., dynamo=False)``): it traces the forward,
so the fixed-horizon recurrence (30 steps for the shipped network) is
unrolled into the graph, and the hypotheses' choice by the network's cost is
in it too. Every file written is first checked with onnxruntime against the
eager network on seeded synthetic scenes; one that differs by more than the
tolerance is not written.

:func:`onnx_plan` is the closed loop's ``--runtime onnx``: the network's
graph cached under ``$RNNPLAN_CACHE/onnx`` (exported on first use, a few
seconds), run on one intra-op thread like the other runtimes. Unlike
:func:`planner.runtime.compiled.fast_plan` it plans every scene with the whole
network (never its forward twin: the same plan to float rounding).

Needs the ``onnx`` extra (``pip install 'rnnplan[onnx]'``: onnxruntime, and
onnx, which the exporter needs).
"""

from __future__ import annotations

import os
import time
import warnings
from pathlib import Path
from typing import Callable

import torch
from torch import Tensor

from planner.scene import SCENE_FIELDS, Scene

INSTALL_HINT = "pip install 'rnnplan[onnx]'"
OPSET = 17
TOLERANCE = 1e-4  # max abs difference of the controls from the eager network's (measured ~1e-5 after 30 steps)
CHECK_SEED = 777

Runner = Callable[[Scene], Tensor]


class OnnxError(ValueError):
    """onnxruntime or onnx is missing, or an exported graph does not plan what the network plans."""


def require() -> None:
    """Raise :class:`OnnxError` (one line, with the install command) unless onnxruntime and onnx import."""
    missing = []
    for mod in ("onnxruntime", "onnx"):
        try:
            __import__(mod)
        except ImportError:
            missing.append(mod)
    if missing:
        raise OnnxError(f"the onnx runtime needs {' and '.join(missing)}, not installed here: {INSTALL_HINT}")


def available() -> bool:
    try:
        require()
    except OnnxError:
        return False
    return True


def session(path: str | Path, threads: int = 1):
    """An onnxruntime CPU session of the graph at ``path``, ``threads`` intra-op threads, sequential."""
    require()
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.log_severity_level = 3  # its warnings (unused initialisers, ...) are not the user's business
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def runner(net, sess) -> Runner:
    """``scene -> controls (B, T, 2)`` through ``sess``, with ``runtime`` ``"onnx"``; the Scene's sizes are
    checked against ``net``'s config first (:meth:`planner.model.PlannerNet.check_scene`)."""
    names = [i.name for i in sess.get_inputs()]

    def run(scene: Scene) -> Tensor:
        net.check_scene(scene)
        feed = {n: getattr(scene, n).detach().contiguous().numpy() for n in names}
        return torch.from_numpy(sess.run(None, feed)[0])

    run.runtime = "onnx"
    return run


def _write(net, path: Path) -> None:
    from planner.model import _TensorPlanner, _example_scene

    net.eval()
    example = tuple(_example_scene(net.cfg).tensors().values())
    axes = {n: {0: "batch"} for n in (*SCENE_FIELDS, "controls")}
    # the exporter warns about the traced recurrence's Python loop over the time steps (fixed T: intended)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(_TensorPlanner(net), example, str(path), input_names=list(SCENE_FIELDS),
                          output_names=["controls"], dynamic_axes=axes, opset_version=OPSET, dynamo=False)


def check(net, plan: Runner, scenes: int = 16, seed: int = CHECK_SEED) -> dict:
    """Max abs difference of ``plan``'s controls from the eager network's on ``scenes`` seeded synthetic
    scenes, each at batch 1 (``max_abs_diff``) and all as one batch (``max_abs_diff_batch``)."""
    from planner.config import SyntheticConfig
    from planner.synthetic import generate

    batch, _ = generate(scenes, seed, net.cfg, SyntheticConfig())
    err = 0.0
    with torch.inference_mode():
        for i in range(batch.batch):
            one = batch[i]
            err = max(err, float((plan(one) - net(one)).abs().max()))
        err_b = float((plan(batch) - net(batch)).abs().max())
    return {"max_abs_diff": err, "max_abs_diff_batch": err_b, "check_scenes": scenes}


def export(net, path: str | Path, tolerance: float = TOLERANCE, scenes: int = 16) -> dict:
    """Write ``net``'s plan as an ONNX graph to ``path``, atomically, once onnxruntime plans ``scenes``
    seeded synthetic scenes as the eager network does to within ``tolerance`` (else :class:`OnnxError`
    and nothing is written) -> ``{"path", "export_s", "max_abs_diff", "max_abs_diff_batch", ...}``."""
    require()
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        t0 = time.perf_counter()
        _write(net, tmp)
        secs = time.perf_counter() - t0
        info = check(net, runner(net, session(tmp)), scenes)
        worst = max(info["max_abs_diff"], info["max_abs_diff_batch"])
        if not worst <= tolerance:
            raise OnnxError(f"the exported graph plans otherwise than the network (max abs difference "
                            f"{worst:.3g} > {tolerance}); not written")
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return {"path": str(path), "export_s": round(secs, 1), **info, "tolerance": tolerance, "opset": OPSET,
            "inputs": list(SCENE_FIELDS), "output": "controls", "batch": "dynamic",
            "horizon": net.cfg.dynamics.horizon}


def cache_path(net) -> Path:
    """Where :func:`onnx_plan` keeps ``net``'s graph: keyed like the AOTInductor library (weights, config,
    torch version, machine), beside it under ``$RNNPLAN_CACHE``."""
    from planner.runtime.compiled import cache_dir, network_key

    return cache_dir().parent / "onnx" / f"plan_{network_key(net)}.onnx"


def onnx_plan(net, threads: int = 1) -> Runner:
    """``net``'s plan through onnxruntime on ``threads`` intra-op threads (``runtime`` ``"onnx"``).

    The graph comes from :func:`cache_path`, exported there (and checked, :func:`export`) when missing;
    a cached graph is checked against the eager network on 4 probe scenes every time it loads, since the
    key does not cover the planner's code, and exported again when it fails the check or does not load.
    """
    require()
    path = cache_path(net)
    if path.is_file():
        try:
            plan = runner(net, session(path, threads))
            info = check(net, plan, scenes=4)
            if max(info["max_abs_diff"], info["max_abs_diff_batch"]) <= TOLERANCE:
                return plan
        except Exception:  # a broken or stale cache entry: export again
            pass
    path.parent.mkdir(parents=True, exist_ok=True)
    export(net, path)
    return runner(net, session(path, threads))


def max_abs_diff(net, path: str | Path, scenes: int = 16) -> dict:
    """:func:`check` of the graph at ``path`` against ``net`` (for tests and by hand)."""
    return check(net, runner(net, session(path)), scenes)

