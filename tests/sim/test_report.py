"""The evaluation report rebuilt from real episode records (real SUMO, the shipped planner).

A tiny evaluate folder: two 2 s episodes on the straight road run by ``rnn``
(one passes: it makes progress; one cannot reach its desired speed in time), the passing one
copied under a second planner name whose other episode failed with a crash,
and a setup error (left out of the rates). batch.json also lists one run that
has no record yet.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

from sim import report
from sim.animate import frame_steps, plan_lookup
from sim.cli_episode import make_planner, run_one
from sim.errors import SimError
from sim.metrics import wilson_ci
from tests.sim.conftest import make_scenario


def _error(d: Path, kind: str, reason: str) -> None:
    d.mkdir(parents=True)
    (d / "error.json").write_text(json.dumps({"kind": kind, "reason": reason}))


@pytest.fixture(scope="module")
def records(tmp_path_factory) -> tuple[Path, dict]:
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("eval")
    eps = d / "episodes"
    planner = make_planner("rnn")
    metrics = {}
    for sc in (make_scenario(name="steady", time_limit=2.0, criterion={"kind": "progress"}),  # ~10 m >= 5 m
               make_scenario(name="faster", time_limit=2.0, vd=10.0)):  # |v - vd| <= 0.5 m/s after 0.5 s: fails
        metrics[sc.name] = run_one(sc, planner, eps / "rnn" / "paper" / sc.name, plot=False)
    assert metrics["steady"]["passed"] and not metrics["faster"]["passed"]
    shutil.copytree(eps / "rnn" / "paper" / "steady", eps / "lattice" / "paper" / "steady")
    cfg = eps / "lattice" / "paper" / "steady" / "config.json"
    cfg.write_text(json.dumps({**json.loads(cfg.read_text()), "planner": "lattice"}))
    _error(eps / "lattice" / "paper" / "faster", "crash", "RuntimeError: boom")
    _error(eps / "rnn" / "straight" / "000", "setup_error", "cannot insert the ego")
    (d / "batch.json").write_text(json.dumps({
        "planners": ["rnn", "lattice"], "options": {"seed": 0},
        "episodes": [{"id": "paper/steady", "group": "paper"}, {"id": "paper/faster", "group": "paper"},
                     {"id": "straight/000", "group": "straight"}]}))
    return d, metrics


@pytest.fixture(scope="module")
def built(records) -> tuple[Path, dict, dict]:
    d, metrics = records
    return d, metrics, report.build_report(d)


def _same(a: dict, b: dict) -> bool:
    """Equal summaries but for when they were built (the same records give the same plan latencies)."""
    def strip(s: dict) -> dict:
        return {**s, "timing": {k: v for k, v in s["timing"].items() if k != "generated"}}
    return strip(a) == strip(b)


def test_report_writes_every_file_atomically(built):
    d, _, summary = built
    for f in ("summary.json", "episodes.csv", "report.md", "report.html"):
        assert (d / f).stat().st_size > 0
    assert json.loads((d / "summary.json").read_text()) == summary
    figs = sorted(p.name for p in (d / "figures").iterdir())
    assert "scores.png" in figs and "latency.png" in figs and "failures.png" in figs
    assert sum(f.startswith("worst_") for f in figs) == 3  # rnn: 2 finished, lattice: 1
    assert sorted(f for f in figs if f.endswith(".gif")) == [  # rnn's paper episodes + lattice's worst
        "replay_lattice_paper_steady.gif", "replay_rnn_paper_faster.gif", "replay_rnn_paper_steady.gif"]
    assert [p.name for p in d.rglob(".*")] == []  # no temporary files left behind


def test_summary_counts_rates_and_errors(built):
    _, m, s = built
    rnn, lat = s["planners"]["rnn"], s["planners"]["lattice"]
    assert list(s["planners"]) == ["rnn", "lattice"]
    # rnn: 2 finished (1 passed), the setup error listed but not counted
    counts = ("episodes", "finished", "successes", "errors", "uncounted_errors")
    assert tuple(rnn[k] for k in counts) == (2, 2, 1, 1, 1)
    assert rnn["success_rate"] == 0.5 and rnn["success_rate_ci"] == pytest.approx(list(wilson_ci(1, 2)))
    assert rnn["failure_causes"] == {"follow_lane.max_speed_error_after": 1}
    assert rnn["collision_rate"] == 0.0 and rnn["offroad_rate"] == 0.0
    assert rnn["score"] == pytest.approx((m["steady"]["score"] + m["faster"]["score"]) / 2)
    assert rnn["progress_m_mean"] == pytest.approx((m["steady"]["progress_m"] + m["faster"]["progress_m"]) / 2)
    assert "plan_ms_p50" not in rnn  # wall-clock figures live in the timing section only
    assert 0 < s["timing"]["planners"]["rnn"]["plan_ms_p50"] <= s["timing"]["planners"]["rnn"]["plan_ms_p95"]
    assert set(s["timing"]) == {"generated", "planners"} and "generated" not in s
    # lattice: the crash counts as a failed episode scoring 0
    assert (lat["episodes"], lat["finished"], lat["successes"], lat["errors"]) == (2, 1, 1, 1)
    assert lat["success_rate"] == 0.5 and lat["failure_causes"] == {"error:crash": 1}
    assert lat["score"] == pytest.approx(m["steady"]["score"] / 2)
    assert lat["collision_rate_ci"] == pytest.approx(list(wilson_ci(0, 1)))
    assert s["suite"]["paper"]["steady"]["lattice"]["passed"] is True
    assert s["suite"]["paper"]["faster"]["lattice"]["error"] == "crash"
    assert s["suite"]["paper"]["faster"]["rnn"]["score"] == pytest.approx(m["faster"]["score"])
    assert s["groups"]["straight"]["rnn"]["episodes"] == 0 and "lattice" not in s["groups"]["straight"]
    assert (s["episodes"], s["runs"], s["pending_runs"]) == (3, 5, ["lattice/straight/000"])


def test_episodes_csv_has_one_row_per_episode_and_planner(built):
    d, m, _ = built
    with open(d / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == report.CSV_COLUMNS
    assert [(r["planner"], r["group"], r["episode"]) for r in rows] == [
        ("rnn", "paper", "steady"), ("rnn", "paper", "faster"), ("rnn", "straight", "000"),
        ("lattice", "paper", "steady"), ("lattice", "paper", "faster")]
    by = {(r["planner"], r["episode"]): r for r in rows}
    faster = by["rnn", "faster"]
    assert faster["passed"] == "False" and faster["reason"] == "time_limit" and faster["error"] == ""
    assert float(faster["score"]) == pytest.approx(m["faster"]["score"], rel=1e-5)
    assert float(faster["cte_mean"]) == pytest.approx(m["faster"]["cte_mean"], rel=1e-5, abs=1e-9)
    assert by["lattice", "faster"]["error"] == "crash" and by["lattice", "faster"]["score"] == ""
    assert by["rnn", "000"]["error"] == "setup_error" and by["rnn", "000"]["cause"] == "error:setup_error"


def test_html_is_self_contained_and_md_links_figures(built):
    d, _, _ = built
    page = (d / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 6 and page.count("data:image/gif;base64,") == 3
    assert "figures/" not in page and "http" not in page and "<script" not in page
    assert "Paper suite" in page and "error:crash" in page
    md = (d / "report.md").read_text()
    linked = [line.split("](")[1].rstrip(")") for line in md.splitlines() if line.startswith("![")]
    assert linked and all((d / p).is_file() for p in linked)
    assert "| rnn | 2 | 50.0% [" in md


def test_gif_is_small_and_has_one_frame_per_third_step(built):
    from PIL import Image

    d, m, _ = built
    gif = d / "figures" / "replay_rnn_paper_steady.gif"
    with Image.open(gif) as im:
        assert im.n_frames == len(frame_steps(m["steady"]["steps"])) == 8  # rows 0, 3, ..., 18 and the last
    assert gif.stat().st_size < 100_000


def test_rebuild_from_records_alone(built, tmp_path):
    d, _, first = built
    copy = tmp_path / "copy"
    shutil.copytree(d / "episodes", copy / "episodes")
    shutil.copy(d / "batch.json", copy)
    for mj in copy.rglob("metrics.json"):  # metrics.json is never trusted ...
        mj.write_text(json.dumps({**json.loads(mj.read_text()), "passed": False, "score": -1.0}))
    assert _same(report.build_report(copy, gifs=False), first)
    for mj in copy.rglob("metrics.json"):  # ... nor needed
        mj.unlink()
    again = report.build_report(copy, gifs=False)
    assert _same(again, first)
    assert (copy / "episodes.csv").read_text() == (d / "episodes.csv").read_text()


def test_missing_or_empty_dir_is_one_clear_error(tmp_path):
    with pytest.raises(SimError, match="no such folder"):
        report.build_report(tmp_path / "nope")
    (tmp_path / "episodes" / "rnn" / "paper").mkdir(parents=True)
    with pytest.raises(SimError, match="no episodes in"):
        report.build_report(tmp_path)
    assert not (tmp_path / "summary.json").exists()
    p = argparse.ArgumentParser()
    report.register(p.add_subparsers(dest="cmd"))
    args = p.parse_args(["report", str(tmp_path / "nope")])
    with pytest.raises(SimError) as e:
        args.func(args)
    assert "\n" not in str(e.value)


def test_cli_rebuilds_the_report(built, capsys):
    d, _, first = built
    p = argparse.ArgumentParser()
    report.register(p.add_subparsers(dest="cmd"))
    args = p.parse_args(["report", str(d), "--no-gifs", "--worst", "1"])
    assert args.func(args) == 0
    assert "rnn" in capsys.readouterr().out
    assert _same(json.loads((d / "summary.json").read_text()), first)
    report.build_report(d)  # leave the full report for the other tests


def test_frame_steps_and_plan_lookup():
    assert frame_steps(10) == [0, 3, 6, 9] and frame_steps(11) == [0, 3, 6, 9, 10] and frame_steps(0) == []
    long = frame_steps(1000, every=3, max_frames=120)
    assert len(long) <= 120 and long[0] == 0 and long[-1] == 999
    at = plan_lookup([{"t": 0.2, "xy": [[2, 0]]}, {"t": 0.0, "xy": [[0, 0]]}])
    assert at(-0.1) is None and at(0.1)[0, 0] == 0 and at(0.2)[0, 0] == 2 and at(5.0)[0, 0] == 2
    assert plan_lookup([])(1.0) is None


def test_report_renders_in_headless_chromium(built, tmp_path):
    """A screenshot that is not blank, and (from the DOM) every image decoded."""
    from PIL import Image

    chromium = shutil.which("chromium")
    if chromium is None:
        if os.environ.get("RNNPLAN_REQUIRE_CHROMIUM") == "1":
            pytest.fail("RNNPLAN_REQUIRE_CHROMIUM=1 but `chromium` is not on PATH")
        pytest.skip("chromium not installed (set RNNPLAN_REQUIRE_CHROMIUM=1 to make this a failure)")
    d, _, _ = built
    page = (d / "report.html").read_text()
    probe = tmp_path / "probe.html"  # a copy that writes the images' state into the DOM once loaded
    probe.write_text(page.replace("</body>", "<script>window.addEventListener('load', () => {"
                                  "const i = [...document.images]; document.body.dataset.loaded = "
                                  "i.filter(x => x.complete && x.naturalWidth > 0).length + '/' + i.length;});"
                                  "</script></body>"))
    base = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            f"--user-data-dir={tmp_path / 'profile'}"]
    shot = tmp_path / "report.png"
    subprocess.run([*base, "--window-size=1280,3000", f"--screenshot={shot}", (d / "report.html").as_uri()],
                   check=True, timeout=90, capture_output=True)
    assert shot.is_file() and shot.stat().st_size > 0
    with Image.open(shot) as im:
        lo, hi = im.convert("L").getextrema()
    assert hi - lo > 100  # not a blank page
    dom = subprocess.run([*base, "--virtual-time-budget=5000", "--dump-dom", probe.as_uri()], check=True,
                         timeout=90, capture_output=True, text=True).stdout
    n = page.count("<img ")
    assert n >= 9 and f'data-loaded="{n}/{n}"' in dom


def test_the_report_draws_the_default_planner_s_paper_suite():
    """The report's suite figure and replays follow `rnnplan evaluate`'s default planner."""
    from sim.planners import DEFAULT_PLANNER
    from sim.report import GIF_PLANNER

    assert GIF_PLANNER == DEFAULT_PLANNER
