"""Ahead-of-time compiled batch-1 plans (AOTInductor), cached on disk per network.

The feedback network runs 30 sequential cell steps per plan. Eagerly, or
traced by TorchScript, that is thousands of tiny ops at batch 1 and each
costs microseconds of dispatch. AOTInductor exports the same forward with
``torch.export``, fuses each step's pointwise work into a few C++ loops, turns
the small matrix products into generated micro-kernels and compiles the whole
plan into one shared library: one call per plan, no Python in between.

Compiling takes minutes (the 30 unrolled steps are one large C++ file), so it
is done once per network by ``rnnplan compile`` (``make compile``, which
``make demo`` and ``make bench`` run, does it for the shipped model) and cached under ``$RNNPLAN_CACHE`` (default
``~/.cache/rnnplan``). The cache key is the network's weights and config, the
torch version and the machine, so a retrained or edited network never picks up
a stale library. :meth:`planner.model.PlannerNet.compiled` uses a cached
library where one exists and TorchScript otherwise. Outputs agree with the
eager network to float rounding (~1e-5 after 30 steps), like TorchScript's.

The lane choice's judge (:func:`planner.lanes.judge`: one rollout of the look-ahead
plans, their cost and their clean checks) is compiled the same way for the shipped
planners' shapes, keyed by the config and shape instead of weights: at batch 1 it is
some hundred small eager ops, which dispatch costs more than they compute.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import platform
import time
import warnings
from pathlib import Path
from typing import Callable

import torch
from torch import Tensor

from planner.config import to_dict
from planner.scene import SCENE_FIELDS, Scene

Runner = Callable[[Scene], Tensor]


def cache_dir() -> Path:
    return Path(os.environ.get("RNNPLAN_CACHE") or Path.home() / ".cache" / "rnnplan") / "aoti"


def network_key(net) -> str:
    """Hex digest of what the compiled library depends on: weights, config, torch, machine."""
    h = hashlib.sha256()
    h.update(json.dumps(to_dict(net.cfg), sort_keys=True).encode())
    h.update(f"{torch.__version__}|{platform.machine()}|batch1".encode())
    for name, t in sorted(net.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().contiguous().cpu().numpy().tobytes())
    return h.hexdigest()[:24]


def cache_path(net) -> Path:
    return cache_dir() / f"plan_{network_key(net)}.pt2"


def compile_plan(net, path: Path | None = None, autotune: bool = True) -> Path:
    """Compile ``net``'s batch-1 plan into ``path`` (default :func:`cache_path`); returns the path.

    ``autotune`` lets Inductor benchmark generated C++ GEMM micro-kernels
    against ATen's for each matrix product (measured: about a quarter faster
    per plan, a minute more to compile).
    """
    from planner.model import _TensorPlanner, _example_scene

    path = Path(path) if path is not None else cache_path(net)
    net.eval()
    example = tuple(_example_scene(net.cfg).tensors().values())
    return _compile_module(_TensorPlanner(net), example, path, autotune)


def _compile_module(module: torch.nn.Module, example: tuple[Tensor, ...], path: Path, autotune: bool) -> Path:
    """``module`` exported at ``example``'s shapes and compiled into the package ``path``."""
    import torch._inductor.config as ic

    path.parent.mkdir(parents=True, exist_ok=True)
    # measured at 8 steps: memory planning 0.21 -> 0.16 ms a plan, stack buffers 0.15; every
    # concatenation (the 13 features, the pose) as one pointwise loop instead of one aliased
    # buffer per input: 0.178 -> 0.125 ms (A/B in one process)
    patch = {"freezing": True, "memory_planning": True, "aot_inductor.allow_stack_allocation": True,
             "force_pointwise_cat": True, "max_pointwise_cat_inputs": 32, "max_complex_pointwise_cat_inputs": 32}
    if autotune:
        patch.update(max_autotune=True, max_autotune_gemm_backends="CPP,ATEN")
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.pt2")
    try:
        # the autotuner writes its benchmark tables to stderr: kept out of the CLI's output
        with torch.no_grad(), ic.patch(patch), warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
            warnings.simplefilter("ignore")
            program = torch.export.export(module, example)
            torch._inductor.aoti_compile_and_package(program, package_path=str(tmp))
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


