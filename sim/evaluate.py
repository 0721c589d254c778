"""Batch evaluation: many episodes x planners, in parallel, resumable; the report from the records.

A batch is a list of :class:`EpisodeSpec` (the paper suite's scenarios, users'
scenario files (group ``scenarios``, :func:`scenario_specs`) and/or random
episodes on networks) times a list of planner names
(:mod:`sim.planners`). Every (episode, planner) pair is one *task*; a task
runs in a worker process (``spawn``: libsumo allows one simulation per
process) or as a Ray task, into a private temporary folder, and returns the
folder's files as bytes. Only the driver writes ``DIR``, and each episode
folder appears atomically (``sim.record.atomic_dir``), so a killed batch
leaves only whole episodes behind:

    DIR/batch.json                                 the batch (specs, planners, options), written first
    DIR/episodes/<planner>/<group>/<name>/         a finished episode (sim.record) or error.json only
    DIR/summary.json, episodes.csv, report.md, report.html, figures/   (sim.report.build_report)

``--resume`` re-reads ``batch.json`` (the command line must describe the
same batch) and runs only the tasks without a verified record
(:func:`recorded`), so no episode is lost or counted twice: a record that
does not load and a setup error are run again and counted as *repaired*
(``summary.json``: ``repaired``, ``repaired_runs``). It may add planners (the same episodes and options): their
tasks run and the others' episodes are kept, so a comparison grows without
rerunning what it holds. A failing task (SUMO cannot set the episode up, a planner
raises) becomes an ``error.json`` with its reason, and the batch goes on. If
a worker process dies outright (the pool breaks), the unfinished tasks stay
unrecorded, pending for ``--resume``, rather than counted as failures. Ctrl-C
is the driver's alone (the workers start with SIGINT ignored): it stops the
workers, removes their temporary folders, and exits 130 with one line; the
episodes recorded so far are kept for ``--resume``.

Every random episode of a network uses the seed ``seed * 1000 + i`` for its
start, route, warm-up traffic and SUMO, the same for every planner; a task's
result does not depend on the worker or executor that ran it.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from sim.checks import BATCH, output_dir
from sim.errors import SimError
from sim.report import SCENARIOS, build_report

SUITES = ("paper",)
EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode of a batch: a shipped/own scenario (``scenario``) or a random one (``net`` + ``seed``)."""

    group: str                  # "paper", "scenarios" or the network's stem
    name: str                   # scenario name or the episode's 3-digit index
    seed: int
    scenario: str | None = None
    net: str | None = None

    @property
    def id(self) -> str:
        return f"{self.group}/{self.name}"


@dataclass(frozen=True)
class BatchOptions:
    checkpoint: str | None = None          # the network of rnn, rnn+opt, optimizer (None: shipped)
    variants: dict = field(default_factory=dict)  # label -> checkpoint, planners "rnn@label"
    time_limit: float = 30.0               # random episodes [s]
    vd_cap: float = 15.0                   # random episodes [m/s]
    warmup: float = 60.0                   # random episodes [s]
    turnarounds: bool = False              # random episodes: routes may take U-turns
    runtime: str = "torch"                 # what rnn (and rnn@label) plan through (sim.planners.RUNTIMES)
    traffic: str = "frozen"                # random episodes: sim.scenario.TRAFFIC_MODES


def suite_specs(suite: str, seed: int = 0) -> list[EpisodeSpec]:
    from sim.scenario import PAPER_SUITE, load_scenario

    if suite not in SUITES:
        raise SimError(f"unknown suite {suite!r}; known: {', '.join(SUITES)}")
    for n in PAPER_SUITE:
        load_scenario(n)  # every scenario is valid before anything runs
    return [EpisodeSpec(group=suite, name=n, seed=seed, scenario=n) for n in PAPER_SUITE]


def scenario_files(paths: list[str], flag: str = "--scenarios") -> list[Path]:
    """The scenario files ``paths`` name: each a file, or a folder's ``*.json`` (sorted); each once, in order.

    SimError (one line) for a path that does not exist and a folder without ``.json`` files.
    """
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(f for f in p.glob("*.json") if f.is_file())
            if not found:
                raise SimError(f"{flag} {p}: a folder without .json scenario files")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise SimError(f"{flag} {p}: no such file or folder")
    out, seen = [], set()
    for f in files:  # a file named twice (itself and in its folder) runs once
        if f.resolve() not in seen:
            seen.add(f.resolve())
            out.append(f)
    return out


