"""``rnnplan episode`` and ``rnnplan evaluate``: closed-loop runs from the command line.

:func:`register` adds both subcommands to the CLI's subparsers
(``sim/cli.py``); each sets ``func(args) -> exit code``. Bad input raises
:class:`sim.errors.SimError` (the CLI prints ``error: <message>``, exit 2);
outputs are written into a temporary folder that replaces the run folder only
when everything succeeded. An existing run folder is refused or replaced by
the policy of :func:`sim.checks.output_dir`, checked before any work starts.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from sim.checks import EPISODE, number, output_dir
from sim.errors import SimError
from sim.evaluate import SUITES
from sim.planners import ABLATIONS, DEFAULT_PLANNER, PLANNERS, RUNTIMES, check_runtime, make_planner
from sim.metrics import moving_traffic
from sim.scenario import TRAFFIC_MODES

DEFAULT_RUNS = Path("runs")
DEFAULT_WORKERS = max(1, min(8, os.cpu_count() or 1))


def workers_arg(s: str) -> int:
    try:
        n = int(s)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {s!r}")
    return n


def run_one(scenario: Any, planner: Any, out: Path, *, gui: bool = False, seed: int = 0,
            planner_name: str = "rnn", checkpoint: str | None = None, plot: bool = True,
            drop_uninsertable: bool = False, progress: bool = False) -> dict:
    """Run one scenario (a name, a path or a Scenario) into run folder ``out`` (atomically); returns its metrics.
    ``progress``: a bar of the simulated steps (rate, ETA) on stderr while it runs."""
    import torch

    from sim.loop import run_episode
    from sim.record import atomic_dir, save_episode
    from sim.scenario import Scenario, load_scenario

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    torch.manual_seed(seed)
    bar = None
    if progress:
        from tqdm import tqdm

        # disable=None: a terminal only, so piped and captured output (tests, logs) stays one line per message
        bar = tqdm(total=int(round(sc.time_limit / sc.step_length)), unit="step", desc=sc.name, leave=False,
                   disable=None)

    def on_step(done: int, limit: int) -> None:
        bar.total = limit
        bar.update(done - bar.n)

    try:
        with atomic_dir(out) as tmp:
            rec = run_episode(sc, planner, gui=gui, seed=seed, fcd_file=tmp / "fcd.xml",
                              drop_uninsertable=drop_uninsertable, on_step=on_step if bar is not None else None)
            return save_episode(rec, tmp, extra_config={"planner": planner_name, "checkpoint": checkpoint},
                                plot=plot)
    finally:
        if bar is not None:
            bar.close()


def _check_traffic(args) -> None:
    """Moving traffic (``--traffic`` other than frozen) only where random episodes come from ``--net``."""
    if moving_traffic(args.traffic) and not args.net:
        raise SimError(f"--traffic {args.traffic}: random episodes only (--net); scenario files keep frozen objects")


def random_config(args: argparse.Namespace):
    """The :class:`sim.random_episode.RandomEpisodeConfig` of the command-line options."""
    from sim.random_episode import RandomEpisodeConfig

    return RandomEpisodeConfig(time_limit=number(args.time_limit, "--time-limit", above=0, unit="s"),
                               vd_cap=number(args.vd_cap, "--vd-cap", above=0, unit="m/s"),
                               warmup=number(args.warmup, "--warmup", at_least=0, unit="s"),
                               turnarounds=args.turnarounds, traffic=args.traffic)


def cmd_episode(args: argparse.Namespace) -> int:
    import torch

    from sim.scenario import load_scenario

    torch.set_num_threads(1)  # one thread is fastest for a batch-1 plan
    if (args.scenario is None) == (args.net is None):
        raise SimError("give exactly one of --scenario NAME and --net PATH")
    rc = random_config(args)  # range checks before any work
    check_runtime(args.planner, args.runtime)  # --runtime onnx: planner rnn, onnxruntime installed
    _check_traffic(args)
    if args.net is not None:
        from sim.random_episode import episode_name

        name = episode_name(args.net, args.seed) + ("" if args.traffic == "frozen" else f"-{args.traffic}")
    else:
        load_scenario(args.scenario)  # bad scenarios fail before the (slower) planner load
        name = Path(args.scenario).stem
    out = Path(args.out) if args.out else DEFAULT_RUNS / f"{name}-{args.planner}"
    output_dir(out, EPISODE, overwrite=args.overwrite)  # before any work: a refused --out costs nothing
    planner = make_planner(args.planner, args.checkpoint, args.runtime)
    if args.net is not None:
        from sim.random_episode import random_scenario

        scenario = random_scenario(args.net, args.seed, planner.cfg, rc)
    else:
        scenario = args.scenario
    m = run_one(scenario, planner, out, gui=args.gui, seed=args.seed, planner_name=args.planner, progress=True,
                checkpoint=args.checkpoint, drop_uninsertable=args.net is not None)
    plan = "no plans" if m.get("plan_ms_p50") is None else f"plan p50 {m['plan_ms_p50']:.2f} ms"
    print(f"{m['scenario']}: {'PASS' if m['passed'] else 'FAIL'} ({m['reason']}, {m['steps']} steps, {plan}) -> {out}")
    return 0


def loadable_checkpoint(path: str, flag: str) -> str:
    """``path`` once it loads as a planner checkpoint: a bad one would otherwise become every episode's
    setup error in a batch that exits 0."""
    from planner.checkpoint import CheckpointError, load_planner

    try:
        load_planner(path)
    except CheckpointError as e:
        raise SimError(f"{flag}: {e}") from None
    return path


def _names(items: list[str], flag: str) -> list[str]:
    """The names of a repeatable comma-separated option; an empty one (``rnn,``) is a typo, refused."""
    for item in items:
        if not all(p.strip() for p in item.split(",")):
            raise SimError(f"{flag} {item!r}: an empty name (a stray comma?)")
    return [p.strip() for item in items for p in item.split(",")]


def cmd_evaluate(args: argparse.Namespace) -> int:
    from sim.evaluate import BatchOptions, evaluate, random_specs, scenario_specs, suite_specs
    from sim.planners import ABLATIONS, parse_name

    random_config(args)  # range checks
    _check_traffic(args)
    planners = _names(args.planners, "--planners") or [DEFAULT_PLANNER]
    for abl in _names(args.ablations, "--ablations"):
        if abl not in ABLATIONS:
            raise SimError(f"unknown ablation {abl!r}; known: {', '.join(ABLATIONS)}")
        # an ablation changes the cost a planner plans with: not SUMO's driver
        planners += [f"{p}[{abl}]" for p in list(planners) if parse_name(p.partition("@")[0])[0] != "sumo"
                     and "[" not in p]
    variants = {}
    for v in args.variant:
        label, sep, path = v.partition("=")
        if not sep or not label or not path:
            raise SimError(f"--variant {v!r}: expected LABEL=CHECKPOINT")
        variants[label] = loadable_checkpoint(path, f"--variant {label}")
        if f"rnn@{label}" not in planners:
            planners.append(f"rnn@{label}")
    if args.checkpoint is not None:
        loadable_checkpoint(args.checkpoint, "--checkpoint")
    if args.runtime != "torch":
        nets = sorted({variants.get(p.partition("@")[2], args.checkpoint) or "" for p in planners
                       if parse_name(p.partition("@")[0])[0] == "rnn"})
        if not nets:
            raise SimError(f"--runtime {args.runtime} plans through the network alone: it applies to planner rnn, "
                           f"and --planners has none")
        check_runtime("rnn", args.runtime)
        from planner.checkpoint import load_planner
        from planner.runtime.onnx_plan import onnx_plan

        for ckpt in nets:  # exported into the cache here, once, not by every worker at once
            onnx_plan(load_planner(ckpt or None))
    specs = []
    if args.suite or not (args.net or args.scenarios):
        specs += suite_specs(args.suite or "paper", args.seed)
    if args.scenarios:
        specs += scenario_specs(args.scenarios, args.seed)
    if args.net:
        specs += random_specs(args.net, args.episodes, args.seed)
    options = BatchOptions(checkpoint=args.checkpoint, variants=variants, time_limit=args.time_limit,
                           vd_cap=args.vd_cap, warmup=args.warmup, turnarounds=args.turnarounds,
                           runtime=args.runtime, traffic=args.traffic)
    out = Path(args.out) if args.out else DEFAULT_RUNS / "evaluate"
    s = evaluate(specs, planners, out, options, workers=args.workers, resume=args.resume,
                 overwrite=args.overwrite, executor=args.executor, address=args.address)
    for name, r in s["planners"].items():
        rate = r.get("success_rate")
        score = r.get("score")
        print(f"{name:24s} {r.get('successes', 0)}/{r['episodes']} success"
              f" ({'-' if rate is None else f'{100 * rate:.0f}%'}), score {'-' if score is None else f'{score:.1f}'}")
    for group, per in s.get("groups", {}).items():
        for name, r in per.items():
            rate = r.get("success_rate")
            print(f"  {group:20s} {name:24s} {'-' if rate is None else f'{100 * rate:.0f}%'} of {r['episodes']}")
    if args.resume or s.get("repaired"):
        print(f"repaired {s.get('repaired', 0)} episodes (records that did not load, setup errors: run again)")
    print(f"-> {out / 'summary.json'}, {out / 'report.html'}")
    return 0


def register(subparsers) -> None:
    """Add the ``episode`` and ``evaluate`` subcommands."""
    p = subparsers.add_parser("episode", help="run one closed-loop scenario in SUMO",
                              description="Run one scenario in closed loop: writes metrics.json, trajectory.csv, "
                                          "config.json, fcd.xml and plot.png into the run folder.")
    p.add_argument("--scenario", metavar="NAME|PATH", default=None, help="shipped scenario name (sim/scenarios/*.json) or a .json path")
    p.add_argument("--net", default=None, metavar="PATH",
                   help="instead of --scenario: a random episode on this .net.xml (start, route, traffic from --seed)")
    _random_args(p)
    p.add_argument("--planner", choices=PLANNERS, default=DEFAULT_PLANNER,
                   help="default: the network plans every explicit mode, exact checks choose; rnn: the network alone; "
                        "rnn+opt / optimizer: L-BFGS on its controls; lattice: sampling "
                         f"baseline; sumo: SUMO's own driver (default: {DEFAULT_PLANNER})")
    p.add_argument("--checkpoint", metavar="PATH", default=None, help="planner checkpoint (default: the shipped model)")
    p.add_argument("--runtime", choices=RUNTIMES, default="torch",
                   help="what --planner rnn plans through: torch (the library of `rnnplan compile` where cached, "
                        "else TorchScript) or onnx (the network's ONNX graph through onnxruntime, exported into "
                        "$RNNPLAN_CACHE on first use; pip install 'rnnplan[onnx]'); recorded as plan_runtime "
                        "in config.json (default: torch)")
    p.add_argument("--out", metavar="PATH", default=None, help="run folder (default: runs/<scenario>-<planner>); an existing "
                   "non-empty one is refused unless --overwrite")
    p.add_argument("--overwrite", action="store_true",
                   help="replace --out if it holds an earlier episode record (and nothing else)")
    p.add_argument("--gui", action="store_true", help="watch in sumo-gui (via traci; slower)")
    p.add_argument("--seed", type=int, default=0, help="SUMO and torch seed")
    p.set_defaults(func=cmd_episode)

    e = subparsers.add_parser("evaluate", help="run episodes x planners in parallel; write the report",
                              description="Run the paper suite, scenario files and/or random episodes on networks for every "
                                          "planner: DIR/episodes/<planner>/<group>/<episode>/, DIR/summary.json, "
                                          "DIR/episodes.csv, DIR/report.md, DIR/report.html.")
    e.add_argument("--suite", default=None, choices=SUITES,
                   help="scenario suite (default: paper, unless --net or --scenarios is given)")
    e.add_argument("--scenarios", action="extend", nargs="+", default=[], metavar="PATH",
                   help="scenario files (.json, sim/scenarios/README.md), or folders of them (their *.json): "
                        "one episode each, group 'scenarios' (repeatable)")
    e.add_argument("--net", action="append", default=[], metavar="PATH",
                   help="random episodes on this .net.xml (repeatable)")
    e.add_argument("--episodes", type=int, default=50, help="random episodes per network (with --net)")
    e.add_argument("--planners", action="append", default=[], metavar="NAME[,NAME]",
                   help=f"planners on the same episodes: {', '.join(PLANNERS)} (default: {DEFAULT_PLANNER})")
    e.add_argument("--ablations", action="append", default=[], metavar="NAME[,NAME]",
                   help="also run every planner (but sumo) with this change to its cost or observation: "
                        f"{', '.join(ABLATIONS)}")
    e.add_argument("--variant", action="append", default=[], metavar="LABEL=CHECKPOINT",
                   help="also run the rnn planner with this checkpoint, as planner rnn@LABEL (repeatable)")
    e.add_argument("--checkpoint", metavar="PATH", default=None, help="planner checkpoint (default: the shipped model)")
    e.add_argument("--runtime", choices=RUNTIMES, default="torch",
                   help="what the rnn planners (rnn, rnn@LABEL) plan through: torch or onnx (as for episode; "
                        "the other planners keep torch; default: torch)")
    e.add_argument("--workers", type=workers_arg, default=DEFAULT_WORKERS,
                   help=f"parallel SUMO processes, one episode each (local executor; default: the core count, "
                        f"at most 8, here {DEFAULT_WORKERS})")
    e.add_argument("--executor", default="local", choices=("local", "ray"),
                   help="local processes, or Ray tasks (pip install 'rnnplan[ray]')")
    e.add_argument("--address", metavar="HOST:PORT", default=None, help="Ray cluster address (default: start a local Ray)")
    e.add_argument("--out", metavar="PATH", default=None, help="output folder (default: runs/evaluate)")
    e.add_argument("--resume", action="store_true", help="continue the batch in --out where it stopped; it may add --planners "
                        "(their episodes run, the others' are kept)")
    e.add_argument("--overwrite", action="store_true", help="delete --out's earlier results first (only an earlier "
                   "evaluate output: a folder holding other files is refused)")
    e.add_argument("--seed", type=int, default=0, help="suite seed; random episode i uses seed*1000+i")
    _random_args(e)
    e.set_defaults(func=cmd_evaluate)


def _random_args(p) -> None:
    p.add_argument("--time-limit", type=float, default=30.0, help="random episodes: simulated time [s]")
    p.add_argument("--vd-cap", type=float, default=15.0, help="random episodes: desired speed = min(lane limit, this) [m/s]")
    p.add_argument("--warmup", type=float, default=60.0, help="random episodes: traffic warm-up before freezing [s]")
    p.add_argument("--turnarounds", action="store_true",
                   help="random episodes: the ego's route may take U-turn connections "
                        "(off: SUMO's need full lock and the whole road)")
    p.add_argument("--traffic", choices=TRAFFIC_MODES, default="frozen",
                   help="random episodes: the warm-up's cars frozen where they stand (the paper's static "
                        "obstacles), or moving: SUMO's drivers (IDM, LC2013) drive on, the ego among them; the "
                        "planner sees them standing where they are at each step; or extrapolated: moving, and the "
                        "planner also sees each car where constant velocity takes it every 1 s over its "
                        "horizon (default frozen)")
