"""``rnnplan episode`` and ``rnnplan evaluate``: closed-loop runs from the command line.

:func:`register` adds both subcommands to the CLI's subparsers
(``sim/cli.py``); each sets ``func(args) -> exit code``. Bad input raises
:class:`sim.errors.SimError` (the CLI prints ``error: <message>``, exit 2);
outputs are written into a temporary folder that replaces the run folder only
when everything succeeded.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from sim.errors import SimError

DEFAULT_RUNS = Path("runs")
SUITES = ("paper",)


class OptimizerPlanner:
    """The ``optimizer`` planner: Newton on the control sequence, warm-started from the network's plan."""

    def __init__(self, net: Any | None, cfg):
        from planner.optimize import ControlOptimizer

        self.net = net
        self.cfg = cfg
        self.opt = ControlOptimizer(cfg)

    def plan(self, scene):
        init = self.net.plan(scene) if self.net is not None else None
        return self.opt.plan(scene, init=init)


class NetPlanner:
    """The ``rnn`` planner: the network's fastest ``plan`` (TorchScript-frozen where available)."""

    def __init__(self, net: Any):
        self.net = net
        self.cfg = net.cfg
        self._plan = net.compiled() if hasattr(net, "compiled") else net.plan

    def plan(self, scene):
        return self._plan(scene)


def make_planner(kind: str, checkpoint: str | None = None) -> Any:
    """``rnn``: the network from ``checkpoint`` (None: the shipped model); ``optimizer``: see :class:`OptimizerPlanner`."""
    from planner.checkpoint import CheckpointError, load_planner

    try:
        net = load_planner(checkpoint)
    except CheckpointError as e:
        raise SimError(str(e)) from None
    if kind == "rnn":
        return NetPlanner(net)
    if kind == "optimizer":
        return OptimizerPlanner(net, net.cfg)
    raise SimError(f"unknown planner {kind!r}; expected rnn or optimizer")


def run_one(scenario: Any, planner: Any, out: Path, *, gui: bool = False, seed: int = 0,
            planner_name: str = "rnn", checkpoint: str | None = None, plot: bool = True,
            drop_uninsertable: bool = False) -> dict:
    """Run one scenario (a name, a path or a Scenario) into run folder ``out`` (atomically); returns its metrics."""
    import torch

    from sim.loop import run_episode
    from sim.record import atomic_dir, save_episode
    from sim.scenario import Scenario, load_scenario

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    torch.manual_seed(seed)
    with atomic_dir(out) as tmp:
        rec = run_episode(sc, planner, gui=gui, seed=seed, fcd_file=tmp / "fcd.xml",
                          drop_uninsertable=drop_uninsertable)
        return save_episode(rec, tmp, extra_config={"planner": planner_name, "checkpoint": checkpoint}, plot=plot)


def random_config(args: argparse.Namespace):
    """The :class:`sim.random_episode.RandomEpisodeConfig` of the command-line options."""
    from sim.random_episode import RandomEpisodeConfig

    if args.time_limit <= 0 or args.vd_cap <= 0 or args.warmup < 0:
        raise SimError("--time-limit and --vd-cap must be > 0, --warmup >= 0")
    return RandomEpisodeConfig(time_limit=args.time_limit, vd_cap=args.vd_cap, warmup=args.warmup)


def cmd_episode(args: argparse.Namespace) -> int:
    import torch

    from sim.scenario import load_scenario

    torch.set_num_threads(1)  # one thread is fastest for a batch-1 plan
    if (args.scenario is None) == (args.net is None):
        raise SimError("give exactly one of --scenario NAME and --net PATH")
    if args.net is not None:
        from sim.random_episode import random_scenario

        planner = make_planner(args.planner, args.checkpoint)
        scenario = random_scenario(args.net, args.seed, planner.cfg, random_config(args))
        name = scenario.name
    else:
        load_scenario(args.scenario)  # bad scenarios fail before the (slower) planner load
        planner = make_planner(args.planner, args.checkpoint)
        scenario, name = args.scenario, Path(args.scenario).stem
    out = Path(args.out) if args.out else DEFAULT_RUNS / f"{name}-{args.planner}"
    m = run_one(scenario, planner, out, gui=args.gui, seed=args.seed, planner_name=args.planner,
                checkpoint=args.checkpoint, drop_uninsertable=args.net is not None)
    print(f"{m['scenario']}: {'PASS' if m['passed'] else 'FAIL'} ({m['reason']}, {m['steps']} steps, "
          f"plan p50 {m['plan_ms_p50'] or float('nan'):.2f} ms) -> {out}")
    return 0


