"""Unsupervised training: minimise the driving cost of the network's own rollout.

No demonstrations: each step draws fresh synthetic scenes (seeded by
``(seed, epoch, step)``, so a resumed run sees exactly the scenes an
uninterrupted one would), rolls the planned controls through the dynamics and
back-propagates the cost. With ``train.scene_files`` (Scene files generated
from real road geometry by ``rnnplan scenes``), a ``train.real_fraction``
share of every batch is a seeded random subset of those scenes instead; the
run folder's ``scene_files.json`` records their digests, and resuming checks
them, so a resumed run trains on the same scenes.

Run folder ``runs/<name>/``: ``config.json`` (resolved TrainRunConfig),
``metrics.csv`` (one row per epoch), ``checkpoints/last.pt`` (full training
state, written atomically every ``CHECKPOINT_EVERY`` epochs and at the end),
``model.pt`` (the planner alone, loadable by :func:`planner.checkpoint.load_planner`).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
import sys
import time
from pathlib import Path
import torch

from planner.checkpoint import CheckpointError, load_planner, mismatch, save_planner
from planner.config import ConfigError, TrainRunConfig, dumps, from_dict, to_dict
from planner.cost import TERMS
from planner.model import PlannerNet, plan_cost
from planner.scene import Scene, SceneError
from planner.dynamics import initial_state
from planner.synthetic import World, generate, generate_world
from planner.unroll import unroll_costs
from planner.grow import GROWN, grown, transfer_state

EVAL_SEED = 987_654_321
EVAL_SCENES = 512     # held-out scenes (seed EVAL_SEED) evaluated at each epoch's end: one default-recipe batch
CHECKPOINT_EVERY = 5  # epochs between checkpoints (and after the last) [epochs]: a killed run loses at most 5 epochs
LR_MIN = 1e-5         # the cosine schedule's learning rate at the last epoch: 1/200 of the default preset's 2e-3,
#                       so the last epochs settle the weights (every stage since train_fb_dt01; the earlier four
#                       ended at 5e-5)
UNROLL_DT = 0.1       # closed-loop unroll: how long each first control is executed [s]: the loop's own step
#                       (sim.scenario's step_length); the earlier stages' 0.5 and 0.25 s trained a coarser loop
UNROLL_BATCH = 128    # closed-loop unroll: only the first this many synthetic scenes of a batch are unrolled, the
#                       rest count their plan's cost alone [scenes]: the open-loop and the unroll stage in one step
#                       (docs/history.md, stop 31), the unroll on a quarter of the default preset's 512
STATE_FORMAT = "rnnplan.trainstate/1"
FIELDS = ["epoch", "lr", "train_loss", "eval_cost", "eval_log_cost", *[f"eval_{t}" for t in TERMS], "seconds",
          "rollouts_per_s"]


class TrainError(RuntimeError):
    """Training cannot start or resume (bad run folder, mismatched config)."""


def loss_fn(costs: dict, kind: str, horizon: int) -> torch.Tensor:
    """Scalar training loss from per-scene cost terms (``planner.cost.evaluate``'s dict, each ``(B,)``).

    ``sum``: the paper's objective, averaged over the batch. ``log``: the mean of
    ``log(1 + cost / T)``: every scene counts by its *relative* improvement, so
    a few infeasible scenes with huge costs do not drown the rest.
    """
    total = costs["total"]
    if kind == "sum":
        return total.mean()
    return torch.log1p(total / horizon).mean()


def step_seed(cfg: TrainRunConfig, epoch: int, step: int) -> int:
    """The seed of one step's scenes."""
    return (cfg.train.seed * 1_000_003 + epoch) * 10_007 + step


def scene_batch(cfg: TrainRunConfig, epoch: int, step: int, real: Scene | None = None) -> Scene:
    """The training scenes of one step (see :func:`training_batch`)."""
    return training_batch(cfg, epoch, step, real)[0]


def training_batch(cfg: TrainRunConfig, epoch: int, step: int, real: Scene | None = None
                   ) -> tuple[Scene, World | None, torch.Tensor | None]:
    """The training scenes of one step; a pure function of the config, epoch, step (and ``real``).

    ``real``: the scenes of ``cfg.train.scene_files`` (:func:`load_scene_files`);
    ``round(real_fraction * batch_size)`` of them are drawn with replacement,
    seeded like the synthetic ones, and put after the synthetic scenes.
    Returns ``(scenes, world, pose)``: ``world`` and ``pose (n, 4)`` (the ego's
    road-frame pose each scene was built at) cover the first ``n`` scenes, the
    synthetic ones (None when there are none), for :mod:`planner.unroll`.
    """
    t = cfg.train
    seed = step_seed(cfg, epoch, step)
    n_real = round(t.real_fraction * t.batch_size) if real is not None else 0
    parts, world, pose = [], None, None
    if n_real < t.batch_size:
        syn, _, world = generate_world(t.batch_size - n_real, seed, cfg.planner, cfg.synthetic)
        pose = initial_state(syn.state[:, 0], syn.state[:, 1])
        parts.append(syn)
    if n_real:
        g = torch.Generator().manual_seed(seed)
        parts.append(real[torch.randint(real.batch, (n_real,), generator=g)])
    return (parts[0] if len(parts) == 1 else Scene.cat(parts)), world, pose


def training_loss(net: PlannerNet, cfg: TrainRunConfig, scenes: Scene, world: World | None = None,
                  pose: torch.Tensor | None = None, compiled: bool = False) -> tuple[torch.Tensor, dict]:
    """The loss of one training step and the cost terms of its plans (each ``(B,)``).

    ``scenes``, ``world``, ``pose``: :func:`training_batch`'s; with
    ``train.unroll_steps`` and a world, the loss averages the plan's and the
    re-plans' (:mod:`planner.unroll`, each first control executed for :data:`UNROLL_DT`), which only
    the first :data:`UNROLL_BATCH` synthetic scenes make. ``compiled``: the cost through ``torch.compile``
    (:func:`planner.cost.step_terms`).
    """
    t = cfg.train
    score = functools.partial(loss_fn, kind=t.loss, horizon=cfg.planner.dynamics.horizon)
    if cfg.planner.model.hypotheses > 1:  # winner takes all: only each scene's cheapest hypothesis learns
        controls = net.select(scenes, net.proposals(scenes))[0]
    else:
        controls = net(scenes)
    c = plan_cost(scenes, controls, cfg.planner, compiled)
    loss = score(c)
    if t.unroll_steps and world is not None:
        # re-plans exist only for the synthetic scenes (the first n), which have a world
        n = min(UNROLL_BATCH, pose.shape[0])
        later = unroll_costs(net, world[:n], pose[:n], controls[:n], t.unroll_steps, UNROLL_DT, cfg.planner,
                             compiled)
        loss = (loss + sum(score(x) for x in later)) / (1 + len(later))
    return loss, c


def load_scene_files(cfg: TrainRunConfig) -> tuple[Scene | None, list[dict]]:
    """All scenes of ``cfg.train.scene_files`` as one batch (None without files) and ``[{path, digest, scenes}]``.

    Raises TrainError when a file is unreadable or its scene size (points,
    objects) differs from the planner's.
    """
    files = cfg.train.scene_files
    if not files:
        return None, []
    scenes, info = [], []
    sc = cfg.planner.scene
    for path in files:
        try:
            s, _ = Scene.load(path)
        except SceneError as e:
            raise TrainError(str(e)) from None
        if s.n_points != sc.n_points or s.k_objects != sc.k_objects:
            raise TrainError(f"{path}: scenes have n={s.n_points}, k={s.k_objects}; the planner needs "
                             f"n={sc.n_points}, k={sc.k_objects}")
        scenes.append(s)
        info.append({"path": str(path), "digest": s.digest(), "scenes": s.batch})
    return Scene.cat(scenes), info


def evaluate_cost(net: PlannerNet, scenes: Scene) -> dict[str, float]:
    """Mean cost terms of the network's plans on ``scenes``."""
    with torch.no_grad():
        c = plan_cost(scenes, net(scenes), net.cfg)
    out = {f"eval_{t}": float(c[t].mean()) for t in TERMS}
    out["eval_cost"] = float(c["total"].mean())
    out["eval_log_cost"] = float(torch.log1p(c["total"] / net.cfg.dynamics.horizon).mean())
    return out


def lr_at(cfg: TrainRunConfig, epoch: int) -> float:
    t = cfg.train
    if t.lr_schedule == "constant" or t.epochs <= 1:
        return t.lr
    return LR_MIN + 0.5 * (t.lr - LR_MIN) * (1 + math.cos(math.pi * epoch / (t.epochs - 1)))


def train(cfg: TrainRunConfig, run_dir: str | Path, resume: bool = False, progress: bool = True,
          stop_after_epochs: int | None = None) -> PlannerNet:
    """Train (or resume) into ``run_dir``; returns the trained network.

    ``stop_after_epochs`` ends the call early (as if killed after that many
    epochs of this call) — used by tests of resuming.
    """
    cfg.validate()
    run = Path(run_dir)
    ckpt_path = run / "checkpoints" / "last.pt"
    if resume:
        if not ckpt_path.is_file():
            raise TrainError(f"{run}: nothing to resume (no checkpoints/last.pt)")
        changes = resume_changes(run, cfg)  # before any work: a refused option leaves the run as it was
    torch.set_num_threads(cfg.train.threads)
    torch.manual_seed(cfg.train.seed)
    net = PlannerNet(cfg.planner)
    if cfg.train.init and not resume:
        _init_from(net, cfg)
    compiled = cfg.train.compile  # the cost always, the recurrence's step where the net has one
    if compiled:
        net.compile_training_step()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.train.lr)
    start_epoch, real = _open_run(cfg, run, resume, net, opt, changes if resume else [])
    eval_scenes, _ = generate(EVAL_SCENES, EVAL_SEED, cfg.planner, cfg.synthetic)
    t_cfg = cfg.train
    total_steps = (t_cfg.epochs - start_epoch) * t_cfg.steps_per_epoch
    bar = _bar(total_steps, progress)
    if compiled:
        bar.note("the first step compiles the recurrence and the cost (train.compile; ~1 min once, then cached)")
    done_epochs = 0
    for epoch in range(start_epoch, t_cfg.epochs):
        lr = lr_at(cfg, epoch)
        for group in opt.param_groups:
            group["lr"] = lr
        net.train()
        t0 = time.perf_counter()
        losses = []
        for step in range(t_cfg.steps_per_epoch):
            loss, c = _step(net, cfg, opt, epoch, step, real, compiled)
            losses.append(loss)
            bar.update(1, {"epoch": epoch, "loss": loss, "col": float(c["col"].detach().mean()),
                           "cte": float(c["cte"].detach().mean())})
        secs = time.perf_counter() - t0
        net.eval()
        row = {"epoch": epoch + 1, "lr": lr, "train_loss": sum(losses) / len(losses), **evaluate_cost(net, eval_scenes),
               "seconds": secs, "rollouts_per_s": t_cfg.steps_per_epoch * t_cfg.batch_size / secs}
        with open(run / "metrics.csv", "a", newline="") as f:
            csv.DictWriter(f, FIELDS).writerow(row)
        last = epoch + 1 == t_cfg.epochs
        if (epoch + 1) % CHECKPOINT_EVERY == 0 or last:
            _atomic_save({"format": STATE_FORMAT, "net": net.state_dict(), "opt": opt.state_dict(),
                          "epoch": epoch + 1}, ckpt_path)
        done_epochs += 1
        if stop_after_epochs is not None and done_epochs >= stop_after_epochs and not last:
            bar.close()
            return net
    bar.close()
    meta = {"train_config": to_dict(cfg)}
    if t_cfg.reverse_gear:
        save_planner(net, run / "trained.pt", meta=meta)
        m = cfg.planner.model
        net = grown(net, hypotheses=m.hypotheses + 1, reverse_hypotheses=1)
    save_planner(net, run / "model.pt", meta=meta)
    return net


