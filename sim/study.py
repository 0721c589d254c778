"""``rnnplan study``: the paper's claims as experiments, the static assumption measured, one report.

Every experiment runs from the shipped model and writes into one folder::

    DIR/study_config.json     the size and seed it ran with (a rerun continues it; another size is refused)
    DIR/study.md, study.html  one section per question: numbers, intervals, figures, the command
    DIR/study.json            every number of the document, and the time each part took
    DIR/figures/              the document's figures (embedded in study.html)
    DIR/batches/<name>/       the closed-loop batches, each an ``rnnplan evaluate`` output (resumable)
    DIR/scenarios/            the sweep's scenario files (the paper's, one value changed)
    DIR/sections/             per-scene results of the optimiser experiment (resumable)

The closed-loop parts are :func:`sim.evaluate.evaluate` batches, so a killed
study run again with the same command continues where it stopped, and its
files come out the same: the document holds no timings (``study.json`` does).

Sections: (1) the paper's eight scenarios, every planner on one figure each;
(2) the model as a per-scene optimiser (the paper's weight fine-tuning, the
control optimiser) against the amortised plan; (3) emergent behaviours
(reverse-then-forward over the start heading, red-light stop over the
approach speed, the pass-and-return profile); (4) ablations paired on the same
random episodes; (5) the static assumption: frozen against moving traffic, seen static and extrapolated;
(6) success and score by geometry; (7) the amortisation gap.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from sim.checks import Output, output_dir
from sim.errors import SimError
from sim.evaluate import BatchOptions, EpisodeSpec, evaluate, random_specs, scenario_specs, suite_specs
from sim.report import load_episodes, read_batch, render_html, render_md
from sim.scenario import PAPER_SUITE, SUMO_HOME_PREFIXES
from sim import study_sections as sec
from sim.study_sections import write_text

STUDY = Output("a study output",
               frozenset({"study_config.json", "study.md", "study.html", "study.json", "figures", "batches",
                          "scenarios", "sections"}),
               frozenset({"study_config.json"}))
G = SUMO_HOME_PREFIXES[0] + "tools/"
# the development networks of issue 40's held-out runs (README "Closed loop on real networks")
DEV_NETS = (G + "game/highway/highway.net.xml", G + "game/fokr_bs_demo/fokr_bs.net.xml.gz",
            G + "sumolib/scenario/scenarios/RiLSA1/rilsa1.net.xml", "spreewaldring")


@dataclass(frozen=True)
class StudySize:
    """How much of each experiment runs. ``nets``: random-episode networks (scenario-file ``network``
    names: a path, ``$SUMO_HOME/...``, or a name under ``networks/``); ``episodes`` per network;
    ``scenes``: synthetic scenes of the optimiser experiment beside the ``optimiser_scenarios``' starts;
    ``finetune_iterations`` / ``control_iterations``: the optimisers' caps; ``h0_deg`` [deg], ``v0`` [m/s]:
    the sweeps; ``planners``: the compared planners (the first is the subject); ``ablations``: the
    subject's, paired on the random episodes (:data:`sim.planners.ABLATIONS`)."""

    nets: tuple[str, ...] = DEV_NETS
    episodes: int = 50
    scenes: int = 50
    finetune_iterations: int = 1000
    control_iterations: int = 200
    h0_deg: tuple[float, ...] = (0, 15, 30, 45, 60, 75, 85)
    v0: tuple[float, ...] = (2, 4, 6, 8, 10)
    scenarios: tuple[str, ...] = PAPER_SUITE
    optimiser_scenarios: tuple[str, ...] = PAPER_SUITE
    planners: tuple[str, ...] = ("default", "rnn", "lattice")
    ablations: tuple[str, ...] = ("paper_cost", "no_t_weight", "midpoint_cte")
    time_limit: float = 30.0


SIZES = {
    "full": StudySize(),
    # <= 30 min here with 2 workers: two networks x 5 episodes, 3 + 2 optimiser scenes
    "quick": StudySize(nets=DEV_NETS[:2], episodes=5, scenes=2, finetune_iterations=400, control_iterations=100,
                       h0_deg=(0, 30, 60, 85), v0=(2, 6, 10),
                       optimiser_scenarios=("follow_lane", "around_object", "reverse_then_forward")),
}


