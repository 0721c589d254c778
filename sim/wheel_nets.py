"""``rnnplan wheel-nets``: every SUMO network shipped in the eclipse-sumo wheel, scenes and episodes on each.

For every ``*.net.xml`` / ``*.net.xml.gz`` under the wheel's ``sumo``
package (``tools/game``, ``tools/sumolib/scenario`` and any other, found by
:func:`wheel_networks`):

1. ``--scenes`` training scenes through ``rnnplan scenes``' own code
   (:func:`sim.scenes.generate`, then :meth:`planner.scene.Scene.save` and
   :meth:`~planner.scene.Scene.load` back), counted and checked finite;
2. ``--episodes`` random closed-loop episodes with ``--planner``, through
   ``rnnplan evaluate``'s batch (:func:`sim.evaluate.evaluate`: parallel,
   recorded, resumable). Every network gets its episodes, also one that
   cannot host any: its episodes are then ``setup_error`` records with the
   reason (no passenger lane, no start with room ahead), not crashes.

A network that yields no scene (``SimError``) is a recorded reason too.
What counts as a **crash**: an exception other than ``SimError`` while
generating scenes, a scene that is not finite, and an episode recorded as
``error.json`` of kind ``crash``. Output (``--out``, default
``runs/wheel-nets``)::

    DIR/wheel_nets.json   the options, then per network its row (written first with status "running")
    DIR/wheel_nets.md     the table (also printed)
    DIR/scenes/<label>.pt the scenes of each network
    DIR/evaluate/         the batch (sim.evaluate's layout, its report included)
"""

from __future__ import annotations

import argparse
import json
import time
import traceback
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from sim.checks import Output, number, output_dir
from sim.errors import SimError

SUFFIXES = (".net.xml", ".net.xml.gz")
WHEEL = Output("a wheel-nets output", frozenset({"wheel_nets.json", "wheel_nets.md", "scenes", "evaluate"}),
               frozenset({"wheel_nets.json"}))
DEFAULT_OUT = Path("runs") / "wheel-nets"


def sumo_package_dir() -> Path:
    """The wheel's ``sumo`` package folder (SimError where the wheel is not installed)."""
    import importlib.util

    spec = importlib.util.find_spec("sumo")
    if spec is None or not spec.submodule_search_locations:
        raise SimError("the eclipse-sumo wheel is not installed (pip install eclipse-sumo)")
    return Path(list(spec.submodule_search_locations)[0])


def wheel_networks(root: Path | None = None) -> list[Path]:
    """Every SUMO network file under the wheel's package folder (``root``), sorted by path."""
    root = sumo_package_dir() if root is None else Path(root)
    return sorted(p for p in root.rglob("*.net.xml*") if p.is_file() and p.name.endswith(SUFFIXES))


def label(path: Path, root: Path) -> str:
    """A network's short unique name: its path under the package, ``tools/`` and the suffix left out."""
    rel = path.relative_to(root).as_posix()
    rel = rel.removeprefix("tools/")
    for s in SUFFIXES[::-1]:
        rel = rel.removesuffix(s)
    return rel.replace("/", "-")


@dataclass
class Row:
    network: str                     # the label
    path: str
    size_kb: float
    scenes: int = 0                  # scenes generated (and loaded back)
    nonfinite: int = 0               # non-finite values in them
    scene_reason: str = ""           # why no (or fewer) scenes: a SimError, or the skips
    scene_s: float = 0.0
    episodes: int = 0                # episodes recorded
    passed: int = 0
    failed: int = 0                  # failed with a recorded reason (the loop's, or a setup error)
    crashes: int = 0                 # scene-generation exceptions, non-finite scenes, crash records
    not_run: int = 0                 # tasks without a record (a dead worker: --resume runs them)
    reasons: dict | None = None      # reason -> count over the failed episodes and scene errors
    crash_reasons: list | None = None


def _short(reason: str, path: Path) -> str:
    """A reason without the network's path, on one line, at most 90 characters."""
    r = " ".join(str(reason).replace(str(path), "NET").replace(str(path.resolve()), "NET").split())
    return r if len(r) <= 90 else r[:87] + "..."


def _scenes(row: Row, path: Path, count: int, seed: int, out: Path, cfg) -> None:
    """Generate ``count`` scenes on ``path`` into ``out`` (rnnplan scenes' code), counted into ``row``."""
    import torch

    from planner.scene import Scene, SceneError
    from sim.scenes import generate

    t0 = time.perf_counter()
    try:
        scene, meta = generate([path], count, seed, cfg)
        scene.save(out, meta=meta)
        back, _ = Scene.load(out)
        row.scenes = back.batch
        row.nonfinite = int(sum((~torch.isfinite(t)).sum() for n, t in back.tensors().items()
                                if t.is_floating_point()))
        skips = {k: v for k, v in next(iter(meta["skips"].values()), {}).items() if v}
        if row.scenes < count:
            row.scene_reason = f"{row.scenes} of {count}; skips " + ", ".join(f"{k} {v}" for k, v in skips.items())
    except SceneError as e:  # generate promises finite scenes: one that is not is a bug
        row.crashes += 1
        row.crash_reasons.append(f"scenes: non-finite or malformed scene: {_short(str(e), path)}")
    except SimError as e:
        row.scene_reason = _short(str(e), path)
        row.reasons[f"scenes: {row.scene_reason}"] += 1
    except Exception as e:  # anything else is a crash, recorded with its traceback's last line
        row.crashes += 1
        row.crash_reasons.append(f"scenes: {type(e).__name__}: {_short(str(e), path)}")
        (out.with_suffix(".traceback.txt")).write_text(traceback.format_exc())
    row.scene_s = round(time.perf_counter() - t0, 2)