def _open_run(cfg: TrainRunConfig, run: Path, resume: bool, net: PlannerNet, opt: torch.optim.Optimizer,
              changes: list) -> tuple[int, object]:
    """The run folder made (fresh) or read back into ``net`` and ``opt`` (resume, with the accepted option
    ``changes`` applied) -> ``(the epoch to start at, the real-geometry scenes or None)``."""
    start_epoch = 0
    ckpt_path = run / "checkpoints" / "last.pt"
    real, real_info = load_scene_files(cfg)
    if resume:
        start_epoch = _resume_state(ckpt_path, net, opt)
        saved_files = run / "scene_files.json"
        if real_info and (not saved_files.is_file() or json.loads(saved_files.read_text()) != real_info):
            raise TrainError(f"{run}: the scene files differ from those the run started with (scene_files.json)")
        if cfg.train.epochs < start_epoch:
            raise TrainError(f"{run}: train.epochs {cfg.train.epochs} is below the {start_epoch} epochs its "
                             f"checkpoints/last.pt holds")
        if changes:  # applied: the run's config.json is now the config it continues with
            _atomic_write_text(run / "config.json", dumps(cfg))
            for name, old, new in changes:
                print(f"resume: {name} {_show(old)} -> {_show(new)}", file=sys.stderr)
        _truncate_csv(run / "metrics.csv", start_epoch)
    else:
        if ckpt_path.exists():
            raise TrainError(f"{run}: already holds a training run; use --resume or another --name")
        run.mkdir(parents=True, exist_ok=True)
        (run / "config.json").write_text(dumps(cfg))
        if real_info:
            (run / "scene_files.json").write_text(json.dumps(real_info, indent=2))
        with open(run / "metrics.csv", "w", newline="") as f:
            csv.writer(f).writerow(FIELDS)
    return start_epoch, real


