"""The ``rnnplan`` command line.

Options of ``train`` are generated from the configuration dataclasses
(``--train.lr``, ``--planner.model.hidden``, ...): each field's help text is its
``--help``. Every bad input ends in one ``error: ...`` line and exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import typing
from pathlib import Path

from planner.config import ConfigError, ModelConfig, SyntheticConfig, TrainRunConfig, preset, replace_path, PRESETS
from planner.optimize import CONTINUATION, METHODS
from planner.grow import GROWN
from planner.model import check_config

RUNS = Path("runs")


class UsageError(ValueError):
    """A command-line value is out of range or inconsistent."""


def _known_errors() -> tuple[type[BaseException], ...]:
    from planner.checkpoint import CheckpointError
    from planner.runtime.onnx_plan import OnnxError
    from planner.scene import SceneError
    from planner.train import TrainError
    from sim.errors import SimError
    return (ConfigError, SceneError, CheckpointError, TrainError, UsageError, SimError, OnnxError, OSError)


# ---- dataclass -> argparse ------------------------------------------------------------
CFG = "cfg:"  # dest prefix of the generated options (config_from_args reads them back)


def add_config_args(parser: argparse.ArgumentParser, cls: type, prefix: str = "",
                    only: tuple[str, ...] | None = None, *, defaults: typing.Any = None,
                    others: dict[str, typing.Any] | None = None, unset: str | None = None) -> None:
    """One ``--a.b.c`` option per leaf field of the (nested) dataclass ``cls`` (``only``: of these fields),
    in one argument group per dataclass (title ``a.b``, description its docstring's first line).

    The options' argparse defaults are None (a value not given keeps the configuration's); their help ends
    with ``(default: V)``, V from ``defaults`` (an instance of ``cls``, e.g. the preset the command resolves
    against; None: ``cls()``), followed by ``; LABEL: W`` for each ``others`` instance whose value differs
    (``{"--preset paper": PRESETS["paper"]}``). ``unset``: the default's text instead, where the value left
    out comes from elsewhere (``grow``: "the checkpoint's")."""
    if defaults is None and unset is None:
        defaults = cls()
    others = others or {}
    hints = typing.get_type_hints(cls)
    group = None
    for f in dataclasses.fields(cls):
        if only is not None and f.name not in only:
            continue
        name = prefix + f.name
        ftype = hints[f.name]
        if dataclasses.is_dataclass(ftype):
            add_config_args(parser, ftype, name + ".", defaults=None if unset else getattr(defaults, f.name),
                            others={k: getattr(v, f.name) for k, v in others.items()}, unset=unset)
            continue
        if name == "preset" or f.metadata.get("cli") is False:
            continue
        if group is None:
            group = parser.add_argument_group(prefix.rstrip(".") or cls.__name__, _first_line(cls))
        if unset is not None:
            shown = unset
        else:
            value = getattr(defaults, f.name)
            shown = _show(value) + "".join(f"; {label}: {_show(getattr(o, f.name))}" for label, o in others.items()
                                           if getattr(o, f.name) != value)
        text = f.metadata.get("help", "")
        kw: dict = {"dest": CFG + name, "default": None, "metavar": _metavar(ftype, f.metadata),
                    "help": f"{text} (default: {shown})".replace("%", "%%"), "type": _parser(ftype, f.default)}
        if "choices" in f.metadata:
            kw["choices"] = f.metadata["choices"]
        group.add_argument("--" + name, **kw)


def _first_line(cls: type) -> str:
    """The first line of ``cls``'s own docstring ('' for the signature dataclasses write in its place)."""
    doc = (cls.__doc__ or "").strip()
    return "" if doc.startswith(cls.__name__ + "(") else doc.splitlines()[0] if doc else ""


def _metavar(ftype: type, meta: typing.Mapping) -> str:
    if "metavar" in meta:
        return meta["metavar"]
    if "choices" in meta:
        return "{" + ",".join(meta["choices"]) + "}"
    return {bool: "{true,false}", int: "N", float: "X", tuple: "A,B,..."}.get(ftype, "TEXT")


def _parser(ftype: type, default: typing.Any):
    if ftype is bool:
        return _parse_bool
    if ftype is tuple:  # comma-separated, each item of the default's item type (str without one)
        item = type(default[0]) if isinstance(default, tuple) and default else str
        return lambda s: tuple(item(x) for x in s.split(",") if x.strip()) if s.strip() else ()
    return ftype