def evaluate_suite(suite: str, planner: Any, out: Path, *, seed: int = 0, planner_name: str = "rnn",
                   checkpoint: str | None = None) -> dict:
    """Run every scenario of ``suite`` into ``out/<name>/``; writes summary.json and paper_suite.png."""
    import torch

    from sim.plot import plot_suite
    from sim.record import atomic_dir, load_record, save_episode, write_json
    from sim.loop import run_episode
    from sim.scenario import PAPER_SUITE, load_scenario

    if suite not in SUITES:
        raise SimError(f"unknown suite {suite!r}; known: {', '.join(SUITES)}")
    names = PAPER_SUITE
    scenarios = [load_scenario(n) for n in names]  # validate all before running any
    summary: dict = {"suite": suite, "planner": planner_name, "checkpoint": checkpoint, "seed": seed,
                     "scenarios": {}}
    with atomic_dir(out) as tmp:
        panels = []
        for sc in scenarios:
            d = tmp / sc.name
            d.mkdir()
            torch.manual_seed(seed)
            rec = run_episode(sc, planner, seed=seed, fcd_file=d / "fcd.xml")
            m = save_episode(rec, d, extra_config={"planner": planner_name, "checkpoint": checkpoint})
            summary["scenarios"][sc.name] = {k: m[k] for k in (
                "passed", "collision", "offroad", "reason", "steps", "plan_ms_p50", "cte_mean", "min_clearance",
                "final_speed", "reversed")}
            rows, meta, plans = load_record(d)
            panels.append((rows, meta, plans, m))
        summary["passed"] = sum(v["passed"] for v in summary["scenarios"].values())
        summary["total"] = len(names)
        summary["figure"] = "paper_suite.png"
        write_json(tmp / "summary.json", summary)
        plot_suite(panels, tmp / "paper_suite.png")
    return summary


def evaluate_random(nets: list[str], episodes: int, seed: int, planners: list[str], out: Path, rc, *,
                    checkpoint: str | None = None, log=print) -> dict:
    """``episodes`` random episodes per network per planner into ``out/<planner>/<net>/<i>/``.

    Episode ``i`` on a network uses seed ``seed * 1000 + i`` (the same start,
    route and traffic for every planner). Writes ``out/summary.json``:
    ``planners.<name>.success_rate`` overall, ``per_network`` rates, end
    reasons, and the failed episodes' folders. An episode whose setup fails
    (SUMO cannot insert a vehicle) counts as ``setup_error``, not as a
    planner failure, and is left out of the rates.
    """
    from collections import Counter

    from sim.random_episode import random_scenario
    from sim.record import atomic_dir, write_json
    from sim.scenes import check_network_path

    if episodes <= 0:
        raise SimError(f"--episodes must be > 0, got {episodes}")
    for n in nets:
        check_network_path(n)  # every network is valid before anything runs
    made = {p: make_planner(p, checkpoint) for p in planners}
    stems = [Path(n).name.split(".")[0] for n in nets]
    if len(set(stems)) < len(stems):
        stems = [f"{i}-{s}" for i, s in enumerate(stems)]
    summary: dict = {"networks": dict(zip(stems, nets)), "episodes_per_network": episodes, "seed": seed,
                     "time_limit": rc.time_limit, "vd_cap": rc.vd_cap, "warmup": rc.warmup, "planners": {}}
    with atomic_dir(out) as tmp:
        for pname, planner in made.items():
            per: dict = {}
            for net, stem in zip(nets, stems):
                reasons, failed, ok, ran, setup = Counter(), [], 0, 0, 0
                for i in range(episodes):
                    ep_seed = seed * 1000 + i
                    d = tmp / pname / stem / f"{i:03d}"
                    d.parent.mkdir(parents=True, exist_ok=True)
                    try:
                        sc = random_scenario(net, ep_seed, planner.cfg, rc)
                        m = run_one(sc, planner, d, seed=ep_seed, planner_name=pname, checkpoint=checkpoint,
                                    plot=False, drop_uninsertable=True)
                    except SimError as e:
                        setup += 1
                        reasons["setup_error"] += 1
                        failed.append({"episode": i, "reason": f"setup_error: {e}"})
                        continue
                    except Exception as e:  # a bug must not cost the other episodes: counted as a failure
                        ran += 1
                        reasons["crash"] += 1
                        failed.append({"episode": i, "reason": f"crash: {type(e).__name__}: {e}"})
                        continue
                    ran += 1
                    ok += int(m["passed"])
                    reasons[m["reason"]] += 1
                    if not m["passed"]:
                        failed.append({"episode": i, "dir": str(Path(pname) / stem / f"{i:03d}"),
                                       "reason": m["reason"]})
                per[stem] = {"success_rate": ok / ran if ran else None, "episodes": ran, "successes": ok,
                             "setup_errors": setup, "reasons": dict(reasons), "failures": failed}
                log(f"{pname:9s} {stem:20s} {ok}/{ran} = {100 * ok / max(ran, 1):.0f}% "
                    f"({', '.join(f'{k} {v}' for k, v in sorted(reasons.items()))})")
            total_ok = sum(v["successes"] for v in per.values())
            total = sum(v["episodes"] for v in per.values())
            summary["planners"][pname] = {"success_rate": total_ok / total if total else None, "episodes": total,
                                          "successes": total_ok, "per_network": per}
            log(f"{pname:9s} {'all':20s} {total_ok}/{total} = {100 * total_ok / max(total, 1):.0f}%")
        write_json(tmp / "summary.json", summary)
    return summary


