"""``rnnplan bench``: speed figures as one JSON object.

Planner part: plan latency at batch 1 on one thread (in a fresh process of
its own, see :func:`plan_latency`; beside it the same plan through the
network's ONNX graph on onnxruntime, ``onnx_plan_ms_*``), batched planning,
training throughput (T = 30), warm-started control optimisation to within
2% of the reference cost, and the paper's per-scene fine-tuning. The
co-simulation part is added by :mod:`sim.bench_cosim`. The default planner's
whole batch-1 plan is timed beside a bare eager GRU planner of the paper's
shape (:func:`default_latency`): machines differ, so its targets are ratios.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time

import numpy as np
import torch

from planner.checkpoint import load_planner
from planner.runtime.compiled import fast_plan
from planner.config import PRESETS, SyntheticConfig
from planner.model import PlannerNet
from planner.lattice import LatticePlanner
from planner.optimize import CONTINUATION, METHODS, ControlOptimizer, finetune, mixed, multistart, reference_cost
from planner.synthetic import generate
from planner.train import training_batch, training_loss

BENCH_SEED = 424242


def _timeit(fn, reps: int) -> np.ndarray:
    out = np.empty(reps)
    for i in range(reps):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out * 1e3


def plan_latency(net: PlannerNet, quick: bool = False) -> dict:
    """Batch-1 plan latency on one thread [ms], the compiled path and (beside it) TorchScript."""
    cfg = net.cfg
    res: dict = {}
    torch.set_num_threads(1)
    one, _ = generate(1, BENCH_SEED, cfg, SyntheticConfig())
    fast = fast_plan(net) if isinstance(net, PlannerNet) else net.plan
    for _ in range(50):
        fast(one)
    lat = _timeit(lambda: fast(one), 200 if quick else 3000)
    res["plan_ms_p50"] = float(np.percentile(lat, 50))
    res["plan_ms_p99"] = float(np.percentile(lat, 99))
    res["plan_runtime"] = getattr(fast, "runtime", "eager")
    if res["plan_runtime"] == "aoti":  # the same machine's TorchScript figure beside it
        for _ in range(20):
            fast.general(one)
        lat = _timeit(lambda: fast.general(one), 50 if quick else 500)
        res["plan_ms_p50_torchscript"] = float(np.percentile(lat, 50))
    if cfg.model.reverse_hypotheses:
        # the same scene from standstill, where the reverse gear engages (planner.model.REVERSE_SPEED)
        still = dataclasses.replace(one, state=one.state * torch.tensor([0.0, 1.0, 1.0]))
        for _ in range(50):
            fast(still)
        lat = _timeit(lambda: fast(still), 200 if quick else 3000)
        res["plan_ms_p50_standstill"] = float(np.percentile(lat, 50))
        res["plan_ms_p99_standstill"] = float(np.percentile(lat, 99))
        res["plan_v0"] = float(one.state[0, 0])
    # last: exporting traces the network with TorchScript, which slows the torch plans after it (see above)
    res.update(onnx_latency(net, one, quick))
    return res


def onnx_latency(net: PlannerNet, one, quick: bool = False) -> dict:
    """``onnx_plan_ms_p50`` / ``_p99``: the same batch-1 plan through the network's ONNX graph on onnxruntime,
    one intra-op thread (:func:`planner.runtime.onnx_plan.onnx_plan`; its export, on first use, is not timed);
    without onnxruntime only ``onnx_plan_note`` saying so."""
    from planner.runtime import onnx_plan

    if not onnx_plan.available():
        return {"onnx_plan_note": f"skipped: onnxruntime or onnx not installed ({onnx_plan.INSTALL_HINT})"}
    plan = onnx_plan.onnx_plan(net, threads=1)
    for _ in range(50):
        plan(one)
    lat = _timeit(lambda: plan(one), 200 if quick else 3000)
    return {"onnx_plan_ms_p50": float(np.percentile(lat, 50)), "onnx_plan_ms_p99": float(np.percentile(lat, 99))}


BARE_GRU = {"hidden": 128, "steps": 30, "inputs": 256}   # the paper's planner shape (issue 40, "Speed")


def bare_gru_planner(hidden: int = BARE_GRU["hidden"], steps: int = BARE_GRU["steps"],
                     inputs: int = BARE_GRU["inputs"]):
    """A bare eager ``torch.nn.GRU`` planner of the paper's shape, the bench's machine yardstick:
    ``x (B, inputs)`` -> a linear encoding (tanh) as the initial hidden state and every step's input,
    one GRU over ``steps`` steps, a linear head to 2 controls, tanh -> ``(B, steps, 2)``."""
    enc, gru, head = torch.nn.Linear(inputs, hidden), torch.nn.GRU(hidden, hidden, batch_first=True), \
        torch.nn.Linear(hidden, 2)

    @torch.inference_mode()
    def plan(x):
        h = torch.tanh(enc(x))
        out, _ = gru(h[:, None].expand(-1, steps, -1), h[None])
        return torch.tanh(head(out))

    return plan


def bench_road_scene(cfg, blocked: bool = False):
    """Batch 1 at ``cfg``'s scene sizes: a straight three-lane road (boundaries at +-4.8 m), the ego on
    the middle lane at 2 m/s (vd 7), parked cars' axis points on the side lanes (+-3.2 m) every 15.6 m
    from 8 m ahead, as on the co-simulation bench road; ``blocked``: also a stopped car's axis points
    30-33 m ahead on the ego's lane (around_object's start)."""
    from planner.scene import Scene

    sc = cfg.scene
    car = [[x + dx, y] for i, x in enumerate(np.arange(8.0, 200.0, 15.6)) for y in [(3.2, -3.2)[i % 2]]
           for dx in (0.0, 1.5, 3.0)]
    if blocked:
        car += [[30.0 + dx, 0.0] for dx in (0.0, 1.5, 3.0)]
    return Scene.from_polylines([2.0, 0.0, 7.0], [[-10, 0], [300, 0]], [[-10, 4.8], [300, 4.8]],
                                [[-10, -4.8], [300, -4.8]], car, n=sc.n_points, spacing=sc.spacing, k=sc.k_objects)


def _percentiles(key: str, fn, quick: bool, warm: int = 20) -> dict:
    """``fn()`` timed at one call each [ms] -> ``{key_p50, key_p99}``."""
    for _ in range(warm):
        fn()
    lat = _timeit(fn, 50 if quick else 1000)
    return {f"{key}_p50": float(np.percentile(lat, 50)), f"{key}_p99": float(np.percentile(lat, 99))}


def default_latency(planner, quick: bool = False) -> dict:
    """The default planner's whole batch-1 ``plan(scene)`` on one thread [ms] on the bench road, free
    and blocked (:func:`bench_road_scene`), each plan from a fresh loop (``reset``), and the bare GRU
    planner (:func:`bare_gru_planner`) timed beside it; the ratios are p50 / the bare planner's p50.
    Measured in the bench's process after the loop's episodes, like the ``cosim_*`` figures (not in a
    fresh process like ``plan_ms_*``)."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    bare, x = bare_gru_planner(), torch.randn(1, BARE_GRU["inputs"])
    res = _percentiles("bare_gru_plan_ms", lambda: bare(x), quick)
    for key, blocked in (("default_plan_ms", False), ("default_blocked_plan_ms", True)):
        scene = bench_road_scene(planner.cfg, blocked)

        def plan():
            planner.reset()
            planner.plan(scene)

        res.update(_percentiles(key, plan, quick))
    res["default_plan_ratio"] = res["default_plan_ms_p50"] / res["bare_gru_plan_ms_p50"]
    res["default_blocked_plan_ratio"] = res["default_blocked_plan_ms_p50"] / res["bare_gru_plan_ms_p50"]
    res["default_plan_runtime"] = planner.runtime
    return res