Judge = Callable[[Scene, Tensor], "tuple[Tensor, Tensor]"]


# the modules whose code a compiled judge bakes in: no weights pin it, so their source is in its key
_JUDGE_SOURCES = ("cost", "dynamics", "geometry", "lanes", "model", "openloop", "scene")


def judge_key(cfg, plans: int, steps: int, clearance: float) -> str:
    """Hex digest of what a compiled :func:`planner.lanes.judge` depends on: the config, the number
    of plans and steps it rates, the clearance, the source of the planner modules it runs, torch and
    the machine (an edited cost never picks up a stale library)."""
    h = hashlib.sha256()
    h.update(json.dumps(to_dict(cfg), sort_keys=True).encode())
    h.update(f"{torch.__version__}|{platform.machine()}|judge|{plans}|{steps}|{clearance!r}".encode())
    here = Path(__file__).parent
    for name in _JUDGE_SOURCES:
        h.update((here / f"{name}.py").read_bytes())
    return h.hexdigest()[:24]


def judge_path(cfg, plans: int, steps: int, clearance: float) -> Path:
    """Where the compiled judge of this config and shape is cached (:func:`judge_key`)."""
    return cache_dir() / f"judge_{judge_key(cfg, plans, steps, clearance)}.pt2"


def _judge_example(cfg, plans: int, steps: int) -> tuple[Tensor, ...]:
    from planner.model import _example_scene

    g = torch.Generator().manual_seed(0)
    ahead = torch.rand(plans, steps, 2, generator=g) * 2 - 1
    return (*_example_scene(cfg).tensors().values(), ahead)


def _checked(path: Path, build: Callable[[Path], object], load: Callable[[Path], object | None],
             check: Callable[[object], dict]) -> dict:
    """Compile with ``build(tmp)`` beside ``path``, ``load`` it and ``check`` the runner (which raises
    to refuse it); only a library that passed is moved to ``path``, so no process can pick up an
    unchecked one, and nothing is left behind either way -> ``{"path", "compile_s", **check's}``."""
    checking = path.with_name(f"{path.stem}.{os.getpid()}.check.pt2")
    try:
        t0 = time.perf_counter()
        build(checking)
        secs = time.perf_counter() - t0
        runner = load(checking)
        if runner is None:
            raise RuntimeError(f"{checking}: compiled, but the library does not load")
        info = check(runner)
        checking.replace(path)
    finally:
        checking.unlink(missing_ok=True)
    return {"path": str(path), "compile_s": round(secs, 1), **info}


def timed_compile_judge(cfg, plans: int, steps: int, clearance: float, autotune: bool = False,
                        tolerance: float = 1e-3) -> dict:
    """Compile the batch-1 :func:`planner.lanes.judge` of ``plans`` look-ahead plans of ``steps`` steps
    into the cache, checked against the eager one on 16 seeded synthetic scenes with random controls
    (relative cost difference ``tolerance``, every clean flag equal) before it is cached."""
    from planner.config import SyntheticConfig
    from planner.lanes import JudgeModule, judge
    from planner.synthetic import generate

    example = _judge_example(cfg, plans, steps)

    def build(tmp: Path) -> None:
        with torch.no_grad():
            _compile_module(JudgeModule(cfg, clearance).eval(), example, tmp, autotune)

    def check(run) -> dict:
        scenes, _ = generate(16, 778, cfg, SyntheticConfig())
        g = torch.Generator().manual_seed(1)
        err, flips = 0.0, 0
        with torch.inference_mode():
            for i in range(scenes.batch):
                ahead = torch.rand(plans, steps, 2, generator=g) * 2 - 1
                c0, ok0 = judge(scenes[i], ahead, cfg, clearance)
                c1, ok1 = run(scenes[i], ahead)
                rel = ((c1 - c0).abs() / c0.abs().clamp_min(1.0)).nan_to_num(math.inf)   # a NaN fails
                err = max(err, float(rel.max()))
                flips += int((ok0 != ok1).sum())
        # measured 1e-4-6e-4 relative on these random controls (costs up to millions, float32 sums
        # over 30-60 steps of fused kernels), far below the choice's 0.2 margin
        if not (err <= tolerance and flips == 0):
            raise RuntimeError(f"the compiled judge differs from the eager one (cost {err:.3g} relative, "
                               f"{flips} clean flags); not cached")
        return {"max_rel_diff": err}

    return _checked(judge_path(cfg, plans, steps, clearance), build, lambda tmp: _load_judge(tmp, example), check)