# ---- the study -------------------------------------------------------------------------------------------
class Study:
    """One study folder: its batches, its figures, its document. ``log``: one line per step."""

    def __init__(self, out: Path, size: StudySize, seed: int, workers: int, checkpoint: str | None = None,
                 log: Callable[[str], None] = print, progress: bool = True):
        self.out, self.size, self.seed, self.workers, self.checkpoint = out, size, seed, workers, checkpoint
        name = next((k for k, v in SIZES.items() if v == size), None)
        # the command that reproduces it, for the document (a size of one's own: run_study)
        self.command = (f"rnnplan study --out {out}{' --quick' if name == 'quick' else ''} --seed {seed}"
                        + (f" --checkpoint {checkpoint}" if checkpoint else "")) if name else \
            f"sim.study.run_study({str(out)!r}, <size>, seed={seed})"
        self.log, self.progress = log, progress
        self.figs = out / "figures"
        self.timing: dict[str, float] = {}
        self.data: dict[str, Any] = {}

    def batch(self, name: str, specs: list[EpisodeSpec], planners: Sequence[str], **options) -> dict[str, list]:
        """An ``evaluate`` batch in ``batches/<name>`` (continued where one stopped); episodes by planner."""
        d = self.out / "batches" / name
        tic = time.perf_counter()
        self.log(f"study: batch {name}: {len(specs)} episodes x {len(planners)} planners")
        summary = evaluate(specs, list(planners), d, BatchOptions(checkpoint=self.checkpoint, **options),
                           workers=self.workers, resume=(d / "batch.json").is_file(), gifs=False,
                           progress=self.progress, log=self.log)
        if summary.get("pending"):
            raise SimError(f"study: batch {d} has {summary['pending']} episodes not run (a worker died, or it was "
                           f"stopped): run the same command again to continue")
        self.timing[f"batch_{name}"] = time.perf_counter() - tic
        eps = load_episodes(d, read_batch(d))
        return {p: [e for e in eps if e.planner == p] for p in planners}

    def random_specs(self) -> list[EpisodeSpec]:
        from sim.scenario import resolve_network

        nets = [str(resolve_network(n, Path("."))) for n in self.size.nets]
        return random_specs(nets, self.size.episodes, self.seed)

    def run(self) -> dict:
        tic = time.perf_counter()
        self.figs.mkdir(parents=True, exist_ok=True)
        size = self.size
        suite = self.batch("suite", [s for s in suite_specs("paper", self.seed) if s.name in size.scenarios],
                           size.planners)
        sweep = self.batch("sweeps", scenario_specs([str(p) for p in sec.sweep_files(self)], self.seed),
                           size.planners)
        subject = size.planners[0]
        frozen = self.batch("random", self.random_specs(),
                            list(size.planners) + [f"{subject}[{a}]" for a in size.ablations],
                            time_limit=size.time_limit)
        static_planners = [p for p in size.planners if p != "rnn"][:2] or [subject]
        moving = {traffic: self.batch(traffic, self.random_specs(), static_planners, time_limit=size.time_limit,
                                      traffic=traffic) for traffic in ("moving", "extrapolated")}
        t_opt = time.perf_counter()
        optimiser = sec.optimiser_runs(self)
        self.timing["optimiser"] = time.perf_counter() - t_opt
        t_amort = time.perf_counter()
        closed = sec.amortisation_runs(self)
        self.timing["amortisation"] = time.perf_counter() - t_amort
        blocks: list[tuple] = [("h", 1, "rnnplan study"), ("p", intro(self))]
        blocks += sec.scenarios_section(self, suite)
        blocks += sec.optimiser_section(self, optimiser)
        blocks += sec.behaviours_section(self, sweep, suite)
        blocks += sec.ablations_section(self, frozen)
        blocks += sec.static_section(self, frozen, moving, static_planners)
        blocks += sec.geometry_section(self, frozen)
        blocks += sec.amortisation_section(self, optimiser, closed)
        self.timing["total"] = time.perf_counter() - tic
        write_text(self.out / "study.md", render_md(blocks))
        write_text(self.out / "study.html", render_html(blocks, "rnnplan study"))
        # seconds per part summed over every run of this study (a continued one adds what it did)
        spent_file = self.out / "sections" / "timing.json"
        spent = json.loads(spent_file.read_text()) if spent_file.is_file() else {}
        spent = {k: spent.get(k, 0.0) + self.timing.get(k, 0.0) for k in {*spent, *self.timing}}
        write_text(spent_file, json.dumps(spent, indent=2, sort_keys=True) + "\n")
        write_text(self.out / "study.json", json.dumps({"data": self.data, "timing_s": self.timing,
                                                        "timing_s_all_runs": spent,
                                                        "size": dataclasses.asdict(size), "seed": self.seed},
                                                       indent=2, default=_jsonable) + "\n")
        return self.data


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(type(x).__name__)