def _episodes(rows: dict[str, Row], specs, planner: str, batch: Path) -> None:
    from sim.evaluate import episode_dir

    for spec in specs:
        row = rows[spec.group]
        d = episode_dir(batch, planner, spec)
        path = Path(spec.net)
        if (d / "error.json").is_file():
            e = json.loads((d / "error.json").read_text())
            row.episodes += 1
            if e.get("kind") == "crash":
                row.crashes += 1
                row.crash_reasons.append(f"{spec.name}: {_short(e.get('reason', ''), path)}")
            else:
                row.failed += 1
                row.reasons[f"{e.get('kind')}: {_short(e.get('reason', ''), path)}"] += 1
        elif (d / "metrics.json").is_file():
            m = json.loads((d / "metrics.json").read_text())
            row.episodes += 1
            if m.get("passed"):
                row.passed += 1
            else:
                row.failed += 1
                row.reasons[str(m.get("reason") or "no reason recorded")] += 1
        else:
            row.not_run += 1


def run(nets: list[Path], root: Path, *, scenes: int, episodes: int, planner: str, workers: int, out: Path,
        seed: int = 0, time_limit: float = 30.0, checkpoint: str | None = None, resume: bool = False,
        overwrite: bool = False, progress: bool = True, log=print) -> dict:
    """Scenes and episodes on every network of ``nets`` into ``out``; returns the document of wheel_nets.json."""
    import shutil

    from planner.config import PRESETS
    from sim.evaluate import BatchOptions, EpisodeSpec, evaluate
    from sim.planners import parse_name
    from sim.record import write_json

    if not nets:
        raise SimError(f"no SUMO network (*.net.xml, *.net.xml.gz) under {root}")
    parse_name(planner)  # an unknown planner before any work
    out = Path(out)
    if not resume and output_dir(out, WHEEL, overwrite=overwrite, alternatives="add --resume to continue it"):
        shutil.rmtree(out)
    if resume and out.exists() and any(out.iterdir()) and not WHEEL.holds(out):
        raise SimError(f"--out {out}: not {WHEEL.what}; nothing to resume")
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    options = {"scenes": scenes, "episodes": episodes, "planner": planner, "workers": workers, "seed": seed,
               "time_limit": time_limit, "checkpoint": checkpoint, "root": str(root)}
    write_json(out / "wheel_nets.json", {"status": "running", "options": options, "networks": [str(p) for p in nets]})
    rows: dict[str, Row] = {}
    cfg = PRESETS["default"].planner
    for p in nets:
        name = label(p, root)
        row = rows[name] = Row(name, str(p), round(p.stat().st_size / 1024, 1), reasons=Counter(), crash_reasons=[])
        _scenes(row, p, scenes, seed, out / "scenes" / f"{name}.pt", cfg)
        if progress:
            log(f"{name}: {row.scenes} scenes in {row.scene_s:.1f} s"
                + (f" ({row.scene_reason})" if row.scene_reason else ""))
    # every network gets its episodes, also one that cannot host any (a setup_error record says why)
    specs = [EpisodeSpec(group=name, name=f"{i:03d}", seed=seed * 1000 + i, net=row.path)
             for name, row in rows.items() for i in range(episodes)]
    batch = out / "evaluate"
    evaluate(specs, [planner], batch, BatchOptions(checkpoint=checkpoint, time_limit=time_limit), workers=workers,
             resume=resume, overwrite=True, progress=progress, log=log)
    _episodes(rows, specs, planner, batch)
    doc = {"status": "done", "options": options, "wall_s": round(time.perf_counter() - t0, 1),
           "totals": {k: sum(getattr(r, k) for r in rows.values())
                      for k in ("scenes", "nonfinite", "episodes", "passed", "failed", "crashes", "not_run")},
           "networks": [{**vars(r), "reasons": dict(r.reasons)} for r in rows.values()]}
    doc["totals"]["networks"] = len(rows)
    write_json(out / "wheel_nets.json", doc)
    (out / "wheel_nets.md").write_text(table(doc) + "\n")
    return doc


