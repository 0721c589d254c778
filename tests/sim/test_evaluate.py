"""Batch evaluation for real: parallel workers, resume, failures recorded, Ray identical to local."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from sim.errors import SimError
from sim.evaluate import BatchOptions, EpisodeSpec, evaluate, episode_dir
from sim.scenario import NETWORK_DIR

# columns that are wall-clock timings, the only ones allowed to differ between two runs
TIMING = {"plan_ms", "observe_ms", "sumo_ms"}


def _scenario(tmp: Path, name: str, **over) -> str:
    data = {"name": name, "network": str(NETWORK_DIR / "straight.net.xml"), "route": ["S0", "S1"],
            "target_lane": 1, "ego": {"lane": 1, "pos": 20.0, "v0": 5.0, "h0_deg": 0.0}, "vd": 5.0,
            "objects": [{"edge": "S0", "lane": 1, "pos": 45.0}], "time_limit": 1.5,
            "criterion": {"kind": "follow_lane", "after": 0.5}}
    data.update(over)
    p = tmp / f"{name}.json"
    p.write_text(json.dumps(data))
    return str(p)


def _specs(tmp: Path) -> list[EpisodeSpec]:
    return [EpisodeSpec(group="t", name="a", seed=0, scenario=_scenario(tmp, "a")),
            EpisodeSpec(group="t", name="b", seed=1, scenario=_scenario(tmp, "b", vd=8.0))]


def _trajectory(d: Path) -> list[dict]:
    with open(d / "trajectory.csv") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


def test_parallel_batch_resume_and_failures(tmp_path: Path):
    specs = _specs(tmp_path)
    # a scenario SUMO cannot set up (object past the lane's end) is recorded, the batch goes on
    specs.append(EpisodeSpec(group="t", name="bad", seed=2,
                             scenario=_scenario(tmp_path, "bad", objects=[{"edge": "S0", "lane": 1, "pos": 1e4}])))
    out = tmp_path / "eval"
    s = evaluate(specs, ["rnn", "sumo"], out, workers=2, progress=False, log=lambda m: None)
    for p in ("rnn", "sumo"):
        assert (episode_dir(out, p, specs[0]) / "metrics.json").is_file()
        err = json.loads((episode_dir(out, p, specs[2]) / "error.json").read_text())
        assert err["kind"] in ("setup_error", "crash") and err["reason"]
        assert s["planners"][p]["episodes"] == 2 and s["planners"][p]["errors"] == 1
    for f in ("batch.json", "summary.json", "episodes.csv", "report.md", "report.html"):
        assert (out / f).stat().st_size > 0
    with open(out / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6 and {r["planner"] for r in rows} == {"rnn", "sumo"}

    # without --resume an existing batch is never overwritten; with a different batch resume refuses
    with pytest.raises(SimError, match="already holds results"):
        evaluate(specs, ["rnn", "sumo"], out, progress=False, log=lambda m: None)
    with pytest.raises(SimError, match="same batch"):
        evaluate(specs, ["rnn"], out, resume=True, progress=False, log=lambda m: None)

    # a killed batch: one episode missing and a half-written leftover; resume runs exactly that one
    keep = episode_dir(out, "rnn", specs[1])
    before = _trajectory(keep)
    done = episode_dir(out, "sumo", specs[0])
    stamp = (done / "metrics.json").stat().st_mtime_ns
    import shutil
    shutil.rmtree(keep)
    (keep.parent / ".b.x.tmp").mkdir()
    logs = []
    s2 = evaluate(specs, ["rnn", "sumo"], out, resume=True, progress=False, log=logs.append)
    assert "3 of 6 episodes already done" in logs[0]  # the two setup errors run again, and fail again:
    assert "2 of the episodes run again failed to set up again" in logs[-1]
    assert s2["repaired"] == 0
    assert (done / "metrics.json").stat().st_mtime_ns == stamp  # not run twice
    assert _trajectory(keep) == before  # the same numbers again
    assert not list(keep.parent.glob(".*.tmp"))
    assert s2["planners"]["rnn"]["episodes"] == 2

    # a planner added on resume runs its episodes only; one left out is refused, naming it
    logs = []
    s3 = evaluate(specs, ["rnn", "lattice", "sumo"], out, resume=True, progress=False, log=logs.append)
    assert "adding planners to the batch: lattice" in logs[0] and "4 of 9 episodes already done" in logs[1]
    assert (done / "metrics.json").stat().st_mtime_ns == stamp
    assert (episode_dir(out, "lattice", specs[0]) / "metrics.json").is_file()
    assert json.loads((out / "batch.json").read_text())["planners"] == ["rnn", "lattice", "sumo"]
    assert s3["planners"]["lattice"]["episodes"] == 2
    with pytest.raises(SimError, match="missing: lattice"):
        evaluate(specs, ["rnn", "sumo"], out, resume=True, progress=False, log=lambda m: None)
    with pytest.raises(SimError, match="episodes or options differ"):
        evaluate(specs[:2], ["rnn", "lattice", "sumo"], out, resume=True, progress=False, log=lambda m: None)
    with pytest.raises(SimError, match="episodes or options differ"):
        evaluate(specs, ["rnn", "lattice", "sumo"], out, BatchOptions(time_limit=9.0), resume=True,
                 progress=False, log=lambda m: None)
    logs = []
    evaluate(specs, ["sumo", "rnn", "lattice"], out, resume=True, progress=False, log=logs.append)
    assert logs[0] == "planners reordered" and "6 of 9 episodes already done" in logs[1]  # 3 setup errors again
    assert json.loads((out / "batch.json").read_text())["planners"] == ["sumo", "rnn", "lattice"]
    batch = (out / "batch.json").read_text()
    (out / "batch.json").write_text("[1, 2]")
    with pytest.raises(SimError, match="not a batch"):
        evaluate(specs, ["sumo", "rnn", "lattice"], out, resume=True, progress=False, log=lambda m: None)
    (out / "batch.json").write_bytes(b"\xff\xfe")
    with pytest.raises(SimError, match="not a readable batch"):
        evaluate(specs, ["sumo", "rnn", "lattice"], out, resume=True, progress=False, log=lambda m: None)
    (out / "batch.json").write_text(batch)


def test_resume_repairs_damaged_records_and_setup_errors(tmp_path: Path):
    from sim.evaluate import recorded

    specs = _specs(tmp_path)
    out = tmp_path / "eval"
    evaluate(specs, ["lattice"], out, progress=False, log=lambda m: None)
    a, b = (episode_dir(out, "lattice", s) for s in specs)
    before = _trajectory(a)
    assert recorded(a) is None and recorded(b) is None

    # what resume must not keep: a row cut short, whole rows missing, a missing or damaged metrics.json,
    # an unreadable config.json, an empty folder, an unreadable error.json, a setup error
    ref = {f.name: f.read_bytes() for f in a.iterdir()}
    text = ref["trajectory.csv"].decode()
    damage = {"trajectory.csv": [text[: len(text) // 2], "".join(text.splitlines(True)[:-2])],
              "metrics.json": [None, "{"], "config.json": [b"\xff"]}
    for name, versions in damage.items():
        for v in versions:
            if v is None:
                (a / name).unlink()
            else:
                (a / name).write_bytes(v if isinstance(v, bytes) else v.encode())
            assert recorded(a), (name, v)
            (a / name).write_bytes(ref[name])
    assert recorded(a) is None
    empty = tmp_path / "empty"
    empty.mkdir()
    assert recorded(empty) == "an empty folder" and recorded(tmp_path / "none") == ""

    # a truncated trajectory.csv and a setup error (SUMO was missing then) are run again, counted as repaired
    (a / "trajectory.csv").write_text(text[: len(text) // 2])
    for f in b.iterdir():
        f.unlink()
    (b / "error.json").write_text(json.dumps({"kind": "setup_error", "reason": "SUMO not found"}))
    logs = []
    s = evaluate(specs, ["lattice"], out, resume=True, progress=False, log=logs.append)
    assert any(m.startswith("running 2 recorded episodes again") and "trajectory.csv" in m for m in logs), logs
    assert s["repaired"] == 2 and len(s["repaired_runs"]) == 2
    assert s["planners"]["lattice"]["episodes"] == 2 and s["planners"]["lattice"]["errors"] == 0
    assert _trajectory(a) == before and (b / "metrics.json").is_file() and not (b / "error.json").exists()
    assert json.loads((out / "summary.json").read_text())["repaired"] == 2

    # a failure that would happen again (a crash) is kept; nothing to repair then
    for f in b.iterdir():
        f.unlink()
    (b / "error.json").write_text(json.dumps({"kind": "crash", "reason": "a planner bug"}))
    s = evaluate(specs, ["lattice"], out, resume=True, progress=False, log=lambda m: None)
    assert s["repaired"] == 0 and s["planners"]["lattice"]["errors"] == 1
    assert json.loads((b / "error.json").read_text())["reason"] == "a planner bug"


def test_ray_executor_matches_local(tmp_path: Path):
    ray = pytest.importorskip("ray", reason="the [test] extra installs ray; CI always has it")
    specs = _specs(tmp_path)[:1]
    local, remote = tmp_path / "local", tmp_path / "ray"
    evaluate(specs, ["rnn"], local, progress=False, log=lambda m: None)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        evaluate(specs, ["rnn"], remote, executor="ray", progress=False, log=lambda m: None)
    finally:
        ray.shutdown()
    a, b = episode_dir(local, "rnn", specs[0]), episode_dir(remote, "rnn", specs[0])
    assert _trajectory(a) == _trajectory(b)
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    assert ma["passed"] == mb["passed"] and ma["cte_mean"] == mb["cte_mean"]


def test_bad_batches_are_clean_errors(tmp_path: Path):
    specs = _specs(tmp_path)[:1]
    with pytest.raises(SimError, match="unknown planner"):
        evaluate(specs, ["nope"], tmp_path / "x", progress=False)
    with pytest.raises(SimError, match="unknown ablation"):
        evaluate(specs, ["lattice[nope]"], tmp_path / "x", progress=False)
    with pytest.raises(SimError, match="variant"):
        evaluate(specs, ["rnn@paper"], tmp_path / "x", progress=False)
    with pytest.raises(SimError, match="workers"):
        evaluate(specs, ["rnn"], tmp_path / "x", workers=0, progress=False)
    assert not (tmp_path / "x").exists()  # nothing written for a rejected batch


def test_cli_evaluate_random_episodes_resume_and_report(tmp_path: Path, capsys):
    from sim.cli import main

    out = tmp_path / "cli"
    args = ["evaluate", "--net", str(NETWORK_DIR / "junction.net.xml"), "--episodes", "2", "--time-limit", "1",
            "--warmup", "5", "--planners", "rnn,lattice", "--out", str(out)]
    assert main(args) == 0
    s = json.loads((out / "summary.json").read_text())
    assert set(s["planners"]) == {"rnn", "lattice"} and s["episodes"] == 2
    assert s["groups"]["junction"]["rnn"]["episodes"] == 2
    assert main(args) == 2 and "already holds results" in capsys.readouterr().err   # nothing overwritten
    assert main(args + ["--resume"]) == 0                                            # all done: no episode runs
    (out / "summary.json").unlink()
    assert main(["report", str(out), "--no-gifs"]) == 0
    assert json.loads((out / "summary.json").read_text())["planners"]["rnn"] == s["planners"]["rnn"]


def _dies_on_b(spec, planner_name, options):
    """A task function whose worker process dies outright on episode b (as a SUMO segfault would)."""
    import os
    import time

    if spec.name == "b":
        os._exit(1)
    time.sleep(0.5)
    return {"files": {}, "error": None, "name": spec.name}


def test_a_dead_worker_leaves_its_tasks_pending_not_failed(tmp_path: Path):
    from sim.evaluate import _local_results

    specs = [EpisodeSpec(group="t", name=n, seed=0, scenario="x") for n in ("a", "b", "c", "d")]
    got = list(_local_results([(s, "rnn") for s in specs], BatchOptions(), 2, fn=_dies_on_b))
    assert len(got) == 4
    lost = [t[0].name for t, r in got if r is None]
    assert "b" in lost                                       # never recorded as a failure ...
    assert all(r is None or r.get("name") == t[0].name for t, r in got)
    assert not any(r is not None and r["error"] for _, r in got)   # ... nor anything else as one


def test_ablations_change_the_planners_config():
    """A cost ablation changes the planner's config, an observation one the rules it is observed with
    (its ``observe``, which the loop applies), and neither the other."""
    from sim.observe import ObserveConfig
    from sim.planners import make_planner

    rnn = make_planner("rnn")
    assert rnn.observe == ObserveConfig() and (rnn.observe.blocked_decel, rnn.observe.center_smoothing) == (2.0, 5.0)
    capless = make_planner("rnn[no_blocked_cap]")
    assert capless.observe == ObserveConfig(blocked_decel=0.0) and capless.cfg == rnn.cfg
    assert make_planner("rnn[no_smoothing]").observe == ObserveConfig(center_smoothing=0.0)
    assert make_planner("default[no_smoothing]").observe.center_smoothing == 0.0
    assert make_planner("sumo").observe == ObserveConfig()
    lat = make_planner("lattice[midpoint_cte]")
    assert lat.cfg.cost.cte == "midpoint" and lat.observe == ObserveConfig()
    assert make_planner("optimizer[no_t_weight]").cfg.cost.time_weighting is False
    assert make_planner("default[no_t_weight]").modes.cfg.cost.time_weighting is False  # the ablation judges