def _show(v: typing.Any) -> str:
    """A default as one types it on the command line."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        g = f"{v:g}"
        return g if float(g) == v else repr(v)
    if isinstance(v, tuple):
        return ",".join(map(_show, v)) if v else "none"
    if isinstance(v, str):
        return v if v else "''"
    return str(v)


class HelpFormatter(argparse.HelpFormatter):
    """Every ``rnnplan`` command's help: the generated ``--a.b.c`` options fold into one
    ``[--SECTION.FIELD VALUE]`` in the usage line (each is listed in its group below), and a hand-written
    option whose help names no default gets ``(default: V)`` where V says something (not None, False, [])."""

    def add_usage(self, usage, actions, groups, prefix=None):
        if usage is None and any(a.dest.startswith(CFG) for a in actions):
            actions = [a for a in actions if not a.dest.startswith(CFG)]
            actions.append(argparse._StoreAction(["--SECTION.FIELD"], "section_field", metavar="VALUE"))
        super().add_usage(usage, actions, groups, prefix)

    def _get_help_string(self, action):
        text = action.help or ""
        d = action.default
        if ("(default" in text or "default:" in text or action.dest.startswith(CFG) or action.required or not action.option_strings
                or d is None or d is argparse.SUPPRESS or d is False or d == []):
            return text
        return text + f" (default: {_show(d)})".replace("%", "%%")

    def _get_default_metavar_for_optional(self, action):
        """``N`` for a whole number, ``X`` for a real one; otherwise argparse's own (the dest in capitals)."""
        if action.type in (int, positive_int) or getattr(action.type, "__name__", "") == "workers_arg":
            return "N"
        if action.type is float:
            return "X"
        return super()._get_default_metavar_for_optional(action)


def config_from_args(args: argparse.Namespace, base: TrainRunConfig | None = None) -> TrainRunConfig:
    """The preset's config (``base``: this one, a resumed run's saved config) with every option given on the
    command line applied."""
    name = args.preset or "default"
    cfg = preset(name) if base is None else base
    for key, value in vars(args).items():
        if key.startswith(CFG) and value is not None:
            cfg = replace_path(cfg, key[len(CFG):], value)
    if base is None or args.preset is not None:
        cfg = dataclasses.replace(cfg, preset=name)
    if args.scenes:
        cfg = replace_path(cfg, "train.scene_files", tuple(str(Path(p).resolve()) for p in args.scenes))
    cfg.validate()
    check_config(cfg.planner)  # and against the network's constants (planner.model)
    return cfg


def _parse_bool(s: str) -> bool:
    if s.lower() in ("1", "true", "yes", "on"):
        return True
    if s.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {s!r}")