def table(doc: dict) -> str:
    """The Markdown table of a wheel_nets.json document (one row per network, then the totals)."""
    head = ["network", "size kB", "scenes", "non-finite", "episodes", "passed", "failed (reason)", "crashes",
            "reasons"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for r in doc["networks"]:
        reasons = "; ".join(f"{k} x{v}" for k, v in sorted(r["reasons"].items(), key=lambda kv: -kv[1]))
        if r["crash_reasons"]:
            reasons = "; ".join(["CRASH " + c for c in r["crash_reasons"]] + ([reasons] if reasons else []))
        if r["not_run"]:
            reasons += f"; {r['not_run']} not run"
        if r["scene_reason"] and not any(k.startswith("scenes:") for k in r["reasons"]):
            reasons = f"scenes: {r['scene_reason']}" + (f"; {reasons}" if reasons else "")
        lines.append("| " + " | ".join(map(str, [r["network"], r["size_kb"], r["scenes"], r["nonfinite"],
                                                   r["episodes"], r["passed"], r["failed"], r["crashes"],
                                                   reasons.replace("|", "/") or "-"])) + " |")
    t = doc["totals"]
    lines.append("| " + " | ".join(map(str, [f"**all {t['networks']}**", "", t["scenes"], t["nonfinite"],
                                               t["episodes"], t["passed"], t["failed"], t["crashes"],
                                               f"{t['not_run']} not run" if t["not_run"] else ""])) + " |")
    return "\n".join(lines)


def cmd_wheel_nets(args: argparse.Namespace) -> int:
    from sim.cli_episode import DEFAULT_WORKERS

    if args.scenes < 1 or args.episodes < 1:
        raise SimError(f"--scenes and --episodes must be >= 1, got {args.scenes} and {args.episodes}")
    time_limit = number(args.time_limit, "--time-limit", above=0, unit="s")
    if args.checkpoint is not None:
        from sim.cli_episode import loadable_checkpoint

        loadable_checkpoint(args.checkpoint, "--checkpoint")  # else every episode would be a setup error
    root = Path(args.root) if args.root else sumo_package_dir()
    if not root.is_dir():
        raise SimError(f"--root {root}: not a folder")
    nets = wheel_networks(root)
    if args.only:
        want = set(args.only)
        nets = [p for p in nets if label(p, root) in want or p.name in want]
        missing = want - {label(p, root) for p in nets} - {p.name for p in nets}
        if missing:
            raise SimError(f"--only: no wheel network {', '.join(sorted(missing))}")
    doc = run(nets, root, scenes=args.scenes, episodes=args.episodes, planner=args.planner,
              workers=args.workers or DEFAULT_WORKERS, out=Path(args.out), seed=args.seed, time_limit=time_limit,
              checkpoint=args.checkpoint, resume=args.resume, overwrite=args.overwrite, progress=not args.quiet)
    print(table(doc))
    t = doc["totals"]
    print(f"{t['networks']} networks, {t['scenes']} scenes ({t['nonfinite']} non-finite values), "
          f"{t['episodes']} episodes: {t['passed']} passed, {t['failed']} failed with a recorded reason, "
          f"{t['crashes']} crashes; {doc['wall_s']:.0f} s -> {Path(args.out) / 'wheel_nets.md'}")
    return 1 if t["crashes"] or t["nonfinite"] else 0


def register(subparsers) -> None:
    from sim.cli_episode import workers_arg
    from sim.planners import PLANNERS

    w = subparsers.add_parser(
        "wheel-nets", help="scenes and random episodes on every network shipped in the SUMO wheel",
        description="For every *.net.xml(.gz) in the eclipse-sumo wheel (tools/game, tools/sumolib/scenario, ...): "
                    "generate --scenes training scenes and check them finite, run --episodes random episodes "
                    "with --planner (evaluate's batch); print and write the table (DIR/wheel_nets.md). Exit 1 "
                    "where anything crashed or a scene was not finite.")
    w.add_argument("--scenes", type=int, default=200, help="training scenes per network")
    w.add_argument("--episodes", type=int, default=5, help="random episodes per network")
    w.add_argument("--planner", choices=PLANNERS, default="default", help="the planner of the episodes")
    w.add_argument("--checkpoint", metavar="PATH", default=None, help="planner checkpoint (default: the shipped model)")
    w.add_argument("--workers", type=workers_arg, default=None, help="parallel episodes (default: as evaluate)")
    w.add_argument("--time-limit", type=float, default=30.0, help="simulated time per episode [s]")
    w.add_argument("--seed", type=int, default=0, help="scene seed; episode i uses seed*1000+i")
    w.add_argument("--only", action="append", default=[], metavar="LABEL",
                   help="only this network (its label in the table, or file name; repeatable)")
    w.add_argument("--root", metavar="PATH", default=None, help="search this folder instead of the wheel's sumo package")
    w.add_argument("--out", metavar="PATH", default=str(DEFAULT_OUT), help="output folder")
    w.add_argument("--resume", action="store_true", help="continue the run in --out (finished episodes are kept)")
    w.add_argument("--overwrite", action="store_true", help="replace an earlier wheel-nets output in --out")
    w.add_argument("--quiet", action="store_true", help="no progress")
    w.set_defaults(func=cmd_wheel_nets)
