"""``rnnplan study`` for real on a tiny size: every section written, a killed study resumes to the same files."""

from __future__ import annotations

import dataclasses
import html
import json
import shutil
from pathlib import Path

import pytest
from sim.errors import SimError
from sim.study import StudySize, run_study

from .conftest import tiny_checkpoint

SECTIONS = ("1. The paper's eight scenarios", "2. The model as a per-scene optimiser", "3. Emergent behaviours",
            "4. Ablations, paired on the same episodes", "5. The static assumption",
            "6. Where it fails, by geometry", "7. The amortisation gap")
TINY = StudySize(nets=("straight",), episodes=2, scenes=1, finetune_iterations=5, control_iterations=3,
                 h0_deg=(0, 60), v0=(4,), scenarios=("follow_lane", "around_object"),
                 optimiser_scenarios=("follow_lane",), planners=("rnn", "lattice"), ablations=("no_t_weight",),
                 time_limit=3.0)


def _numbers(out: Path) -> dict:
    return json.loads((out / "study.json").read_text())["data"]


def test_study_writes_every_section_and_resumes_to_the_same_files(tmp_path: Path):
    ckpt = str(tiny_checkpoint(tmp_path / "net.pt"))
    out = tmp_path / "study"
    quiet = dict(seed=0, workers=2, checkpoint=ckpt, log=lambda m: None, progress=False)
    data = run_study(out, TINY, **quiet)
    md, page = (out / "study.md").read_text(), (out / "study.html").read_text()
    for title in SECTIONS:
        assert f"## {title}" in md and html.escape(title) in page
    assert page.count("<img src='data:image/png;base64,") == len(list((out / "figures").glob("*.png"))) >= 5
    assert set(data) == {"scenarios", "optimiser", "behaviours", "ablations", "static", "geometry", "amortisation"}
    # the numbers come from the episodes: every planner on every scenario, the ablation paired on both episodes
    assert set(data["scenarios"]["episodes"]) == {"follow_lane", "around_object"}
    assert data["ablations"]["paired"]["rnn[no_t_weight]"]["n"] == 2
    assert data["static"]["lattice"]["paired_moving"]["n"] == 2 == data["static"]["lattice"]["paired_extrapolated"]["n"]
    assert [r["h0_deg"] for r in data["behaviours"]["reverse"]["lattice"]] == [0.0, 60.0]
    assert len(data["optimiser"]) == 2 and all(r["finetune_best"] <= r["network_cost"] for r in data["optimiser"])
    # the closed-loop gap: follow_lane driven by the subject, its kept steps costed; the refined plan starts
    # from both plans and keeps its best, so it is never costlier than either
    (closed,) = data["amortisation"]["closed_loop"]
    assert closed["scene"] == "follow_lane" and closed["subject"] == "rnn" and len(closed["t"]) >= 1
    for key in ("network", "subject_cost", "refined", "executed"):
        assert len(closed[key]) == len(closed["t"])
    assert all(r <= min(n, p) * (1 + 1e-5) for r, n, p in zip(closed["refined"], closed["network"],
                                                                closed["subject_cost"]))
    before_md, before = md, _numbers(out)

    # a study killed part-way: its document not written, an episode and an optimiser scene not done
    for f in ("study.md", "study.html", "study.json"):
        (out / f).unlink()
    shutil.rmtree(next((out / "batches" / "random" / "episodes" / "lattice").glob("*/001")))
    (out / "sections" / "optimiser" / "synthetic-000.json").unlink()
    (out / "sections" / "amortisation" / "follow_lane.json").unlink()
    logs: list[str] = []
    run_study(out, TINY, **{**quiet, "log": logs.append})
    assert any("already done" in m for m in logs)  # the batches continued, not started again
    assert (out / "study.md").read_text() == before_md
    assert _numbers(out) == before

    # another size, or a folder of something else, is refused in one line, nothing touched
    with pytest.raises(SimError, match="another size, seed or model"):
        run_study(out, dataclasses.replace(TINY, episodes=3), **quiet)
    assert (out / "study.md").read_text() == before_md
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(SimError, match="already holds results"):
        run_study(other, TINY, **quiet)
    assert (other / "notes.txt").read_text() == "mine"


def test_the_driven_states_come_back_in_the_plans_frame():
    """:func:`sim.study_sections._executed` inverts the loop's ``world_plan`` (frame -> world), with the frame read
    from the record's row (the rear axle, the heading less its error), headings wrapped."""
    import math

    import numpy as np

    from sim.study_sections import _executed

    yaw0, origin = 2.9, np.array([105.0, -40.0])
    local = np.stack((np.linspace(0, 30, 31), 0.1 * np.linspace(0, 30, 31) ** 1.2, np.linspace(0.0, 0.6, 31),
                      np.full(31, 5.0)), -1)
    c, s = math.cos(yaw0), math.sin(yaw0)
    world = local[:, :2] @ np.array(((c, s), (-s, c))) + origin           # as sim.loop.world_plan
    # the world headings cross pi, and the record may hold them wrapped either way
    rows = {"x": world[:, 0], "y": world[:, 1], "yaw": local[:, 2] + yaw0 - 2 * math.pi * (np.arange(31) % 2),
            "v": local[:, 3], "heading_err": np.full(31, 0.25)}
    rows["yaw"][0] += 0.25                # row 0: the ego heads 0.25 rad left of the frame's +x
    local[0, 2] = 0.25
    got = _executed(rows, 0, 2, 15).numpy()
    assert np.allclose(got, local[2::2][:15], atol=1e-4)
