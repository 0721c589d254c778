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
a stale library. :func:`fast_plan` uses a cached
library where one exists and TorchScript otherwise. Outputs agree with the
eager network to float rounding (~1e-5 after 30 steps), like TorchScript's.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import platform
import time
import warnings
from pathlib import Path
from typing import Callable

import torch
from torch import Tensor

from planner.config import SyntheticConfig, to_dict
from planner.model import REVERSE_SPEED, _TensorPlanner, _example_scene
from planner.modes import MODES, ModeStep
from planner.scene import SCENE_FIELDS, Scene
from planner.synthetic import generate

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

    path = Path(path) if path is not None else cache_path(net)
    net.eval()
    example = tuple(_example_scene(net.cfg).tensors().values())
    return _compile_module(_TensorPlanner(net), example, path, autotune)


def _compile_module(module: torch.nn.Module, example: tuple[Tensor, ...], path: Path, autotune: bool,
                    freezing: bool = True) -> Path:
    """``module`` exported at ``example``'s shapes and compiled into the package ``path``; ``freezing``
    folds the weights into the graph (off for the mode step: its constant folding trips over the
    planner's index tensors, torch 2.13)."""
    import torch._inductor.config as ic

    path.parent.mkdir(parents=True, exist_ok=True)
    # measured at 8 steps: memory planning 0.21 -> 0.16 ms a plan, stack buffers 0.15; every
    # concatenation (the 13 features, the pose) as one pointwise loop instead of one aliased
    # buffer per input: 0.178 -> 0.125 ms (A/B in one process)
    patch = {"freezing": freezing, "memory_planning": True, "aot_inductor.allow_stack_allocation": True,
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


# ---- the default planner's whole batch-1 plan (planner.modes.ModeStep) as one call ------------------------
def step_key(net, modes) -> str:
    """Hex digest of what the compiled mode step depends on: the network (:func:`network_key`: weights and
    config, so the judging cost too) and the mode set. The planner's source is not in the key (an
    unrelated edit would throw a 15-minute build away): :func:`load_step` checks the library against
    the eager step instead, every time it loads it."""
    h = hashlib.sha256(network_key(net).encode())
    h.update(json.dumps(to_dict(modes), sort_keys=True).encode())
    return h.hexdigest()[:24]


def step_path(net, modes=None) -> Path:

    return cache_dir() / f"step_{step_key(net, modes or MODES)}.pt2"


def _step_example(cfg) -> tuple[Tensor, ...]:

    return tuple(_example_scene(cfg).tensors().values())


def load_step(net, modes=None):
    """The cached compiled mode step of ``net`` as ``scene (batch 1) -> (controls (1, C, T, 2), cost (1, C),
    first (1, C))`` of every candidate (see :class:`planner.modes.ModeStep`), or None: nothing cached
    for exactly this network and mode set, the library does not load here, or it no longer does what
    the eager step does on the probe scenes (the planner's code changed since it was built)."""
    run = _load_step(step_path(net, modes))
    if run is None:
        return None
    try:
        _check_step(run, net, modes, scenes=4)
    except Exception:  # another signature (an older build), or it no longer does what the code does
        return None
    return run


def _load_step(path: Path):
    loader = _loader(path)
    if loader is None:
        return None

    @torch.inference_mode()
    def run(scene: Scene) -> tuple[Tensor, ...]:
        return tuple(loader.run([getattr(scene, name).contiguous() for name in SCENE_FIELDS]))

    return run


def timed_compile_step(net, modes=None, autotune: bool = False, tolerance: float = 1e-3) -> dict:
    """Compile ``net``'s :class:`~planner.modes.ModeStep` into the cache and check it against the eager step
    on 16 seeded synthetic scenes with vehicles: every candidate's first violation equal, the cost of every
    clean one (what the choice compares) within ``tolerance`` relative, and the cheapest
    one's controls within ``10 * tolerance``; anything else is not cached."""

    modes = modes or MODES
    net.eval()

    def build(tmp: Path) -> None:
        _compile_module(ModeStep(net, net.cfg, modes), _step_example(net.cfg), tmp, autotune, freezing=False)

    return _checked(step_path(net, modes), build, _load_step,
                    lambda run: _check_step(run, net, modes, 16, tolerance))


def _check_step(run, net, modes, scenes: int, tolerance: float = 1e-3) -> dict:
    """Raise RuntimeError unless the compiled step ``run`` rates ``scenes`` seeded synthetic scenes with
    vehicles as the eager :class:`~planner.modes.ModeStep` does (see :func:`timed_compile_step`)."""

    module = ModeStep(net, net.cfg, modes or MODES)
    batch, _ = generate(scenes, 778, net.cfg, SyntheticConfig(p_objects=1.0))
    err = 0.0
    with torch.inference_mode():
        for i in range(batch.batch):
            u, cost, first = run(batch[i])
            u0, cost0, first0 = module(*batch[i].tensors().values())
            # the costs the choice compares: the clean candidates'. Where none is clean it takes the stop
            # that violates latest (the violations are compared exactly) and reads costs only to break a
            # tie, and a violating plan's cost may differ by more than rounding (measured: 0.3 % for
            # a stop in a scene where every candidate starts in violation)
            clean = first0 == net.cfg.dynamics.horizon
            rel = float(((cost - cost0).abs() / cost0.abs().clamp_min(1.0))[clean].max()) if clean.any() else 0.0
            # the controls of the eager choice: float rounding through 30 fed-back steps moves some
            # candidates' late controls by ~1e-2 where a hypothesis or the gear nearly ties
            best = int(cost0.argmin())
            err = max(err, float((u[0, best] - u0[0, best]).abs().max()))
            if not torch.equal(first, first0) or not rel <= tolerance or not err <= 10 * tolerance:
                raise RuntimeError(f"the compiled mode step rates scene {i} otherwise than the eager one (cost "
                                   f"{rel:.3g} relative, controls {err:.3g}, violations equal: "
                                   f"{torch.equal(first, first0)}); not cached")
    return {"max_abs_diff": err}


def fast_plan(net) -> Runner:
    """``net``'s faster ``plan``: ahead-of-time compiled at batch 1, TorchScript otherwise.

    Batch-1 plans (the closed loop's) run the AOTInductor library that
    ``rnnplan compile`` cached for exactly this network
    (this module), where one exists; every other batch size,
    and batch 1 without a cached library, runs the network traced and
    frozen by TorchScript, which folds the weights into the graph.
    Returns a callable ``scene -> controls (B, T, 2)`` with a ``runtime``
    attribute (``aoti`` or ``torchscript``; ``eager`` where tracing is
    unavailable) naming what batch 1 runs, and ``general``, the
    TorchScript path alone. Both check the Scene's sizes against the
    config first (:meth:`PlannerNet.check_scene`), before any runtime sees it.
    """

    if getattr(net, "_fast_plan", None) is not None:
        return net._fast_plan
    net.eval()
    aoti = load_runner(net)
    twin = net.forward_twin()
    # at speed the gear cannot engage: the twin's plan is this network's, for less work. Not where
    # only this network has a library: the twin's TorchScript would slow this one's library plans
    if twin is not None and (cache_path(twin).is_file() or aoti is None):
        twin_fast = fast_plan(twin)
    else:
        twin_fast = None
    slow = REVERSE_SPEED
    traced: list = []  # built on first use: see below

    def script():
        # Built only when a plan needs it (batch > 1, or no library): building it slows the
        # library's plans in the same process by ~45 % (0.44 -> 0.64 ms, measured), so a
        # closed loop that only plans batch 1 never pays for it
        if not traced:
            example = tuple(_example_scene(net.cfg).tensors().values())
            try:
                with torch.inference_mode(), warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    traced.append(torch.jit.freeze(
                        torch.jit.trace(_TensorPlanner(net), example, check_trace=False).eval()))
            except Exception:  # tracing is an optimisation only
                traced.append(None)
        return traced[0]

    def general(scene: Scene) -> Tensor:
        net.check_scene(scene)
        with torch.inference_mode():
            ts = script()
            if ts is None:
                return net(scene)
            return ts(*scene.tensors().values())

    def fast(scene: Scene) -> Tensor:
        net.check_scene(scene)  # a library built for these sizes reads out of bounds on others
        if twin_fast is not None and bool((scene.state[:, 0] > slow).all()):
            return twin_fast(scene)
        if aoti is not None and scene.state.shape[0] == 1:
            return aoti(scene)
        return general(scene)

    fast.runtime = "aoti" if aoti is not None else "torchscript" if script() is not None else "eager"
    fast.general = general  # the path without the library (bench compares the two)
    fast.twin_runtime = None if twin_fast is None else twin_fast.runtime  # what batch 1 runs at speed
    object.__setattr__(net, "_fast_plan", fast)
    return fast