def scenario_specs(paths: list[str], seed: int = 0) -> list[EpisodeSpec]:
    """The episodes of users' scenario files (group ``scenarios``, named by file stem), every file validated
    (:func:`sim.scenario.load_scenario`) before anything runs."""
    from sim.scenario import load_scenario

    files = scenario_files(paths)
    for f in files:
        load_scenario(f)
    return [EpisodeSpec(group=SCENARIOS, name=n, seed=seed, scenario=str(f.resolve()))
            for f, n in zip(files, unique_names([f.stem for f in files]))]


def unique_names(names: list[str]) -> list[str]:
    """``names`` as they are, or, where two are the same, each prefixed by its index (``0-a``, ``1-a``)."""
    return names if len(set(names)) == len(names) else [f"{i}-{n}" for i, n in enumerate(names)]


def random_specs(nets: list[str], episodes: int, seed: int) -> list[EpisodeSpec]:
    from sim.scenes import check_network_path

    if episodes <= 0:
        raise SimError(f"--episodes must be > 0, got {episodes}")
    for n in nets:
        check_network_path(n)  # every network is valid before anything runs
    stems = unique_names([Path(n).name.split(".")[0] for n in nets])
    return [EpisodeSpec(group=stem, name=f"{i:03d}", seed=seed * 1000 + i, net=str(net))
            for net, stem in zip(nets, stems) for i in range(episodes)]


# ---- one task (runs in a worker) ------------------------------------------------------
_PLANNERS: dict[tuple, Any] = {}  # per worker process: building a planner (TorchScript) takes ~0.1 s


def _planner(name: str, options: BatchOptions) -> Any:
    from sim.planners import make_planner, parse_name

    base, _, label = name.partition("@")
    ckpt = options.checkpoint
    if label:
        if label not in options.variants:
            raise SimError(f"planner {name!r}: no --variant {label}=CHECKPOINT given")
        ckpt = options.variants[label]
    runtime = options.runtime if parse_name(base)[0] == "rnn" else "torch"
    key = (name, ckpt, runtime)
    if key not in _PLANNERS:
        _PLANNERS[key] = make_planner(base, ckpt, runtime)
    return _PLANNERS[key]


def run_task(spec: EpisodeSpec, planner_name: str, options: BatchOptions) -> dict:
    """Run one (episode, planner) task; ``{"files": {name: bytes}, "error": None | {...}}``.

    Never raises: a failure is returned as ``error`` (``kind`` setup_error
    for SimError, crash otherwise, with the traceback).
    """
    import torch

    from sim.loop import run_episode
    from sim.record import save_episode

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="rnnplan-task-", dir=_TASK_ROOT) as tmp:
        d = Path(tmp)
        try:
            planner = _planner(planner_name, options)
            if spec.net is not None:
                from sim.random_episode import RandomEpisodeConfig, random_scenario

                rc = RandomEpisodeConfig(time_limit=options.time_limit, vd_cap=options.vd_cap,
                                         warmup=options.warmup, turnarounds=options.turnarounds,
                                         traffic=options.traffic)
                sc = random_scenario(spec.net, spec.seed, planner.cfg, rc)
            else:
                from sim.scenario import load_scenario

                sc = load_scenario(spec.scenario)
            torch.manual_seed(spec.seed)
            rec = run_episode(sc, planner, seed=spec.seed, fcd_file=d / "fcd.xml", plans_every=0.0,
                              drop_uninsertable=spec.net is not None)
            save_episode(rec, d, extra_config={"planner": planner_name, "checkpoint": options.checkpoint,
                                               "episode": dataclasses.asdict(spec)}, plot=False)
            error = None
        except SimError as e:
            error = {"kind": "setup_error", "reason": str(e)}
        except Exception as e:  # a bug must not cost the other episodes
            error = {"kind": "crash", "reason": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()}
        if error is not None:
            for f in d.iterdir():
                f.unlink()
            error.update({"planner": planner_name, "episode": dataclasses.asdict(spec)})
            (d / "error.json").write_text(json.dumps(error, indent=2) + "\n")
        return {"files": {f.name: f.read_bytes() for f in d.iterdir() if f.is_file()}, "error": error}