def intro(st: Study) -> str:
    s = st.size
    return (f"Seed {st.seed}; {len(s.nets)} networks x {s.episodes} random episodes ({s.time_limit:g} s each); "
            f"planners {', '.join(s.planners)} (the first is the subject: its ablations, the judge's share); "
            f"every interval is 95 % (Wilson for rates, t for means). "
            f"Each batch is an rnnplan evaluate output under batches/ (its report.html has every episode).")


def prepare(out: Path, size: StudySize, seed: int, checkpoint: str | None, overwrite: bool) -> None:
    """Continue the study in ``out`` if it has the same size, seed and model; refuse another one's folder."""
    cfg = {"size": json.loads(json.dumps(dataclasses.asdict(size))), "seed": seed, "checkpoint": checkpoint}
    mark = out / "study_config.json"
    if mark.is_file() and not overwrite:
        try:
            old = json.loads(mark.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise SimError(f"{mark}: not readable ({e}); --overwrite starts again") from None
        if old != cfg:
            raise SimError(f"{out} holds a study of another size, seed or model ({mark}); --overwrite starts again, "
                           f"or choose another --out")
        return
    if output_dir(out, STUDY, overwrite=overwrite, alternatives="run the same command to continue a study,"):
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(mark, json.dumps(cfg, indent=2) + "\n")


def run_study(out: str | Path, size: StudySize, *, seed: int = 3, workers: int = 2, checkpoint: str | None = None,
              overwrite: bool = False, log: Callable[[str], None] = print, progress: bool = True) -> dict:
    """Run (or continue) the study of ``size`` into ``out``; returns ``study.json``'s numbers.
    ``checkpoint``: the network of every network-based planner (None: the shipped model)."""
    out = Path(out)
    if checkpoint is not None:
        from sim.cli_episode import loadable_checkpoint

        checkpoint = loadable_checkpoint(checkpoint, "--checkpoint")
    prepare(out, size, seed, checkpoint, overwrite)
    return Study(out, size, seed, workers, checkpoint, log, progress).run()


# ---- command line ----------------------------------------------------------------------------------------
def cmd_study(args: argparse.Namespace) -> int:
    size = SIZES["quick" if args.quick else "full"]
    tic = time.perf_counter()
    run_study(args.out, size, seed=args.seed, workers=args.workers, checkpoint=args.checkpoint,
              overwrite=args.overwrite)
    out = Path(args.out)
    print(f"study done in {time.perf_counter() - tic:.0f} s -> {out / 'study.md'}, {out / 'study.html'}")
    return 0


def register(subparsers) -> None:
    """Add the ``study`` subcommand."""
    from sim.cli_episode import DEFAULT_WORKERS, workers_arg

    r = subparsers.add_parser(
        "study", help="the paper's claims as experiments, the static assumption measured: one report",
        description="Run every experiment of the study from the shipped model and write DIR/study.md and "
                    "DIR/study.html (figures embedded); the closed-loop parts are evaluate batches under "
                    "DIR/batches/, so the same command run again continues a killed study.")
    r.add_argument("--out", metavar="DIR", default="runs/study", help="output folder (default: runs/study)")
    r.add_argument("--quick", action="store_true",
                   help="two networks x 5 episodes, shorter sweeps and optimiser runs (<= 30 min here with "
                        "2 workers); without it: four networks x 50 episodes")
    r.add_argument("--seed", type=int, default=3, help="seed of the episodes and scenes (default: 3)")
    r.add_argument("--workers", type=workers_arg, default=DEFAULT_WORKERS,
                   help=f"parallel SUMO processes (default: the core count, at most 8, here {DEFAULT_WORKERS})")
    r.add_argument("--checkpoint", metavar="PATH", help="the planners' network (default: the shipped model)")
    r.add_argument("--overwrite", action="store_true", help="delete DIR's earlier study first")
    r.set_defaults(func=cmd_study)
