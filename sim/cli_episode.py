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


def run_one(scenario: str, planner: Any, out: Path, *, gui: bool = False, seed: int = 0,
            planner_name: str = "rnn", checkpoint: str | None = None) -> dict:
    """Run one scenario into run folder ``out`` (atomically); returns its metrics."""
    import torch

    from sim.loop import run_episode
    from sim.record import atomic_dir, save_episode
    from sim.scenario import load_scenario

    sc = load_scenario(scenario)
    torch.manual_seed(seed)
    with atomic_dir(out) as tmp:
        rec = run_episode(sc, planner, gui=gui, seed=seed, fcd_file=tmp / "fcd.xml")
        return save_episode(rec, tmp, extra_config={"planner": planner_name, "checkpoint": checkpoint})


def cmd_episode(args: argparse.Namespace) -> int:
    import torch

    from sim.scenario import load_scenario

    torch.set_num_threads(1)  # one thread is fastest for a batch-1 plan
    load_scenario(args.scenario)  # bad scenarios fail before the (slower) planner load
    planner = make_planner(args.planner, args.checkpoint)
    name = Path(args.scenario).stem
    out = Path(args.out) if args.out else DEFAULT_RUNS / f"{name}-{args.planner}"
    m = run_one(args.scenario, planner, out, gui=args.gui, seed=args.seed, planner_name=args.planner,
                checkpoint=args.checkpoint)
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


def cmd_evaluate(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(1)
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
    p.add_argument("--scenario", required=True, help="shipped scenario name (sim/scenarios/*.json) or a .json path")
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
    e.set_defaults(func=cmd_evaluate)