# ---- the batch ------------------------------------------------------------------------
def episode_dir(out: Path, planner_name: str, spec: EpisodeSpec) -> Path:
    return Path(out) / "episodes" / planner_name / spec.group / spec.name


def recorded(d: Path) -> str | None:
    """None where ``d`` holds a finished task to keep; else why it runs (again): ``""`` when nothing is there.

    Kept: a record that loads (``config.json`` and ``metrics.json`` are JSON
    objects, :func:`sim.record.load_record` reads it, ``trajectory.csv`` has
    the ``steps`` rows ``metrics.json`` counts, so a truncation at a row
    boundary is caught too) or an ``error.json`` of a failure that would
    happen again (a crash, a planner error). Run again (*repaired*): a record
    that does not load, a folder without a record, an unreadable
    ``error.json``, and a ``setup_error`` (SUMO could not set the episode up:
    a missing SUMO or network, since restored, is no verdict on the episode).
    Metrics are not recomputed here (a metrics bug is a ``record_error`` in
    the report, not a reason to rerun a batch).
    """
    from sim.record import load_record

    if not d.is_dir():
        return ""
    err = d / "error.json"
    if err.is_file():
        try:
            e = json.loads(err.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as x:
            return f"unreadable error.json ({type(x).__name__}: {x})"
        if not isinstance(e, dict):
            return "error.json is not an error record"
        if e.get("kind") == "setup_error":
            return f"a setup error ({e.get('reason')})"
        return None
    if not any(d.iterdir()):
        return "an empty folder"
    try:
        for name in ("config.json", "metrics.json"):
            if not isinstance(json.loads((d / name).read_text()), dict):
                return f"{name} is not a JSON object"
        steps = json.loads((d / "metrics.json").read_text()).get("steps")
        rows, _, _ = load_record(d)
    except Exception as x:  # whatever a damaged record raises: it is run again
        return f"{type(x).__name__}: {x}"
    if steps != len(rows["t"]):
        return f"trajectory.csv has {len(rows['t'])} rows, metrics.json counts {steps} steps"
    return None


def _batch_doc(specs: list[EpisodeSpec], planners: list[str], options: BatchOptions) -> dict:
    return {"planners": list(planners), "episodes": [{**dataclasses.asdict(s), "id": s.id} for s in specs],
            "options": dataclasses.asdict(options)}


def _prepare(out: Path, doc: dict, resume: bool, overwrite: bool, log: Callable[[str], None] = print) -> None:
    batch = out / "batch.json"
    if resume and not overwrite and out.is_dir() and any(out.iterdir()):
        if not batch.is_file():
            raise SimError(f"{out}: nothing to resume (no batch.json)")
        try:
            old = json.loads(batch.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise SimError(f"{batch}: not a readable batch ({e})") from None
        new = json.loads(json.dumps(doc))
        if not isinstance(old, dict) or not isinstance(old.get("planners"), list):
            raise SimError(f"{batch}: not a batch (no planner list)")
        # a batch.json from before an option was added: that option at its default, on both sides
        defaults = json.loads(json.dumps(dataclasses.asdict(BatchOptions())))
        for d in (old, new):
            if isinstance(d.get("options"), dict):
                d["options"] = {**defaults, **d["options"]}
        if {k: old.get(k) for k in ("episodes", "options")} != {k: new[k] for k in ("episodes", "options")}:
            raise SimError(f"{out}: --resume needs the same batch as batch.json "
                           f"(its episodes or options differ; a new --variant is a new batch)")
        dropped = [p for p in old["planners"] if p not in new["planners"]]
        if dropped:
            raise SimError(f"{out}: --resume needs the same batch as batch.json; planners may be added, "
                           f"not left out (missing: {', '.join(map(str, dropped))}; --overwrite starts again)")
        for stale in out.glob("episodes/*/*/.*.tmp"):  # a task killed while being written
            shutil.rmtree(stale, ignore_errors=True)
        added = [p for p in new["planners"] if p not in old["planners"]]
        if added or new["planners"] != old["planners"]:
            # a comparison grows by a planner without rerunning the others' episodes: theirs are kept
            log(f"adding planners to the batch: {', '.join(added)}" if added else "planners reordered")
            _write_batch(out, doc)
        return
    if output_dir(out, BATCH, overwrite=overwrite, alternatives="add --resume to continue that batch"):
        shutil.rmtree(out)  # an earlier evaluate output and nothing else (sim.checks)
    out.mkdir(parents=True, exist_ok=True)
    _write_batch(out, doc)


def _write_batch(out: Path, doc: dict) -> None:
    from sim.record import write_json

    tmp = out / ".batch.json.tmp"
    write_json(tmp, doc)
    tmp.replace(out / "batch.json")


def _write_result(d: Path, result: dict) -> None:
    from sim.record import atomic_dir

    with atomic_dir(d) as tmp:
        for name, data in result["files"].items():
            (tmp / name).write_bytes(data)


_TASK_ROOT: str | None = None  # a worker's folder for its tasks' temporary folders (None: the system's)


def _init_worker(task_root: str | None = None) -> None:
    """A worker process's set-up: one torch thread, Ctrl-C left to the driver (the worker was started with
    SIGINT ignored, see :func:`_local_results`; it stays so), task folders under ``task_root``."""
    import signal

    import torch

    global _TASK_ROOT
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _TASK_ROOT = task_root
    torch.set_num_threads(1)


def _local_results(tasks: list[tuple[EpisodeSpec, str]], options: BatchOptions, workers: int,
                   fn: Callable[[EpisodeSpec, str, BatchOptions], dict] = run_task) -> Iterable:
    """Yield ``(task, result)`` as they finish; ``workers`` spawned processes (1: in this process).

    ``result`` is None for a task lost with a dead worker process (see the module docstring).
    """
    if workers <= 1:
        for t in tasks:
            yield t, fn(t[0], t[1], options)
        return
    import multiprocessing as mp
    import signal
    import threading
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    # Ctrl-C is the driver's alone: the workers are spawned with SIGINT ignored (kept through exec, and a
    # Python started so leaves it so), so none is interrupted while it imports torch and prints a
    # KeyboardInterrupt traceback; the driver stops them (_stop_pool). Their task folders live in one folder
    # of the driver's, removed however the workers end.
    pool, task_root, finished = None, None, False
    try:
        task_root = tempfile.mkdtemp(prefix="rnnplan-batch-")
        main = threading.current_thread() is threading.main_thread()  # signal.signal works there only
        handler = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                       initializer=_init_worker, initargs=(task_root,))
            futures = {pool.submit(fn, s, p, options): (s, p) for s, p in tasks}  # spawns the workers
        finally:
            if main:
                signal.signal(signal.SIGINT, handler)
        for fut in as_completed(futures):
            task = futures[fut]
            try:
                result = fut.result()
            except BrokenProcessPool:
                # a worker process died (e.g. SUMO crashed it) and took the pool with it: which
                # task did it is unknown, so none of the unfinished ones is recorded; they stay
                # pending for --resume instead of being counted as failures
                yield task, None
                continue
            except Exception as e:
                result = _crash_result(task, f"worker failed: {type(e).__name__}: {e}")
            yield task, result
        finished = True
    finally:
        if pool is not None:
            _stop_pool(pool, abort=not finished)
        if task_root is not None:
            shutil.rmtree(task_root, ignore_errors=True)


def _stop_pool(pool, abort: bool) -> None:
    """Shut ``pool`` down; ``abort`` (Ctrl-C, an error in the driver): drop the tasks not started and end
    the running ones now (their episodes stay unrecorded, pending for ``--resume``)."""
    # shutdown(wait=False) forgets the processes and the manager thread, so both are kept here: a manager
    # thread still running at exit races Python's own exit hook for its wake-up pipe ("Bad file descriptor")
    procs = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)
    if abort:
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            if proc.is_alive():
                proc.kill()  # at once, SUMO and all: its task is dropped, its folder removed by the driver
        for proc in procs:
            proc.join(30)
    pool.shutdown(wait=True)
    if manager is not None:
        manager.join(30)