def load_judge(cfg, plans: int, steps: int, clearance: float) -> Judge | None:
    """The cached compiled batch-1 judge for exactly this config and shape as
    ``(scene (batch 1), ahead (plans, steps, 2)) -> (cost (plans,), ok (plans, steps))``, or None.

    The runner's ``accepts(scene, ahead)`` says whether the inputs have the shapes, dtype and device it
    was compiled for: the library does not check them, and must not be called otherwise."""
    return _load_judge(judge_path(cfg, plans, steps, clearance), _judge_example(cfg, plans, steps))


def _load_judge(path: Path, example: tuple[Tensor, ...]) -> Judge | None:
    loader = _loader(path)
    if loader is None:
        return None
    want = [(t.shape, t.dtype) for t in example]

    def accepts(scene: Scene, ahead: Tensor) -> bool:
        got = [getattr(scene, name) for name in SCENE_FIELDS] + [ahead]
        return all(t.shape == shape and t.dtype == dtype and t.device.type == "cpu"
                   for t, (shape, dtype) in zip(got, want))

    @torch.inference_mode()
    def run(scene: Scene, ahead: Tensor) -> tuple[Tensor, Tensor]:
        out = loader.run([getattr(scene, name).contiguous() for name in SCENE_FIELDS] + [ahead.contiguous()])
        return out[0], out[1]

    run.accepts = accepts
    return run


def cached(path: Path) -> bool:
    """Whether ``path`` holds a library that loads here (a broken entry is not cached: recompile it)."""
    return _loader(path) is not None


def load_runner(net) -> Runner | None:
    """The cached compiled plan of ``net`` as ``scene (batch 1) -> controls (1, T, 2)``, or None.

    None when nothing is cached for this exact network, or when the library
    does not load here (another torch build, a missing runtime): the caller
    then falls back to TorchScript.
    """
    return _load(cache_path(net))


def _loader(path: Path):
    """The package's loader, or None where there is none or it does not load here."""
    if not path.is_file():
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return torch._inductor.aoti_load_package(str(path)).loader
    except Exception:  # an optimisation only: a broken cache entry must not stop a run
        return None


def _load(path: Path) -> Runner | None:
    loader = _loader(path)
    if loader is None:
        return None

    @torch.inference_mode()
    def run(scene: Scene) -> Tensor:
        # the loader's own run(): the package's Python wrapper adds a pytree round trip per
        # call (~0.2 ms measured at batch 1); the library assumes dense strides. It records no
        # autograd graph either way, but its outputs are made faster as inference tensors
        # (0.50 -> 0.47 ms a plan, A/B in one process), as the TorchScript path's are
        return loader.run([getattr(scene, name).contiguous() for name in SCENE_FIELDS])[0]

    return run


def timed_compile(net, autotune: bool = True, tolerance: float = 1e-4) -> dict:
    """Compile ``net`` into the cache and check it against the eager network.

    The check plans 16 seeded synthetic scenes both ways; a library whose
    controls differ by more than ``tolerance`` is deleted and an error raised,
    so a miscompiled plan can never be picked up (Inductor's generated GEMM
    once computed ``addmm`` with a non-constant bias wrongly here).
    """
    from planner.config import SyntheticConfig
    from planner.synthetic import generate

    def check(runner) -> dict:
        scenes, _ = generate(16, 777, net.cfg, SyntheticConfig())
        err = 0.0
        with torch.inference_mode():
            for i in range(scenes.batch):
                one = scenes[i]
                err = max(err, float((runner(one) - net(one)).abs().max()))
        if not err <= tolerance:
            raise RuntimeError(f"the compiled plan differs from the network by {err:.3g} (> {tolerance}); not cached")
        return {"max_abs_diff": err}

    return _checked(cache_path(net), lambda tmp: compile_plan(net, tmp, autotune=autotune), _load, check)