def _in_fresh_process(part: str, checkpoint: str | None, quick: bool) -> dict:
    """:func:`plan_latency` (``part`` ``latency``) or :func:`bench_training`
    (``training``) in a new interpreter that does nothing else.

    A process that has run SUMO, the numba kernels or built the TorchScript
    path plans and trains measurably slower afterwards (building TorchScript
    alone: batch-1 plans 0.44 -> 0.64 ms, README "Speed"; training 8,300 ->
    6,600 rollouts/s, after a SUMO episode 5,800, after both ~3,900); a
    planning or training process measured on its own is what a user's
    ``rnnplan train`` or planner process sees. The loop's own plan figure
    (``cosim_plan_ms_p50``) is measured inside the loop.
    """
    cmd = [sys.executable, "-m", "sim.bench", part, checkpoint or "", "1" if quick else "0"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"{part} benchmark process failed (exit {done.returncode}): {tail}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def bench_planner(net: PlannerNet, quick: bool = False, checkpoint: str | None = None) -> dict:
    cfg = net.cfg
    res = _in_fresh_process("latency", checkpoint, quick)
    res["plan_latency_process"] = "fresh"
    fast = fast_plan(net) if isinstance(net, PlannerNet) else net.plan
    big, _ = generate(256, BENCH_SEED + 1, cfg, SyntheticConfig())
    torch.set_num_threads(2)
    fast(big)
    t = _timeit(lambda: fast(big), 5 if quick else 30)
    res["plan_batch256_scenes_per_s"] = float(256 / (np.median(t) / 1e3))

    res.update(_in_fresh_process("training", checkpoint, quick))
    res["train_process"] = "fresh"
    res.update(bench_optimizer(net, quick))
    return res


def bench_training(quick: bool) -> dict:
    """Scene-rollouts per second of the default preset's training step (T = 30, 2 threads).

    ``train_rollouts_per_s`` is the preset as it trains (its recurrence and
    cost compiled, ``train.compile``; the compile itself is excluded, as the
    warm-up step); ``train_rollouts_per_s_eager`` the same step without it.
    """
    cfg = PRESETS["default"]
    torch.set_num_threads(2)
    out = {}
    for key, compiled in (("train_rollouts_per_s", cfg.train.compile), ("train_rollouts_per_s_eager", False)):
        torch.manual_seed(0)
        train_net = PlannerNet(cfg.planner)
        if compiled:
            train_net.compile_training_step()
        opt = torch.optim.Adam(train_net.parameters(), lr=1e-3)

        def step(i: int) -> None:
            loss, _ = training_loss(train_net, cfg, *training_batch(cfg, 0, i), compiled=compiled)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        step(0)
        n = 3 if quick else 20
        t0 = time.perf_counter()
        for i in range(n):
            step(i + 1)
        out[key] = n * cfg.train.batch_size / (time.perf_counter() - t0)
    return {**out, "train_batch": cfg.train.batch_size, "train_horizon": cfg.planner.dynamics.horizon}


def bench_optimizer(net: PlannerNet, quick: bool) -> dict:
    """Warm-started control optimisation at batch 1 until within 2% of the reference cost.

    The reference is :func:`planner.optimize.reference_cost` (the lowest of cold and
    warm-started 400-iteration Newton and projected Newton). Every method is measured, the
    Newton ones also with the smoothing continuation (``*_cont``, :data:`planner.optimize.CONTINUATION`), and
    with it from two starts at once (``*_cont_lattice``: the network's plan and the lattice planner's,
    its cheapest candidate without a violation, :func:`planner.optimize.multistart`; an iteration advances
    both, so it costs about twice the work of one), and ``mixed_cont``: :func:`planner.optimize.mixed`, those
    two starts and the network's under projected Newton (three rows). A scene that never gets within 2% in
    ``cap`` iterations counts as ``cap + 1``.
    ``opt_iters_to_2pct`` / ``opt_ms_to_2pct`` are the medians of the method
    with the fewest median iterations (then the least time);
    ``paper_opt_iters_to_converge`` is the paper's weight fine-tuning.
    """
    cfg = net.cfg
    # quick (tests): a smoke run of every method, not a measurement
    count = 2 if quick else 30
    cap = 10 if quick else 100
    scenes, _ = generate(count, BENCH_SEED + 2, cfg, SyntheticConfig())
    torch.set_num_threads(2)
    ref = reference_cost(scenes, net, cfg, iterations=5 if quick else 400)
    torch.set_num_threads(1)
    res: dict = {"opt_scenes": count, "opt_cap": cap}
    best = None
    newtons = [m for m in METHODS if m != "lbfgs"]
    runs = ([(m, m, None, "network") for m in METHODS] + [(f"{m}_cont", m, CONTINUATION, "network") for m in newtons]
            + [(f"{m}_cont_lattice", m, CONTINUATION, "lattice") for m in newtons]
            + [("mixed_cont", "newton", CONTINUATION, "mixed")])
    lattice = LatticePlanner(cfg)
    for method, kind, cont, starts in runs:
        opt = ControlOptimizer(cfg, iterations=cap, method=kind, continuation=cont)
        iters, ms = [], []
        for i in range(count):
            s = scenes[i]
            target = ref[i: i + 1] * 1.02
            t0 = time.perf_counter()
            if starts != "network":  # the lattice's timing included: it is part of the method
                lattice.reset()  # its side choice belongs to one closed loop, not to the next scene
                u, lat = net.plan(s), lattice.plan(s)
                r = (mixed(opt, s, u, lat, target=target) if starts == "mixed"
                     else multistart(opt, s, [u, lat], target=target))
            else:
                r = opt.optimize(s, net.plan(s), target=target)
            ms.append((time.perf_counter() - t0) * 1e3)
            hit = (r.history[:, 0] <= target[0]).nonzero()
            iters.append(int(hit[0, 0]) if len(hit) else cap + 1)
        it, ms = np.array(iters), np.array(ms)
        res[f"{method}_iters_to_2pct_median"] = float(np.median(it))
        res[f"{method}_reached_2pct_in_25_rate"] = float(np.mean(it <= 25))
        res[f"{method}_reached_2pct_rate"] = float(np.mean(it <= cap))
        res[f"{method}_ms_median"] = float(np.median(ms))
        cand = (method, float(np.median(it)), float(np.median(ms)))
        if best is None or cand[1:] < best[1:]:
            best = cand
    res["opt_method"] = best[0]
    res["opt_iters_to_2pct"] = best[1]
    res["opt_ms_to_2pct"] = best[2]
    fin = [finetune(net, scenes[i], max_iterations=60 if quick else 1000).iterations
           for i in range(1 if quick else min(count, 10))]
    res["paper_opt_iters_to_converge"] = float(np.median(fin))
    return res


def run_bench(args) -> dict:
    """All parts, one flat JSON object. The closed loop's own split (SUMO step,
    observation, plan inside the loop) is also given nested under ``cosim``,
    since ``plan_ms_p50`` at top level is the planner part's batch-1 figure."""
    from sim.bench_cosim import bench_cosim
    from sim.bench_scenes import bench_scenes
    from sim.planners import DEFAULT_PLANNER, make_planner

    net = load_planner(args.checkpoint)
    # the loop first: the planner part builds the TorchScript path (for its batch-256 and
    # comparison figures), which slows the compiled batch-1 plan for the rest of the process,
    # and an episode's process never builds it (planner.runtime.compiled.fast_plan)
    cosim = bench_cosim(net, quick=args.quick)
    # the default planner on the same road, and its whole batch-1 plan timed alone beside the bare GRU
    default = make_planner(DEFAULT_PLANNER, args.checkpoint)
    cosim_default = bench_cosim(default, quick=args.quick)
    latency = default_latency(default, quick=args.quick)
    res = bench_planner(net, quick=args.quick, checkpoint=args.checkpoint)
    res["cosim"] = {k: cosim[k] for k in ("sumo_step_ms_p50", "observe_ms_p50", "plan_ms_p50")}
    res["cosim_plan_ms_p50"] = cosim.pop("plan_ms_p50")
    res.update(cosim)
    res["cosim_default_steps_per_s"] = cosim_default["cosim_steps_per_s"]
    res["cosim_default_plan_ms_p50"] = cosim_default["plan_ms_p50"]
    res.update(latency)
    res.update(bench_scenes(net.cfg, quick=args.quick))
    return res


if __name__ == "__main__":  # python -m sim.bench latency|training CHECKPOINT QUICK: one JSON line
    if len(sys.argv) == 4 and sys.argv[1] == "latency":
        print(json.dumps(plan_latency(load_planner(sys.argv[2] or None), quick=sys.argv[3] == "1")))
    elif len(sys.argv) == 4 and sys.argv[1] == "training":
        print(json.dumps(bench_training(quick=sys.argv[3] == "1")))
    else:
        sys.exit("usage: python -m sim.bench latency|training CHECKPOINT|'' 0|1")
