"""Tier 3: the planner commands of the CLI, for real, through the installed entry point."""

import json
import subprocess
import sys

import pytest

from planner.checkpoint import save_planner
from planner.config import PlannerConfig
from planner.model import PlannerNet


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "sim.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def one_error_line(proc):
    assert proc.returncode == 2, proc.stderr
    lines = [l for l in proc.stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


def test_unknown_preset(tmp_path):
    assert "unknown preset 'nope'" in one_error_line(run("train", "--preset", "nope", "--out", str(tmp_path / "r")))
    assert not (tmp_path / "r").exists()


def test_out_of_range_option(tmp_path):
    line = one_error_line(run("train", "--train.lr", "-1", "--out", str(tmp_path / "r")))
    assert "train.lr" in line and not (tmp_path / "r").exists()


@pytest.mark.parametrize("content", [b"garbage", b""])
def test_corrupt_checkpoint(tmp_path, content):
    p = tmp_path / "bad.pt"
    p.write_bytes(content)
    assert "not a readable checkpoint" in one_error_line(run("optimize", "--checkpoint", str(p)))


@pytest.mark.parametrize("command", ["openloop", "compile"])
def test_missing_checkpoint(tmp_path, command):
    args = ("--count", "5") if command == "openloop" else ()
    assert "no such checkpoint" in one_error_line(run(command, *args, "--checkpoint", str(tmp_path / "x.pt")))


def test_bad_count_rejected_by_argparse():
    p = run("openloop", "--count", "0")
    assert p.returncode == 2 and "must be > 0" in p.stderr and "Traceback" not in p.stderr


def test_openloop_takes_the_scene_distribution_from_synthetic_options():
    p = run("openloop", "--count", "6", "--ref-iters", "3", "--synthetic.p_close", "1", "--synthetic.lanes_max", "2")
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert r["synthetic"] == {"p_close": 1.0, "lanes_max": 2} and r["count"] == 6
    assert "synthetic.p_close=1.5 must be in [0, 1]" in one_error_line(run("openloop", "--synthetic.p_close", "1.5"))


def test_train_resume_cli_and_optimize(tmp_path):
    out = tmp_path / "run"
    # eager: the compiled step has its own test (test_model.py), and compiling costs ~30 s per process
    common = ["--out", str(out), "--quiet", "--train.epochs", "2", "--train.steps_per_epoch", "2",
              "--train.batch_size", "32", "--planner.model.hidden", "16",
              "--train.compile", "false"]
    p = run("train", *common)
    assert p.returncode == 0, p.stderr
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["train"]["epochs"] == 2 and cfg["planner"]["model"]["hidden"] == 16 and cfg["preset"] == "default"
    assert "already holds" in one_error_line(run("train", *common))
    p = run("train", "--out", str(out), "--resume", "--quiet")
    assert p.returncode == 0, p.stderr
    for extra in (["--mode", "controls"], ["--mode", "finetune"], ["--continuation", "--lattice-start"],
                  ["--continuation", "--mixed"]):
        p = run("optimize", "--checkpoint", str(out / "model.pt"), *extra, "--iterations", "5")
        assert p.returncode == 0, p.stderr
        r = json.loads(p.stdout)
        assert r["optimized_cost"] <= r["network_cost"] + 1e-6


def test_conflicting_optimize_options_are_one_error_line():
    line = one_error_line(run("optimize", "--mode", "finetune", "--lattice-start"))
    assert "--mode controls" in line
    line = one_error_line(run("optimize", "--method", "lbfgs", "--continuation"))
    assert "--method newton or pnewton" in line
    for extra in (["--method", "lbfgs"], ["--method", "pnewton"], ["--lattice-start"]):
        line = one_error_line(run("optimize", "--mixed", *extra))
        assert "--mixed sets its own starts" in line


def test_scene_file_input_errors(tmp_path):
    net = PlannerNet(PlannerConfig())
    save_planner(net, tmp_path / "m.pt")
    (tmp_path / "s.pt").write_text("not a scene")
    line = one_error_line(run("optimize", "--checkpoint", str(tmp_path / "m.pt"), "--scene", str(tmp_path / "s.pt")))
    assert "scene file" in line


def test_non_finite_and_wrong_shape_scene_files(tmp_path):
    import torch

    from planner.scene import FORMAT, Scene
    net = PlannerNet(PlannerConfig())
    save_planner(net, tmp_path / "m.pt")
    good = Scene.from_polylines([5, 0, 5], [[0, 0], [50, 0]], [[0, 2], [50, 2]], [[0, -2], [50, -2]], [])
    t = {k: v.clone() for k, v in good.tensors().items()}
    t["centerline"][0, 3, 0] = float("nan")
    torch.save({"format": FORMAT, "meta": {}, "digest": "x", **t}, tmp_path / "nan.pt")
    line = one_error_line(run("optimize", "--checkpoint", str(tmp_path / "m.pt"), "--scene", str(tmp_path / "nan.pt")))
    assert "centerline has non-finite values" in line
    t = {k: v.clone() for k, v in good.tensors().items()}
    t["objects"] = torch.zeros(1, 20, 3)
    torch.save({"format": FORMAT, "meta": {}, "digest": "x", **t}, tmp_path / "shape.pt")
    line = one_error_line(run("optimize", "--checkpoint", str(tmp_path / "m.pt"), "--scene", str(tmp_path / "shape.pt")))
    assert "objects must be" in line


def test_bench_quick_prints_every_issue_figure():
    """`rnnplan bench --quick`, for real (SUMO loop, compiled or traced plan, training, optimiser, scenes):
    one JSON object with every key the issues name, all finite and positive where they are rates."""
    p = run("bench", "--quick")
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(p.stdout)
    keys = ("plan_ms_p50", "plan_ms_p99", "plan_batch256_scenes_per_s", "train_rollouts_per_s", "opt_iters_to_2pct",
            "opt_ms_to_2pct", "paper_opt_iters_to_converge", "cosim_steps_per_s", "sumo_step_ms_p50",
            "observe_ms_p50", "cosim_plan_ms_p50", "scenes_per_s", "bare_gru_plan_ms_p50", "default_plan_ms_p50",
            "default_plan_ms_p99", "default_blocked_plan_ms_p50", "default_blocked_plan_ms_p99", "default_plan_ratio",
            "default_blocked_plan_ratio", "cosim_default_steps_per_s", "cosim_default_plan_ms_p50")
    for k in keys:
        assert isinstance(res[k], float) and res[k] > 0 and res[k] < float("inf"), (k, res[k])
    assert res["plan_latency_process"] == "fresh" and res["plan_ms_p50"] <= res["plan_ms_p99"]
    try:  # the ONNX graph's batch-1 plan beside it, or a note saying why not
        import onnx, onnxruntime  # noqa: F401
    except ImportError:
        assert "pip install 'rnnplan[onnx]'" in res["onnx_plan_note"] and "onnx_plan_ms_p50" not in res
    else:
        assert 0 < res["onnx_plan_ms_p50"] <= res["onnx_plan_ms_p99"] < float("inf")
    assert res["train_process"] == "fresh" and res["train_rollouts_per_s_eager"] > 0
    for k in ("default_plan_ms", "default_blocked_plan_ms"):
        assert res[f"{k}_p50"] <= res[f"{k}_p99"], k
    assert res["default_plan_ratio"] == pytest.approx(res["default_plan_ms_p50"] / res["bare_gru_plan_ms_p50"])
    assert res["opt_method"] in ("newton", "pnewton", "lbfgs", "newton_cont", "pnewton_cont", "newton_cont_lattice",
                                 "pnewton_cont_lattice", "mixed_cont")


def test_grow_adds_the_reverse_gear_without_changing_the_forward_plan_and_rejects_bad_growth(tmp_path):
    import torch

    from planner.checkpoint import load_planner
    from planner.config import SyntheticConfig
    from planner.synthetic import generate

    torch.manual_seed(3)
    cfg = PlannerConfig()
    src = tmp_path / "one.pt"
    save_planner(PlannerNet(cfg), src)
    out = tmp_path / "geared.pt"
    grow = ("grow", "--checkpoint", str(src), "--out", str(out))
    proc = run(*grow, "--planner.model.hypotheses", "2", "--planner.model.reverse_hypotheses", "1")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == {"checkpoint": str(out), "hypotheses": 2, "reverse_hypotheses": 1,
                                       "reverse_steps": 3, "forward_twin": True}
    one, geared = load_planner(src), load_planner(out)
    scenes, _ = generate(6, 4, cfg, SyntheticConfig())
    with torch.no_grad():
        p = geared.proposals(scenes)
        assert torch.allclose(p[:, 0], one.plan(scenes), atol=1e-6)           # the first hypothesis: the source's plan
        at_speed = scenes.state[:, 0] > 0.5
        assert at_speed.any() and torch.allclose(p[at_speed, 1], p[at_speed, 0], atol=1e-6)   # its copy at speed
    # an existing --out is kept; growth that cannot be: fewer hypotheses, a gear on the only one, other fields
    before = out.read_bytes()
    assert "exists" in one_error_line(run(*grow, "--planner.model.hypotheses", "3"))
    assert out.read_bytes() == before
    bad = tmp_path / "bad.pt"
    assert "reverse_hypotheses" in one_error_line(run("grow", "--checkpoint", str(src), "--out", str(bad),
                                                      "--planner.model.reverse_hypotheses", "1"))
    assert not bad.exists()
    assert "fewer" in one_error_line(run("grow", "--checkpoint", str(out), "--out", str(bad),
                                         "--planner.model.hypotheses", "1", "--planner.model.reverse_hypotheses", "0"))
    assert "no such checkpoint" in one_error_line(run("grow", "--checkpoint", str(tmp_path / "none.pt"),
                                                      "--out", str(bad)))
    assert not bad.exists()
