"""Issue 44's bad inputs through the real CLI: exit 2, one ``error:`` line, no traceback, and the user's
files as they were. Each case is refused by a check made before any episode runs.

Every kind of case runs once as a subprocess (``cli``); its variants run the
same ``sim.cli.main`` in this process (``main_cli``), without a subprocess's
~3 s start, to keep the suite's time.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from sim.checks import BATCH, EPISODE, output_dir
from sim.errors import SimError
from sim.scenario import SCENARIO_DIR

SHORT = 0.3  # [s] simulated time of the one episode that runs here (3 steps)


def cli(*args, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


@pytest.fixture
def main_cli(capsys, monkeypatch):
    """``cli`` in this process: ``sim.cli.main`` run in ``cwd``, its exit code and output as a CompletedProcess
    (an exception that escapes main fails the test, as a traceback would)."""
    from sim.cli import main

    def run(*args, cwd: Path) -> subprocess.CompletedProcess:
        monkeypatch.chdir(cwd)
        capsys.readouterr()
        try:
            rc = main(list(map(str, args)))
        except SystemExit as e:  # argparse
            rc = e.code
        out = capsys.readouterr()
        return subprocess.CompletedProcess(args, rc, out.out, out.err)
    return run


def refused(proc: subprocess.CompletedProcess) -> str:
    """The one line a refused command prints (exit 2, ``error: ...``, nothing else on stderr)."""
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    return lines[0]


def files(d: Path) -> dict[str, bytes]:
    """Every file under ``d`` with its bytes: what a refused command must leave as it was."""
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def short_scenario(d: Path, **over) -> Path:
    data = json.loads((SCENARIO_DIR / "follow_lane.json").read_text())
    data.update(time_limit=SHORT, **over)
    p = d / "short.json"
    p.write_text(json.dumps(data))
    return p


def fake_record(d: Path) -> Path:
    """A folder that looks like an earlier episode record (its marks, nothing else)."""
    d.mkdir()
    for name in EPISODE.marks:
        (d / name).write_text("earlier\n")
    return d


# ---- 1. an existing --out is refused, and --overwrite replaces only an earlier record --------------------
def test_episode_refuses_a_folder_with_user_files(tmp_path: Path, main_cli):
    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "notes.txt").write_text("x")
    sc = short_scenario(tmp_path)
    before = files(tmp_path)
    line = refused(cli("episode", "--scenario", sc, "--planner", "rnn", "--out", "v", cwd=tmp_path))
    assert "already holds results" in line and "--overwrite" in line
    line = refused(main_cli("episode", "--scenario", sc, "--planner", "rnn", "--out", "v", "--overwrite",
                            cwd=tmp_path))
    assert "not an episode record" in line and "notes.txt" in line
    assert files(tmp_path) == before


def test_episode_refuses_an_existing_file(tmp_path: Path, main_cli):
    (tmp_path / "existing_file").write_text("x")
    sc = short_scenario(tmp_path)
    before = files(tmp_path)
    for extra in ((), ("--overwrite",)):
        line = refused(main_cli("episode", "--scenario", sc, "--planner", "rnn", "--out", "existing_file", *extra,
                           cwd=tmp_path))
        assert "is a file" in line
    assert files(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["existing_file", "short.json"]


def test_episode_overwrite_replaces_an_earlier_record(tmp_path: Path):
    fake_record(tmp_path / "run")
    sc = short_scenario(tmp_path)
    proc = cli("episode", "--scenario", sc, "--planner", "rnn", "--out", "run", "--overwrite", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["steps"] == 4  # t = 0 .. 0.3 s
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "short.json"]  # no .run.old.* left behind


def test_evaluate_overwrite_refuses_a_folder_it_did_not_write(tmp_path: Path, main_cli):
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / "notes.txt").write_text("x")
    before = files(tmp_path)
    line = refused(main_cli("evaluate", "--planners", "rnn", "--out", "e", "--overwrite", cwd=tmp_path))
    assert "not an evaluate output" in line and "notes.txt" in line
    assert files(tmp_path) == before


def test_output_dir_policy(tmp_path: Path):
    assert output_dir(tmp_path / "new", EPISODE, overwrite=False) is False
    assert output_dir(tmp_path, EPISODE, overwrite=False) is False  # empty
    rec = fake_record(tmp_path / "rec")
    (rec / ".plot.png.abc.tmp").write_bytes(b"")  # a killed atomic write's leftover is the tool's own
    assert output_dir(rec, EPISODE, overwrite=True) is True
    with pytest.raises(SimError, match="already holds results"):
        output_dir(rec, EPISODE, overwrite=False)
    (rec / "metrics.json").unlink()
    with pytest.raises(SimError, match="it lacks metrics.json"):
        output_dir(rec, EPISODE, overwrite=True)
    batch = tmp_path / "batch"
    batch.mkdir()
    for name in BATCH.names:
        (batch / name).mkdir() if name in ("episodes", "figures") else (batch / name).write_text("{}")
    (batch / ".figures.old.123").mkdir()
    assert output_dir(batch, BATCH, overwrite=True) is True


# ---- 2. an output path that cannot be written is refused before any work ---------------------------------
@pytest.mark.parametrize("out", ["/proc/x", "afile/sub"])
def test_episode_unwritable_out_fails_first(tmp_path: Path, out: str, main_cli):
    (tmp_path / "afile").write_text("x")
    sc = short_scenario(tmp_path)
    before = files(tmp_path)
    line = refused((cli if out == "/proc/x" else main_cli)("episode", "--scenario", sc, "--planner", "rnn", "--out", out, cwd=tmp_path))
    assert out in line and ".tmp" not in line  # the path given, not a temporary one
    assert files(tmp_path) == before and not any(p.name.startswith(".") for p in tmp_path.iterdir())


@pytest.mark.parametrize("verb", ["scenes", "evaluate", "openloop"])
def test_other_verbs_unwritable_out(tmp_path: Path, verb: str, main_cli):
    (tmp_path / "afile").write_text("x")
    net = Path(__file__).resolve().parents[2] / "networks" / "straight.net.xml"
    args = {"scenes": ["--net", net, "--count", "2", "--out", "/proc/x.pt"],
            "evaluate": ["--planners", "rnn", "--out", "afile/sub"],
            "openloop": ["--count", "1", "--out", "/proc/x"]}[verb]
    line = refused((cli if verb == "scenes" else main_cli)(verb, *args, cwd=tmp_path))
    assert "/proc/x" in line or "afile/sub" in line
    assert files(tmp_path) == {"afile": b"x"}


def test_scenes_keeps_an_existing_file(tmp_path: Path, main_cli):
    (tmp_path / "s.pt").write_text("mine")
    net = Path(__file__).resolve().parents[2] / "networks" / "straight.net.xml"
    line = refused(main_cli("scenes", "--net", net, "--count", "2", "--out", "s.pt", cwd=tmp_path))
    assert "exists" in line and "--overwrite" in line
    assert files(tmp_path) == {"s.pt": b"mine"}


# ---- 3. a checkpoint that does not load is refused before the batch starts -------------------------------
@pytest.mark.parametrize("flag", ["--checkpoint", "--variant"])
@pytest.mark.parametrize("content", [None, "random"])
def test_evaluate_refuses_a_bad_checkpoint(tmp_path: Path, flag: str, content: str | None, main_cli):
    ckpt = tmp_path / "nope.pt"
    if content == "random":
        ckpt.write_bytes(bytes(range(256)) * 16)
    before = files(tmp_path)
    arg = str(ckpt) if flag == "--checkpoint" else f"x={ckpt}"
    run = cli if (flag, content) == ("--checkpoint", "random") else main_cli
    line = refused(run("evaluate", "--planners", "rnn", flag, arg, "--out", "e", cwd=tmp_path))
    assert flag in line and str(ckpt) in line
    assert ("no such checkpoint" if content is None else "not a readable checkpoint") in line
    assert files(tmp_path) == before and not (tmp_path / "e").exists()


# ---- 4. non-finite and out-of-range numbers, named by their option or field ------------------------------
NET = Path(__file__).resolve().parents[2] / "networks" / "straight.net.xml"


@pytest.mark.parametrize("verb,args,named", [
    ("episode", ["--net", NET, "--time-limit", "nan"], "--time-limit"),
    ("evaluate", ["--net", NET, "--episodes", "1", "--time-limit", "nan"], "--time-limit"),
    ("episode", ["--net", NET, "--vd-cap", "nan"], "--vd-cap"),
    ("episode", ["--net", NET, "--warmup", "-1"], "--warmup"),
    ("evaluate", ["--planners", "rnn,"], "--planners"),
])
def test_cli_numbers_and_names(tmp_path: Path, verb: str, args: list, named: str, main_cli):
    run = cli if (verb, named) == ("episode", "--time-limit") else main_cli
    line = refused(run(verb, *args, "--out", "o", cwd=tmp_path))
    assert named in line and ("nan" in line or "-1" in line or "empty name" in line)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("field", ["time_limit", "ego.v0"])
def test_cli_scenario_nan(tmp_path: Path, field: str, main_cli):
    data = json.loads((SCENARIO_DIR / "follow_lane.json").read_text())
    data["network"] = str(NET)
    if field == "time_limit":
        data["time_limit"] = math.nan
    else:
        data["ego"]["v0"] = math.nan
    (tmp_path / "s.json").write_text(json.dumps(data))  # json writes NaN, as a hand-edited file may hold
    run = cli if field == "time_limit" else main_cli
    line = refused(run("episode", "--scenario", "s.json", "--planner", "rnn", "--out", "o", cwd=tmp_path))
    assert f"s.json: {field} must be a finite number" in line and "got nan" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]


@pytest.mark.parametrize("over,message", [
    ({"vd": math.nan}, "vd must be a finite number >= 0 m/s, got nan"),
    ({"vd": -1.0}, "vd must be a finite number >= 0 m/s, got -1.0"),
    ({"ego": {"lane": 1, "pos": 20.0, "v0": -1.0}}, "ego.v0 must be a finite number >= 0 m/s, got -1.0"),
    ({"ego": {"lane": 1, "pos": 20.0}}, "missing key 'ego.v0'"),
    ({"ego": {"lane": 1, "pos": math.inf, "v0": 1.0}}, "ego.pos must be a finite number m, got inf"),
    ({"ego": {"lane": 1, "pos": 20.0, "v0": True}}, "ego.v0 must be a finite number >= 0 m/s, got True"),
    ({"time_limit": math.nan}, "time_limit must be a finite number > 0 s, got nan"),
    ({"step_length": 0}, "step_length must be a finite number > 0 s, got 0"),
    ({"objects": [{"edge": "S0", "lane": 1, "pos": 60.0, "width": math.nan}]}, "objects[0].width must be"),
])
def test_scenario_numbers(over: dict, message: str):
    from tests.sim.conftest import make_scenario

    with pytest.raises(SimError) as e:
        make_scenario(**over)
    assert message in str(e.value) and "\n" not in str(e.value)


# ---- 5. train --resume from a damaged last.pt ------------------------------------------------------------
@pytest.mark.parametrize("content", ["truncated", "random"])
def test_train_resume_from_a_damaged_state(tmp_path: Path, content: str, main_cli):
    import io

    import torch

    from planner.config import dumps, preset

    run = tmp_path / "r"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text(dumps(preset("default")))
    buf = io.BytesIO()
    torch.save({"format": "rnnplan.trainstate/1", "epoch": 1}, buf)
    data = buf.getvalue()[:40] if content == "truncated" else bytes(range(256)) * 16
    (run / "checkpoints" / "last.pt").write_bytes(data)
    before = files(tmp_path)
    line = refused((cli if content == "random" else main_cli)("train", "--resume", "--out", "r", "--quiet",
                                                                cwd=tmp_path))
    assert "last.pt: not a readable training state" in line
    assert files(tmp_path) == before


# ---- train --resume with options that differ from the run's config.json (issue item 6) -------------------
def test_train_resume_refuses_a_changed_option_and_applies_more_epochs(tmp_path: Path, main_cli, monkeypatch):
    """Was: every option given with --resume silently ignored (the saved config.json ran, rc 0). Now a changed
    option that a resume may not change (--train.lr, --preset) is refused by name with both values, the run as it
    was; --train.epochs is applied, printed ('resume: train.epochs 1 -> 2') and saved in config.json."""
    from planner.config import replace_path
    from planner.train import train
    from tests.planner.test_train import tiny

    monkeypatch.setattr("planner.train.EVAL_SCENES", 16)  # a tiny run's evaluation (the resumes run in this process)
    cfg = replace_path(tiny(epochs=1, **{"train.steps_per_epoch": 1, "train.batch_size": 16}), "train.lr", 3e-3)
    train(cfg, tmp_path / "r", progress=False)
    before = files(tmp_path)
    line = refused(main_cli("train", "--resume", "--out", "r", "--quiet", "--train.lr", "1e-3", cwd=tmp_path))
    assert "r/config.json: config differs from the run being resumed: train.lr is 0.001, the run's is 0.003" in line
    line = refused(main_cli("train", "--resume", "--out", "r", "--quiet", "--preset", "paper", "--train.epochs", "2",
                            cwd=tmp_path))
    assert "preset is 'paper', the run's is 'default'" in line and "train.epochs" not in line.split("(")[0]
    assert files(tmp_path) == before
    proc = main_cli("train", "--resume", "--out", "r", "--quiet", "--train.epochs", "2", cwd=tmp_path)
    assert proc.returncode == 0 and proc.stderr == "resume: train.epochs 1 -> 2\n", proc.stderr
    assert json.loads((tmp_path / "r" / "config.json").read_text())["train"]["epochs"] == 2
    assert len((tmp_path / "r" / "metrics.csv").read_text().splitlines()) == 3  # the header, epochs 1 and 2
    line = refused(main_cli("train", "--resume", "--out", "r", "--quiet", "--train.epochs", "1", cwd=tmp_path))
    assert "train.epochs 1 is below the 2 epochs its checkpoints/last.pt holds" in line


# ---- 6. weights that do not fit their config: what differs, in one line ----------------------------------
def test_weights_that_do_not_fit_their_config(tmp_path: Path):
    import torch

    from planner.checkpoint import DEFAULT_CHECKPOINT, mismatch
    from planner.config import PlannerConfig
    from planner.model import PlannerNet

    payload = torch.load(DEFAULT_CHECKPOINT, weights_only=True)
    payload["planner_config"]["model"]["hidden"] *= 2
    torch.save(payload, tmp_path / "bad.pt")
    sc = short_scenario(tmp_path)
    line = refused(cli("episode", "--scenario", sc, "--planner", "rnn", "--checkpoint", "bad.pt", "--out", "o",
                       cwd=tmp_path))
    assert "weights do not match the model in its config (" in line and "of another shape" in line
    assert " vs " in line and not (tmp_path / "o").exists()

    net = PlannerNet(PlannerConfig())
    weights = dict(net.state_dict())
    first = next(iter(weights))
    weights["extra.weight"] = weights.pop(first)
    assert mismatch(net, weights) == f"1 tensor missing: {first}; 1 tensor unexpected: extra.weight"
    assert mismatch(net, net.state_dict()) is None and mismatch(net, None) == "no tensor weights in it"


# ---- determinism: the same command twice, byte-identical records; timings apart --------------------------
def test_the_same_episode_twice_gives_byte_identical_records(tmp_path: Path):
    """The shortest paper scenario, twice as the same command: trajectory.csv, metrics.json (and config.json,
    plans.json) are equal byte for byte; wall-clock figures live in timing.csv / timing.json, which
    load_record merges back by step, so every reader of plan_ms, observe_ms and sumo_ms still finds them."""
    import csv

    import numpy as np

    from sim.loop import TIMING_COLUMNS
    from sim.record import compute_metrics, load_record, write_json

    for out in ("A", "B"):
        proc = cli("episode", "--scenario", "red_light_stop", "--planner", "rnn", "--out", out, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
    a, b = tmp_path / "A", tmp_path / "B"
    for name in ("trajectory.csv", "metrics.json", "config.json", "plans.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    # item 9: the record folder has a mkdir's mode (was 0700), fcd.xml names itself, not a deleted temp folder
    import os

    mask = os.umask(0o022)
    os.umask(mask)
    assert a.stat().st_mode & 0o777 == 0o777 & ~mask
    assert '<fcd-output value="fcd.xml"/>' in (a / "fcd.xml").read_text()[:4000]
    with open(a / "trajectory.csv") as f:
        header = next(csv.reader(f))
    assert not set(TIMING_COLUMNS) & set(header) and "loop_wall_s" not in (a / "config.json").read_text()
    timing = json.loads((a / "timing.json").read_text())
    assert timing["plan_ms_p50"] > 0 and timing["loop_wall_s"] > 0
    assert "plan_ms_p50" not in json.loads((a / "metrics.json").read_text())

    rows, meta, _ = load_record(a)
    with open(a / "timing.csv") as f:
        t = list(csv.DictReader(f))
    assert [r["step"] for r in t] == [str(int(s)) for s in rows["step"]]
    assert np.array_equal(rows["plan_ms"], [float(r["plan_ms"]) for r in t], equal_nan=True)
    write_json(tmp_path / "again.json", compute_metrics(rows, meta))  # metrics.json is the record's, exactly
    assert (tmp_path / "again.json").read_bytes() == (a / "metrics.json").read_bytes()

    # a record from before timing.csv (timings in trajectory.csv) loads alike; one without timings has NaN
    with open(a / "trajectory.csv") as f:
        traj = list(csv.DictReader(f))
    with open(a / "trajectory.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=header + list(TIMING_COLUMNS))
        w.writeheader()
        w.writerows({**r, **{c: s[c] for c in TIMING_COLUMNS}} for r, s in zip(traj, t))
    (a / "timing.csv").rename(tmp_path / "timing.csv")
    old, _, _ = load_record(a)
    assert all(np.array_equal(old[c], rows[c], equal_nan=True) for c in TIMING_COLUMNS)
    assert np.isnan(load_record(b.parent / "B")[0]["plan_ms"]).sum() == np.isnan(rows["plan_ms"]).sum()
    (b / "timing.csv").write_text((tmp_path / "timing.csv").read_text().rsplit("\n", 2)[0] + "\n")
    with pytest.raises(SimError, match="timing.csv: its 100 steps are not trajectory.csv's 101"):
        load_record(b)
    (b / "timing.csv").unlink()
    assert np.isnan(load_record(b)[0]["plan_ms"]).all()


# ---- 9. the smaller ones ---------------------------------------------------------------------------------
def test_an_episode_that_starts_at_its_routes_end_is_refused(tmp_path: Path, main_cli):
    """Was: one step, 'plan p50 nan ms', success false yet score 100 at distance 0."""
    data = json.loads((SCENARIO_DIR / "follow_lane.json").read_text())
    from sim.network import load_network
    from sim.scenario import load_scenario

    sc = load_scenario(SCENARIO_DIR / "follow_lane.json")
    last = sc.route[-1]
    lane = load_network(sc.network).route([last], sc.target_lane)
    data.update(route=[last], ego={**data["ego"], "pos": lane.length - 1.0}, objects=[], time_limit=SHORT)
    (tmp_path / "end.json").write_text(json.dumps(data))
    line = refused(main_cli("episode", "--scenario", "end.json", "--planner", "rnn", "--out", "o", cwd=tmp_path))
    assert "the ego's front starts at" in line and f"route ({last})" in line and "nothing to drive" in line
    assert not (tmp_path / "o").exists() and not list(tmp_path.glob(".o.*"))


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_record_folders_get_a_mkdirs_mode(tmp_path: Path, mask: int):
    import os

    from sim.record import atomic_dir

    old = os.umask(mask)
    try:
        with atomic_dir(tmp_path / "run") as tmp:
            (tmp / "x").write_text("x")
    finally:
        os.umask(old)
    assert (tmp_path / "run").stat().st_mode & 0o777 == 0o777 & ~mask


# ---- 5. sumolib missing, Ctrl-C while the workers start ---------------------------------------------------
def test_sumolib_missing_is_one_error_line(tmp_path: Path):
    """Was: a ModuleNotFoundError traceback, rc 1. ``sys.modules['sumolib'] = None`` makes its import fail
    as a missing package's would."""
    code = ("import sys; sys.modules['sumolib'] = None; from sim.cli import main; "
            "sys.exit(main(['episode', '--scenario', 'follow_lane', '--planner', 'lattice', '--out', 'o']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=300,
                          env={**__import__("os").environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    line = refused(proc)
    assert "sumolib is missing" in line and "pip install sumolib" in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("name", ["sumolib", "libsumo", "traci"])
def test_a_missing_sumo_package_is_a_sim_error(monkeypatch, name: str):
    from sim.sumo import module

    monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(SimError, match=f"{name} is missing.*pip install {name}") as e:
        module(name)
    assert "\n" not in str(e.value)


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _workers(pid: int) -> list[int]:
    return [c for c in _children(pid) if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads /proc for the worker processes")
@pytest.mark.parametrize("when", ["workers_start", "tasks_run"])
def test_ctrl_c_while_workers_start(tmp_path: Path, when: str):
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) once the 2 workers exist and are
    still importing torch, or once their tasks run: exit 130, one 'error: interrupted' line, no worker's
    KeyboardInterrupt traceback, no rnnplan-task-* (nor any) folder left in the temp dir, no worker left.
    Was: a worker's traceback and an empty rnnplan-task-* folder."""
    import os
    import signal
    import time

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "sim.cli", "evaluate", "--suite", "paper", "--planners",
                             "lattice", "--workers", "2", "--out", str(tmp_path / "ev")],
                            cwd=Path(__file__).resolve().parents[2], env={**os.environ, "TMPDIR": str(tmp)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            # as a terminal starts it: a suite run in the background (`pytest &`) would hand the
                            # driver SIGINT ignored, and Python keeps an inherited SIG_IGN
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            workers = _workers(proc.pid)
            if len(workers) == 2 and (when == "workers_start" or list(tmp.glob("rnnplan-batch-*/rnnplan-task-*"))):
                break
            time.sleep(0.05)
        assert proc.poll() is None and len(workers) == 2, "the workers did not start"
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip() and "ep/s" not in ln and "%|" not in ln]
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert lines == ["error: interrupted"], err
    time.sleep(0.2)
    assert not [w for w in workers if Path(f"/proc/{w}").exists()], "a worker outlived the batch"
    assert list(tmp.iterdir()) == [], list(tmp.iterdir())
    done = list((tmp_path / "ev").glob("episodes/*/*/*/metrics.json"))
    assert when == "tasks_run" or not done  # nothing finished, so nothing recorded; --resume runs them all