def positive_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {s!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {v}")
    return v


# ---- commands ---------------------------------------------------------------------------
def cmd_train(args) -> int:
    from planner.train import load_run_config, train
    run = RUNS / args.name if args.out is None else Path(args.out)
    # on --resume, the options given are compared with the run's config.json: train.epochs and the like are
    # applied and said ('resume: train.epochs 10 -> 20'), any other change is refused by name (planner.train.RESUMABLE)
    cfg = config_from_args(args, base=load_run_config(run) if args.resume else None)
    train(cfg, run, resume=args.resume, progress=not args.quiet)
    print(json.dumps({"run": str(run), "model": str(run / "model.pt")}))
    return 0


def cmd_openloop(args) -> int:
    import torch
    from planner.checkpoint import load_planner
    from planner.openloop import evaluate
    torch.set_num_threads(args.threads)
    if args.out:
        from sim.checks import writable
        writable(args.out)  # before the minutes of evaluation, not after
    changed = {k[len("cfg:synthetic."):]: v for k, v in vars(args).items()
               if k.startswith("cfg:synthetic.") and v is not None}
    syn = dataclasses.replace(SyntheticConfig(), **changed)
    syn.validate()
    net = load_planner(args.checkpoint)
    result = evaluate(net, args.count, args.seed, syn, ref_iterations=args.ref_iters,
                      plan=openloop_plan(args.planner, net), planner=args.planner)
    if changed:  # the scene distribution, where it is not the default one
        result["synthetic"] = changed
    text = json.dumps(result, indent=2)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        _atomic_write(out / "openloop.json", text)
        from sim.plot_openloop import plot_plans
        plot_plans(net, args.seed, out / "plans.png")
    print(text)
    return 0


OPENLOOP_PLANNERS = ("default", "rnn", "lattice")
OPENLOOP_CHUNK = 64  # scenes per call of a judging planner (its candidates: ~28 plans per scene)


def openloop_plan(name: str, net):
    """The batched plan of ``rnnplan openloop --planner NAME``, ``scene (B) -> controls (B, T, 2)``:
    ``rnn`` the network alone, ``default`` its modes judged (:class:`planner.modes.ModePlanner`, eager),
    ``lattice`` the lattice baseline; the last two on at most :data:`OPENLOOP_CHUNK` scenes a call, each
    chunk without the side kept from the one before (open-loop scenes are independent)."""
    import torch
    if name == "rnn":
        return net.plan
    if name == "default":
        from planner.modes import ModePlanner
        planner = ModePlanner(net.plan, net.cfg)
    elif name == "lattice":
        from planner.lattice import LatticePlanner
        planner = LatticePlanner(net.cfg)
    else:
        raise UsageError(f"unknown open-loop planner {name!r}; expected one of {', '.join(OPENLOOP_PLANNERS)}")

    def plan(scene):
        out = []
        for lo in range(0, scene.batch, OPENLOOP_CHUNK):
            planner.reset()
            out.append(planner.plan(scene[lo:lo + OPENLOOP_CHUNK]))
        planner.reset()
        return torch.cat(out)
    return plan


def cmd_optimize(args) -> int:
    import time
    import torch
    from planner.checkpoint import load_planner
    from planner.model import plan_cost
    from planner.optimize import ControlOptimizer, finetune, mixed, multistart
    from planner.scene import Scene
    from planner.synthetic import generate
    torch.set_num_threads(1)
    if args.mode == "finetune" and (args.continuation or args.lattice_start or args.mixed):
        raise UsageError("--continuation, --lattice-start and --mixed apply to --mode controls, not finetune")
    if args.continuation and args.method == "lbfgs":
        raise UsageError("--continuation needs --method newton or pnewton")
    if args.mixed and (args.method != "newton" or args.lattice_start):
        raise UsageError("--mixed sets its own starts and a method per start: give it without --method and "
                         "--lattice-start")
    net = load_planner(args.checkpoint)
    if args.scene:
        scenes, _ = Scene.load(args.scene)
        if not 0 <= args.index < scenes.batch:
            raise UsageError(f"--index {args.index} outside the {scenes.batch} scenes of {args.scene}")
        scene = scenes[args.index]
    else:
        scene = generate(1, args.seed, net.cfg, SyntheticConfig())[0]
    c0 = float(plan_cost(scene, net.plan(scene), net.cfg)["total"])
    t0 = time.perf_counter()
    if args.mode == "finetune":
        r = finetune(net, scene, max_iterations=args.iterations)
        out = {"mode": "finetune", "network_cost": c0, "optimized_cost": min(r.cost_history),
               "iterations": r.iterations, "converged": r.converged}
    else:
        opt = ControlOptimizer(net.cfg, iterations=args.iterations, method=args.method,
                               continuation=CONTINUATION if args.continuation else None)
        if args.lattice_start or args.mixed:
            from planner.lattice import LatticePlanner
            u, lat = net.plan(scene), LatticePlanner(net.cfg).plan(scene)
            r = mixed(opt, scene, u, lat) if args.mixed else multistart(opt, scene, [u, lat])
        else:
            r = opt.optimize(scene, net.plan(scene))
        out = {"mode": "controls", "method": "mixed" if args.mixed else args.method, "continuation": args.continuation,
               "lattice_start": args.lattice_start, "mixed": args.mixed, "network_cost": c0,
               "optimized_cost": float(r.cost[0]), "iterations": r.iterations}
    out["seconds"] = time.perf_counter() - t0
    print(json.dumps(out, indent=2))
    return 0


def cmd_curve(args) -> int:
    from sim.plot_training import plot_training
    print(plot_training(args.run, args.out or Path(args.run) / "training_curve.png"))
    return 0


def cmd_scenes(args) -> int:
    """``rnnplan scenes``: training scenes from real networks into one Scene file (see :mod:`sim.scenes`)."""
    from planner.config import PRESETS
    from sim.checks import output_file
    from sim.scenes import GenConfig, generate

    out = Path(args.out)
    output_file(out, overwrite=args.overwrite)
    cfg = PRESETS[args.preset].planner if args.preset in PRESETS else None
    if cfg is None:
        raise UsageError(f"unknown preset {args.preset!r}; known: {', '.join(sorted(PRESETS))}")
    scene, meta = generate(args.net, args.count, args.seed, cfg, gen=GenConfig(turnarounds=args.turnarounds))
    scene.save(out, meta=meta)
    per_net = {Path(n).name: sum(1 for m in meta["scenes"] if m["net"] == i) for i, n in enumerate(meta["networks"])}
    print(json.dumps({"out": str(out), "scenes": scene.batch, "scenes_per_s": round(meta["scenes_per_s"], 1),
                      "per_network": per_net, "skips": {Path(k).name: v for k, v in meta["skips"].items()}}))
    return 0


def cmd_bench(args) -> int:
    from sim.bench import run_bench
    print(json.dumps(run_bench(args), indent=2))
    return 0


def cmd_compile(args) -> int:
    from planner.checkpoint import load_planner
    from planner.runtime.compiled import cache_path, cached, step_path, timed_compile, timed_compile_step

    net = load_planner(args.checkpoint)
    # a network whose gear hypotheses repeat forward ones plans at speed as its twin (PlannerNet.forward_twin)
    twin = net.forward_twin()
    auto = not args.no_autotune
    items = [("default_step", step_path(net), lambda: timed_compile_step(net))]   # the default planner, whole
    items += [("plan", cache_path(net), lambda: timed_compile(net, autotune=auto))]
    if twin is not None:
        items += [("forward_twin", cache_path(twin), lambda: timed_compile(twin, autotune=auto))]
    failed = 0
    for what, path, build in items:
        if cached(path) and not args.force:
            print(json.dumps({"plan": what, "path": str(path), "cached": True}))
            continue
        name = f"the batch-1 {what.replace('_', ' ')} of {args.checkpoint or 'the shipped model'}"
        print(f"compiling {name} (a few minutes) ...", file=sys.stderr, flush=True)
        try:
            res = build()
        except Exception as e:  # no compiler, unsupported op: TorchScript still works
            first = (str(e).strip().splitlines() or [type(e).__name__])[0][:300]
            print(f"error: compiling {name} failed ({type(e).__name__}: {first}); plans keep running on TorchScript",
                  file=sys.stderr)
            failed += 1
            continue
        print(json.dumps({"plan": what, **res, "cached": False}))
    return 1 if failed else 0


def cmd_export(args) -> int:
    """``rnnplan export --onnx PATH``: the network's plan as an ONNX graph, checked with onnxruntime
    against the network before it is written (:func:`planner.runtime.onnx_plan.export`)."""
    from sim.checks import output_file
    from planner.runtime.onnx_plan import require

    out = Path(args.onnx)
    output_file(out, overwrite=args.overwrite, flag="--onnx")  # before the checkpoint and the export
    require()
    import torch
    from planner.checkpoint import load_planner
    from planner.runtime.onnx_plan import export

    torch.set_num_threads(1)
    net = load_planner(args.checkpoint)
    print(f"exporting {args.checkpoint or 'the shipped model'} to ONNX ...", file=sys.stderr, flush=True)
    res = export(net, out)
    print(json.dumps({**res, "checkpoint": args.checkpoint}))
    return 0


def cmd_grow(args) -> int:
    from planner.checkpoint import load_planner, save_planner
    from planner.grow import grown
    from planner.model import REVERSE_STEPS
    from sim.checks import output_file
    out = Path(args.out)
    output_file(out, overwrite=args.overwrite)
    src = load_planner(args.checkpoint)
    changes = {k: v for k in GROWN if (v := getattr(args, f"cfg:planner.model.{k}")) is not None}
    try:
        net = grown(src, **changes)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    save_planner(net, out, {"grown_from": str(args.checkpoint), "changes": changes})
    m = net.cfg.model
    print(json.dumps({"checkpoint": str(out), "hypotheses": m.hypotheses, "reverse_hypotheses": m.reverse_hypotheses,
                      "reverse_steps": REVERSE_STEPS, "forward_twin": net.forward_twin() is not None}))
    return 0


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _add_train(sub) -> None:
    t = sub.add_parser("train", help="train the planner without demonstrations",
                       description="Train the planner without demonstrations. The --SECTION.FIELD options set "
                                   "one field of the run's configuration (planner/config.py); left out, a field "
                                   "keeps the value of --preset. The defaults shown are those of --preset "
                                   "default; where --preset paper differs, its value follows ('; --preset paper: "
                                   "V').")
    t.add_argument("--preset", metavar="NAME", default=None,
                   help=f"named preset: {', '.join(sorted(PRESETS))} (default: default)")
    t.add_argument("--name", metavar="NAME", default="train", help="run folder runs/<name>/")
    t.add_argument("--out", metavar="PATH", default=None, help="run folder (overrides --name)")
    t.add_argument("--resume", action="store_true",
                   help="continue the run in the folder from its last checkpoint, with its config.json; of the "
                        "options, only --train.epochs and --train.threads may differ "
                        "from it (applied and printed), any other that differs is refused")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument("--scenes", action="append", default=[], metavar="FILE",
                   help="Scene file from 'rnnplan scenes' (repeatable): --train.real_fraction of every batch "
                        "is drawn from them, the rest is synthetic")
    add_config_args(t, TrainRunConfig, defaults=PRESETS["default"],
                    others={f"--preset {k}": v for k, v in sorted(PRESETS.items()) if k != "default"})
    t.set_defaults(func=cmd_train)


def _add_openloop(sub) -> None:
    o = sub.add_parser("openloop", help="open-loop figures on fresh synthetic scenes",
                       description="Open-loop figures of a planner on fresh synthetic scenes. The --synthetic.* "
                                   "options set the scenes' distribution; the defaults shown are SyntheticConfig's "
                                   "(planner/config.py), not a training preset's: where train's --preset default "
                                   "differs, its value follows ('; train --preset default: V').")
    o.add_argument("--count", type=positive_int, default=1000, help="synthetic scenes evaluated")
    o.add_argument("--seed", type=int, default=20261213, help="seed of the scenes")
    o.add_argument("--checkpoint", metavar="PATH", default=None, help="planner checkpoint (default: the shipped model)")
    o.add_argument("--planner", choices=OPENLOOP_PLANNERS, default="default",
                   help="the planner under test: default (the network's modes, judged), rnn (the network "
                        "alone), lattice")
    o.add_argument("--ref-iters", type=positive_int, default=400,
                   help="iterations of the reference's projected Newton (from zeros, the network's and the "
                        "lattice's plans; the same for every --planner)")
    o.add_argument("--threads", type=positive_int, default=2, help="torch threads")
    o.add_argument("--out", metavar="PATH", default=None, help="also write openloop.json and plans.png here")
    add_config_args(o, SyntheticConfig, "synthetic.",  # the scenes' distribution (default: SyntheticConfig's)
                    others={"train --preset default": PRESETS["default"].synthetic})
    o.set_defaults(func=cmd_openloop)


def _add_optimize(sub) -> None:
    z = sub.add_parser("optimize", help="per-scene optimisation (controls, or the paper's weight fine-tuning)")
    z.add_argument("--mode", choices=("controls", "finetune"), default="controls",
                   help="controls: optimise the plan's controls; finetune: the paper's per-scene fine-tuning of "
                        "the network's weights")
    z.add_argument("--method", choices=METHODS, default="newton", help="control optimiser (pnewton: projected Newton on the controls)")
    z.add_argument("--iterations", type=positive_int, default=25, help="optimiser iterations")
    z.add_argument("--continuation", action="store_true",
                   help="newton/pnewton: step on a cost whose |x| kinks start wide and narrow to the cost's own "
                        "(planner.optimize.CONTINUATION; fewer iterations to the optimum, README \"Speed\")")
    z.add_argument("--lattice-start", action="store_true",
                   help="controls: also start from the lattice planner's plan (its cheapest candidate without a "
                        "collision or off-road step; both starts advance each iteration, the cheaper result is kept)")
    z.add_argument("--mixed", action="store_true",
                   help="controls: three starts (planner.optimize.MIXED): the network's and the lattice's plans under "
                        "Newton, the network's also under projected Newton")
    z.add_argument("--checkpoint", metavar="PATH", default=None, help="planner checkpoint (default: the shipped model)")
    z.add_argument("--scene", metavar="PATH", default=None, help="scene file (default: one synthetic scene from --seed)")
    z.add_argument("--index", type=int, default=0, help="scene index in --scene")
    z.add_argument("--seed", type=int, default=0, help="seed of the synthetic scene (without --scene)")
    z.set_defaults(func=cmd_optimize)


def _add_tools(sub) -> None:
    """curve, scenes, bench."""
    c = sub.add_parser("curve", help="plot a training run's curve from its metrics.csv")
    c.add_argument("run", help="training run folder")
    c.add_argument("--out", metavar="PATH", default=None, help="image path (default: RUN/training_curve.png)")
    c.set_defaults(func=cmd_curve)

    g = sub.add_parser("scenes", help="sample training scenes from real road geometry (.net.xml)",
                       description="Sample Scenes from SUMO networks with the closed loop's own geometry and "
                                   "observation code; writes one Scene file with per-scene meta.")
    g.add_argument("--net", action="append", required=True, metavar="PATH", help="a .net.xml (repeatable)")
    g.add_argument("--count", type=int, required=True, help="scenes in all, spread evenly over the networks")
    g.add_argument("--seed", type=int, default=0, help="seed of the routes and scene positions")
    g.add_argument("--out", metavar="PATH", required=True, help="Scene file to write")
    g.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    g.add_argument("--preset", metavar="NAME", default="default", help="planner preset whose scene size (n, spacing, k) to use")
    g.add_argument("--turnarounds", action="store_true", help="routes may take U-turn connections")
    g.set_defaults(func=cmd_scenes)

    b = sub.add_parser("bench", help="print speed figures as one JSON object")
    b.add_argument("--quick", action="store_true", help="fewer repetitions (for tests)")
    b.add_argument("--checkpoint", metavar="PATH", default=None, help="planner checkpoint (default: the shipped model)")
    b.set_defaults(func=cmd_bench)


def _add_model_tools(sub) -> None:
    """compile, export, grow: what is done to a checkpoint."""
    k = sub.add_parser("compile", help="compile a network's batch-1 plan ahead of time (AOTInductor, cached)",
                       description="Compile the batch-1 plan into a shared library cached under $RNNPLAN_CACHE "
                                   "(default ~/.cache/rnnplan); episodes, evaluations and bench then use it "
                                   "for this exact network instead of TorchScript.")
    k.add_argument("--checkpoint", metavar="PATH", default=None, help="planner checkpoint (default: the shipped model)")
    k.add_argument("--force", action="store_true", help="recompile even if cached")
    k.add_argument("--no-autotune", action="store_true", help="skip the GEMM autotuning (faster compile, slower plan)")
    k.set_defaults(func=cmd_compile)

    x = sub.add_parser("export", help="write the network's plan as an ONNX graph (checked with onnxruntime)",
                       description="Write the network's plan (the Scene's tensors state, centerline, left, right, "
                                   "objects, object_mask -> controls (B, T, 2), any batch size) as an ONNX graph; "
                                   "it is written only once onnxruntime plans 16 seeded synthetic scenes as the "
                                   "network does (max abs difference <= 1e-4, printed). Needs "
                                   "pip install 'rnnplan[onnx]'.")
    x.add_argument("--onnx", required=True, metavar="PATH", help="the .onnx file to write (its folder must exist)")
    x.add_argument("--checkpoint", default=None, help="planner checkpoint (default: the shipped model)")
    x.add_argument("--overwrite", action="store_true", help="replace PATH if it exists")
    x.set_defaults(func=cmd_export)

    w = sub.add_parser("grow", help="add hypotheses or the reverse gear to a checkpoint without training",
                       description="Write CHECKPOINT grown to more hypotheses and/or the reverse gear "
                                   "(README \"The planner\"): the weights are copied, the added hypotheses' "
                                   "offsets are zero, so every hypothesis plans the checkpoint's plan and a "
                                   "reverse one is its copy in reverse gear. Model options left out keep the "
                                   "checkpoint's values.")
    w.add_argument("--checkpoint", metavar="PATH", required=True, help="the planner checkpoint to grow")
    w.add_argument("--out", metavar="PATH", required=True, help="the grown checkpoint's path")
    w.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    add_config_args(w, ModelConfig, "planner.model.", only=GROWN, unset="the checkpoint's")
    w.set_defaults(func=cmd_grow)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rnnplan", description="RNN motion planner in closed loop with SUMO")
    sub = p.add_subparsers(dest="command", required=True)

    for add in (_add_train, _add_openloop, _add_optimize, _add_tools, _add_model_tools):
        add(sub)
    from sim import cli_episode, report, wheel_nets  # episode / evaluate / report / wheel-nets (import no SUMO until a run starts)
    cli_episode.register(sub)
    report.register(sub)
    wheel_nets.register(sub)
    from sim import net_info, study  # net-info, study
    net_info.register(sub)
    study.register(sub)
    for command in sub.choices.values():  # one help layout for every command (the modules' ones too)
        command.formatter_class = HelpFormatter
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except _known_errors() as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