def cmd_evaluate(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(1)
    if args.net:
        planners = [p for item in args.planners for p in item.split(",") if p] or [args.planner]
        for p in planners:
            if p not in ("rnn", "optimizer"):
                raise SimError(f"unknown planner {p!r}; expected rnn or optimizer")
        out = Path(args.out) if args.out else DEFAULT_RUNS / "random-eval"
        evaluate_random(args.net, args.episodes, args.seed, planners, out, random_config(args),
                        checkpoint=args.checkpoint)
        print(f"-> {out / 'summary.json'}")
        return 0
    if args.suite not in SUITES:
        raise SimError(f"unknown suite {args.suite!r}; known: {', '.join(SUITES)}")
    planner = make_planner(args.planner, args.checkpoint)
    out = Path(args.out) if args.out else DEFAULT_RUNS / f"suite-{args.suite}-{args.planner}"
    s = evaluate_suite(args.suite, planner, out, seed=args.seed, planner_name=args.planner,
                       checkpoint=args.checkpoint)
    for name, r in s["scenarios"].items():
        print(f"{'PASS' if r['passed'] else 'FAIL'}  {name:30s} {r['reason']}")
    print(f"{s['passed']}/{s['total']} passed -> {out}")
    return 0


def register(subparsers) -> None:
    """Add the ``episode`` and ``evaluate`` subcommands."""
    p = subparsers.add_parser("episode", help="run one closed-loop scenario in SUMO",
                              description="Run one scenario in closed loop: writes metrics.json, trajectory.csv, "
                                          "config.json, fcd.xml and plot.png into the run folder.")
    p.add_argument("--scenario", default=None, help="shipped scenario name (sim/scenarios/*.json) or a .json path")
    p.add_argument("--net", default=None, metavar="PATH",
                   help="instead of --scenario: a random episode on this .net.xml (start, route, traffic from --seed)")
    _random_args(p)
    p.add_argument("--planner", choices=("rnn", "optimizer"), default="rnn",
                   help="rnn: the network; optimizer: Newton on the controls, warm-started by the network")
    p.add_argument("--checkpoint", default=None, help="planner checkpoint (default: the shipped model)")
    p.add_argument("--out", default=None, help="run folder (default: runs/<scenario>-<planner>)")
    p.add_argument("--gui", action="store_true", help="watch in sumo-gui (via traci; slower)")
    p.add_argument("--seed", type=int, default=0, help="SUMO and torch seed")
    p.set_defaults(func=cmd_episode)

    e = subparsers.add_parser("evaluate", help="run a scenario suite and write a summary and figure",
                              description="Run every scenario of a suite: DIR/<scenario>/..., DIR/summary.json, "
                                          "DIR/paper_suite.png.")
    e.add_argument("--suite", default="paper", choices=SUITES, help="scenario suite")
    e.add_argument("--planner", choices=("rnn", "optimizer"), default="rnn", help="planner (see episode)")
    e.add_argument("--checkpoint", default=None, help="planner checkpoint (default: the shipped model)")
    e.add_argument("--out", default=None, help="output folder (default: runs/suite-<suite>-<planner>)")
    e.add_argument("--seed", type=int, default=0, help="SUMO and torch seed")
    e.add_argument("--net", action="append", default=[], metavar="PATH",
                   help="instead of --suite: random episodes on these networks (repeatable)")
    e.add_argument("--episodes", type=int, default=50, help="random episodes per network (with --net)")
    e.add_argument("--planners", action="append", default=[], metavar="NAME[,NAME]",
                   help="planners compared on the same random episodes (with --net; default: --planner)")
    _random_args(e)
    e.set_defaults(func=cmd_evaluate)


def _random_args(p) -> None:
    p.add_argument("--time-limit", type=float, default=30.0, help="random episodes: simulated seconds")
    p.add_argument("--vd-cap", type=float, default=15.0, help="random episodes: desired speed = min(lane limit, this)")
    p.add_argument("--warmup", type=float, default=60.0, help="random episodes: traffic warm-up before freezing [s]")