def _step(net: PlannerNet, cfg: TrainRunConfig, opt: torch.optim.Optimizer, epoch: int, step: int, real,
          compiled: bool) -> tuple[float, dict]:
    """One optimizer step on a fresh batch -> ``(loss, the batch's cost terms)``."""
    t_cfg = cfg.train
    scenes, world, pose = training_batch(cfg, epoch, step, real)
    loss, c = training_loss(net, cfg, scenes, world, pose, compiled)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if t_cfg.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(net.parameters(), t_cfg.grad_clip)
    opt.step()
    return float(loss.detach()), c


# what a resume may change: how long the run goes on and how it is run, not what it trains
# (train.epochs also moves the cosine schedule's end, so the remaining epochs' learning rates follow it)
RESUMABLE = ("train.epochs", "train.threads")


def config_changes(a, b, prefix: str = "") -> list[tuple[str, object, object]]:
    """Every leaf field (dotted name, value in ``a``, value in ``b``) where the config dataclasses differ."""
    out = []
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(va):
            out += config_changes(va, vb, prefix + f.name + ".")
        elif va != vb:
            out.append((prefix + f.name, va, vb))
    return out


def resume_changes(run_dir: str | Path, cfg: TrainRunConfig) -> list[tuple[str, object, object]]:
    """The fields where ``cfg`` differs from the run's saved config.json, each one that :data:`RESUMABLE`
    allows; any other difference is a :class:`TrainError` naming each field and both values."""
    path = Path(run_dir) / "config.json"
    saved = load_run_config(run_dir)  # compared as configs: a field added since the run was saved has its default
    changes = config_changes(saved, cfg)
    refused = [c for c in changes if c[0] not in RESUMABLE]
    if refused:
        what = "; ".join(f"{name} is {_show(new)}, the run's is {_show(old)}" for name, old, new in refused)
        raise TrainError(f"{path}: config differs from the run being resumed: {what} (a resume may change only "
                         f"{', '.join(RESUMABLE)}; start another run with --out for the rest)")
    return changes