def _crash_result(task: tuple[EpisodeSpec, str], reason: str) -> dict:
    spec, planner_name = task
    err = {"kind": "crash", "reason": reason, "planner": planner_name, "episode": dataclasses.asdict(spec)}
    return {"files": {"error.json": (json.dumps(err, indent=2) + "\n").encode()}, "error": err}


def _ray_results(tasks: list[tuple[EpisodeSpec, str]], options: BatchOptions, address: str | None) -> Iterable:
    """Yield ``(task, result)`` from Ray tasks (``address``: a running cluster; None: a local Ray)."""
    try:
        import ray
    except ImportError:
        raise SimError("--executor ray needs Ray: pip install 'rnnplan[ray]'") from None
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        except Exception as e:
            raise SimError(f"cannot connect to Ray at {address or 'a new local instance'}: {e}") from None
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        refs = {remote.remote(s, p, options): (s, p) for s, p in tasks}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            task = refs[done[0]]
            try:
                result = ray.get(done[0])
            except Exception as e:  # the Ray worker died
                result = _crash_result(task, f"ray task failed: {type(e).__name__}: {e}")
            yield task, result
    finally:
        if started:
            ray.shutdown()


def evaluate(specs: list[EpisodeSpec], planners: list[str], out: str | Path, options: BatchOptions = BatchOptions(),
             *, workers: int = 1, resume: bool = False, overwrite: bool = False, executor: str = "local",
             address: str | None = None, progress: bool = True, log: Callable[[str], None] = print,
             gifs: bool = True) -> dict:
    """Run every (episode, planner) task not yet done into ``out``; returns the report's summary
    (``gifs``: the report's animated replays of the worst episodes)."""
    from sim.planners import parse_name

    if not specs:
        raise SimError("no episodes to evaluate")
    if not planners:
        raise SimError("no planners given")
    if len(set(planners)) < len(planners):
        raise SimError(f"a planner is listed twice: {', '.join(planners)}")
    for p in planners:
        base, _, label = p.partition("@")
        parse_name(base)
        if label and label not in options.variants:
            raise SimError(f"planner {p!r}: no --variant {label}=CHECKPOINT given")
    if executor not in EXECUTORS:
        raise SimError(f"unknown executor {executor!r}; expected {' or '.join(EXECUTORS)}")
    if workers < 1:
        raise SimError(f"--workers must be >= 1, got {workers}")
    out = Path(out)
    _prepare(out, _batch_doc(specs, planners, options), resume, overwrite, log)
    tasks = [(s, p) for p in planners for s in specs]
    why = {t: recorded(episode_dir(out, t[1], t[0])) for t in tasks}
    todo = [t for t in tasks if why[t] is not None]
    broken = {t: why[t] for t in todo if why[t]}  # recorded but not kept: run again, counted as repaired
    if len(todo) < len(tasks):
        log(f"resuming: {len(tasks) - len(todo)} of {len(tasks)} episodes already done")
    if broken:
        shown = [f"{p}/{s.id} ({r})" for (s, p), r in list(broken.items())[:5]]
        log(f"running {len(broken)} recorded episodes again (a record that does not load, a setup error): "
            + "; ".join(shown)
            + (f"; and {len(broken) - 5} more" if len(broken) > 5 else ""))
    results = (_ray_results(todo, options, address) if executor == "ray"
               else _local_results(todo, options, workers))
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), unit="ep", dynamic_ncols=True)
    errors = lost = again = 0
    repaired: list[str] = []  # rerun records that now load (a finished episode or a failure that is no setup error)
    try:
        for (spec, pname), result in results:
            if result is None:
                lost += 1
                continue
            _write_result(episode_dir(out, pname, spec), result)
            if (spec, pname) in broken:
                if (result["error"] or {}).get("kind") == "setup_error":
                    again += 1  # still cannot be set up: not repaired
                else:
                    repaired.append(f"{pname}/{spec.id}: {broken[spec, pname]}")
            errors += result["error"] is not None
            if bar is not None:
                bar.set_postfix_str(f"{pname} {spec.id}" + (f", {errors} errors" if errors else ""))
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        close = getattr(results, "close", None)
        if close is not None:
            close()  # stops the workers now, not when the interrupted frame is freed
    if again:
        log(f"{again} of the episodes run again failed to set up again (setup_error): not repaired")
    if lost:
        log(f"a worker process died: {lost} episodes did not finish and are not recorded; "
            f"run the same command with --resume to run them")
    return build_report(out, repaired=repaired, gifs=gifs)
