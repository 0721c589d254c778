"""Tier 3: `rnnplan export --onnx` and `rnnplan episode --planner rnn --runtime onnx`, for real."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim import cli, cli_episode

from .conftest import tiny_checkpoint

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")


def run(*args, env=None):
    return subprocess.run([sys.executable, "-m", "sim.cli", *args], capture_output=True, text=True, timeout=600,
                          env=env)


def one_error_line(proc) -> str:
    assert proc.returncode == 2, proc.stderr
    lines = [l for l in proc.stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


def test_export_writes_a_checked_graph_and_refuses_bad_paths(tmp_path):
    ckpt = tiny_checkpoint(tmp_path / "net.pt")
    out = tmp_path / "net.onnx"
    p = run("export", "--onnx", str(out), "--checkpoint", str(ckpt))
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["path"] == str(out) and out.stat().st_size > 0 and res["max_abs_diff"] <= 1e-4
    assert res["inputs"] == ["state", "centerline", "left", "right", "objects", "object_mask"]
    before = out.read_bytes()
    assert "exists (pass --overwrite" in one_error_line(run("export", "--onnx", str(out), "--checkpoint", str(ckpt)))
    assert out.read_bytes() == before
    assert "does not exist" in one_error_line(run("export", "--onnx", str(tmp_path / "no" / "x.onnx")))
    assert "is a folder" in one_error_line(run("export", "--onnx", str(tmp_path)))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    line = one_error_line(run("export", "--onnx", str(tmp_path / "b.onnx"), "--checkpoint", str(bad)))
    assert "not a readable checkpoint" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.pt", "net.onnx", "net.pt"]  # nothing half-written


def short_follow_lane(tmp_path: Path) -> Path:
    sc = json.loads((Path(cli_episode.__file__).parent / "scenarios" / "follow_lane.json").read_text())
    sc.update(time_limit=3.0, criterion={"kind": "follow_lane", "after": 0.5})
    path = tmp_path / "short.json"
    path.write_text(json.dumps(sc))
    return path


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """An empty $RNNPLAN_CACHE for the module: the shipped network's graph is exported into it once."""
    mp = pytest.MonkeyPatch()
    path = tmp_path_factory.mktemp("cache")
    mp.setenv("RNNPLAN_CACHE", str(path))
    yield path
    mp.undo()


def test_episode_plans_through_onnxruntime_and_records_it(tmp_path, cache, capsys):
    """The shipped network on a 3 s follow_lane through onnxruntime (its graph exported into the cache)."""
    out = tmp_path / "run"
    assert cli.main(["episode", "--scenario", str(short_follow_lane(tmp_path)), "--planner", "rnn",
                     "--runtime", "onnx", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["passed"] and not m["collision"] and not m["offroad"] and m["steps"] == 31
    config = json.loads((out / "config.json").read_text())
    assert config["plan_runtime"] == "onnx" and config["planner"] == "rnn"
    assert len(list((cache / "onnx").glob("plan_*.onnx"))) == 1
    assert "PASS" in capsys.readouterr().out


def test_evaluate_runs_the_rnn_planners_through_onnxruntime(tmp_path, cache):
    out = tmp_path / "eval"
    assert cli.main(["evaluate", "--scenarios", str(short_follow_lane(tmp_path)), "--planners", "rnn,lattice",
                     "--runtime", "onnx", "--workers", "1", "--out", str(out)]) == 0
    runtimes = {p: json.loads(next((out / "episodes" / p).glob("*/*/config.json")).read_text())["plan_runtime"]
                for p in ("rnn", "lattice")}
    assert runtimes == {"rnn": "onnx", "lattice": "eager"}  # the other planners keep their own
    assert json.loads((out / "batch.json").read_text())["options"]["runtime"] == "onnx"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["planners"]["rnn"]["successes"] == 1


def test_runtime_onnx_is_for_rnn_and_needs_onnxruntime(tmp_path, monkeypatch, capsys):
    scen = str(short_follow_lane(tmp_path))
    out = tmp_path / "run"
    assert cli.main(["episode", "--scenario", scen, "--planner", "lattice", "--runtime", "onnx",
                     "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "applies to planner rnn, not 'lattice'" in err[0]
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    for argv in (["episode", "--scenario", scen, "--planner", "rnn", "--runtime", "onnx", "--out", str(out)],
                 ["export", "--onnx", str(tmp_path / "x.onnx")]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and "pip install 'rnnplan[onnx]'" in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["short.json"]