def _show(v) -> str:
    return repr(v) if isinstance(v, (str, tuple)) else str(v)


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _resume_state(path: Path, net: PlannerNet, opt: torch.optim.Optimizer) -> int:
    """Load the training state at ``path`` into ``net`` and ``opt``; returns the epochs it holds.

    A damaged, foreign or mismatched file is a :class:`TrainError` (one line),
    never a traceback: the run's other files are left as they are.
    """
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated, random bytes, a pickle of other objects: torch raises many kinds
        raise TrainError(f"{path}: not a readable training state ({type(e).__name__}); the run cannot resume "
                         f"from it") from None
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise TrainError(f"{path}: not a training state")
    bad = mismatch(net, state.get("net"))
    if bad:
        raise TrainError(f"{path}: its weights do not fit this run's config ({bad})")
    try:
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        return int(state["epoch"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise TrainError(f"{path}: a training state this run's config does not fit ({first})") from None


def _init_from(net: PlannerNet, cfg: TrainRunConfig) -> None:
    """Copy the weights of ``cfg.train.init`` into ``net`` (a fine-tuning run)."""
    try:
        src = load_planner(cfg.train.init)
    except CheckpointError as e:
        raise TrainError(f"train.init: {e}") from None
    # the cost may differ (fine-tuning to another objective), how far the network
    # sees objects (fine-tuning to a faded range) and the planning step (fine-tuning
    # to a longer horizon of as many steps); what the weights' shapes mean may not
    m = cfg.planner.model
    same = dataclasses.replace(
        src.cfg, cost=cfg.planner.cost,
        dynamics=dataclasses.replace(src.cfg.dynamics, dt=cfg.planner.dynamics.dt),
        model=dataclasses.replace(src.cfg.model, object_fade=m.object_fade,
                                  object_lane=m.object_lane, **{k: getattr(m, k) for k in GROWN}))
    if (same != cfg.planner or (src.cfg.model.object_lane and not m.object_lane)
            or src.cfg.model.hypotheses > m.hypotheses):
        raise TrainError(f"train.init: {cfg.train.init} was trained with another planner config "
                         f"(only planner.cost, planner.dynamics.dt, the model's object_fade, "
                         f"switching object_lane on, adding hypotheses and their gears may differ)")
    transfer_state(src, net)


def load_run_config(run_dir: str | Path) -> TrainRunConfig:
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise TrainError(f"{path}: no such file")
    try:
        # a run to go on: a removed option at a value older runs were trained with is refused (config.Earlier)
        return from_dict(TrainRunConfig, json.loads(path.read_text()), earlier=False)
    except (json.JSONDecodeError, ConfigError, TypeError) as e:
        raise TrainError(f"{path}: not a training config ({e})") from None


def _atomic_save(obj, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def _truncate_csv(path: Path, epochs: int) -> None:
    """Drop metric rows written after the checkpoint being resumed from."""
    rows = list(csv.reader(open(path))) if path.exists() else [FIELDS]
    keep = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= epochs]
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows(keep)


class _bar:
    """tqdm progress bar (rate and ETA) or nothing."""

    def __init__(self, total: int, enabled: bool, unit: str = "step"):
        self.t = None
        if enabled:
            from tqdm import tqdm
            self.t = tqdm(total=total, unit=unit, dynamic_ncols=True)

    def update(self, n: int, post: dict) -> None:
        if self.t is not None:
            self.t.update(n)
            self.t.set_postfix({k: (f"{v:.3g}" if isinstance(v, float) else v) for k, v in post.items()}, refresh=False)

    def note(self, text: str) -> None:
        if self.t is not None:
            self.t.write(text)

    def close(self) -> None:
        if self.t is not None:
            self.t.close()
