"""Issue 42 item 5 for real: ``evaluate --scenarios`` (files and folders, lattice, real SUMO), scenario validation
errors as one line and exit 2 from the CLI, ``net-info`` on tiny networks, ``$SUMO_HOME/`` network paths."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim.network import arclength, load_network
from sim.scenario import NETWORK_DIR, load_scenario

REPO = Path(__file__).resolve().parents[2]
NETS = Path(__file__).parent / "nets"
RNNPLAN = [sys.executable, "-m", "sim.cli"]
STRAIGHT = str(NETWORK_DIR / "straight.net.xml")

_spec = importlib.util.spec_from_file_location("networks_build_batches", NETWORK_DIR / "build.py")
build = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(build)


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> Path:
    """tests/sim/nets/chain: edge 'wide' with lane 0 bus only, 1 bicycle + passenger, 2 all."""
    path = tmp_path_factory.mktemp("nets") / "chain.net.xml"
    subprocess.run([build.netconvert(), "--node-files", str(NETS / "chain.nod.xml"), "--edge-files",
                    str(NETS / "chain.edg.xml"), "--output-file", str(path), "--no-turnarounds", "true",
                    "--no-warnings", "true"], check=True, capture_output=True)
    return path


def _cli(*args, cwd, timeout=300):
    return subprocess.run([*RNNPLAN, *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def _one_error_line(r) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def _scenario(path: Path, **over) -> Path:
    """A short scenario on the straight road (ego middle lane at 20 m), fields overridden, written to ``path``."""
    data = {"network": STRAIGHT, "route": ["S0", "S1"], "target_lane": 1,
            "ego": {"lane": 1, "pos": 20.0, "v0": 5.0, "h0_deg": 0.0}, "vd": 5.0, "objects": [],
            "time_limit": 1.0, "criterion": {"kind": "follow_lane", "after": 0.5}}
    data.update(over)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    return path


# ---- evaluate --scenarios ----------------------------------------------------------------------------------
def test_evaluate_scenarios_two_files_and_a_folder(tmp_path):
    folder = tmp_path / "mine"
    _scenario(folder / "a.json")
    _scenario(folder / "b.json", objects=[{"edge": "S0", "lane": 1, "pos": 45.0}], vd=3.0)
    (folder / "notes.txt").write_text("not a scenario")  # a folder's *.json only
    c = _scenario(tmp_path / "c.json", ego={"lane": 0, "pos": 10.0, "v0": 4.0})
    d = _scenario(tmp_path / "d.json", route=["S1"], ego={"lane": 2, "pos": 5.0, "v0": 3.0}, target_lane=2)
    out = tmp_path / "out"
    # files and a folder, nargs and repeated; a file named twice (itself and in its folder) runs once
    r = _cli("evaluate", "--scenarios", c, d, "--scenarios", folder, folder / "a.json", "--planners", "lattice",
             "--workers", "1", "--out", out, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    batch = json.loads((out / "batch.json").read_text())
    assert [e["id"] for e in batch["episodes"]] == ["scenarios/c", "scenarios/d", "scenarios/a", "scenarios/b"]
    for name in "abcd":
        assert (out / "episodes" / "lattice" / "scenarios" / name / "metrics.json").is_file()
    s = json.loads((out / "summary.json").read_text())
    assert set(s["suite"]["scenarios"]) == set("abcd") and "paper" not in s["suite"]
    assert s["planners"]["lattice"]["episodes"] == 4 and s["planners"]["lattice"]["errors"] == 0
    assert "## Scenario files" in (out / "report.md").read_text()
    assert (out / "report.html").stat().st_size > 0
    # --resume: the same batch, nothing to run again
    r = _cli("evaluate", "--scenarios", c, d, "--scenarios", folder, "--planners", "lattice", "--workers", "1",
             "--out", out, "--resume", cwd=tmp_path)
    assert r.returncode == 0 and "4 of 4 episodes already done" in r.stdout, r.stdout + r.stderr[-2000:]


def test_scenario_files_with_the_same_name_are_told_apart(tmp_path):
    from sim.evaluate import scenario_specs

    specs = scenario_specs([str(_scenario(tmp_path / "x" / "s.json")), str(_scenario(tmp_path / "y" / "s.json"))])
    assert [s.id for s in specs] == ["scenarios/0-s", "scenarios/1-s"]
    assert {s.scenario for s in specs} == {str((tmp_path / d / "s.json").resolve()) for d in "xy"}


@pytest.mark.parametrize("case", ["missing", "empty_folder", "invalid_file", "invalid_in_folder"])
def test_evaluate_scenarios_bad_input_is_one_line_before_any_episode(tmp_path, case):
    good = _scenario(tmp_path / "good" / "ok.json")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.md").write_text("no scenarios here")
    bad = _scenario(tmp_path / "bad" / "typo.json", ego={"lane": 1, "pos": 20.0, "v0": 5.0, "speed": 3})
    paths, named = {"missing": ([good, tmp_path / "nope.json"], "nope.json"),
                    "empty_folder": ([good, tmp_path / "empty"], "empty"),
                    "invalid_file": ([good, bad], "typo.json"),
                    "invalid_in_folder": ([good.parent, bad.parent], "typo.json")}[case]
    out = tmp_path / "out"
    line = _one_error_line(_cli("evaluate", "--scenarios", *paths, "--planners", "lattice", "--workers", "1",
                                "--out", out, cwd=tmp_path))
    assert named in line
    assert not out.exists()  # nothing ran, nothing written


# ---- validation: one line, exit 2 ----------------------------------------------------------------------------
EGO = {"lane": 1, "pos": 20.0, "v0": 5.0}
CASES = {
    "top_key": (dict(colour="red"), "unknown key 'colour' (expected: name, description, network, route"),
    "ego_key": (dict(ego={**EGO, "speed": 3.0}), "ego: unknown key 'speed' (expected: lane, pos, lateral, v0, h0_deg)"),
    "object_key": (dict(objects=[{"edge": "S0", "lane": 1, "pos": 60.0, "heading": 0}]),
                   "objects[0]: unknown key 'heading' (expected: edge, lane, pos, length, width, speed, route)"),
    "signal_key": (dict(signals=[{"tls": "J", "state": "red", "for": 3}]),
                   "signals[0]: unknown key 'for' (expected: tls, state)"),
    "ego_bus_lane": ("chain", dict(route=["wide"], target_lane=2, ego={"lane": 0, "pos": 20.0, "v0": 5.0}),
                     "ego: lane wide_0 is closed to passenger cars (it allows: bus); passenger lanes of edge 'wide': 1, 2"),
    "object_bus_lane": ("chain", dict(route=["wide"], target_lane=2, ego={"lane": 2, "pos": 20.0, "v0": 5.0},
                                      objects=[{"edge": "wide", "lane": 0, "pos": 60.0}]),
                        "objects[0]: lane wide_0 is closed to passenger cars (it allows: bus)"),
    "off_road": (dict(ego={"lane": 0, "pos": 20.0, "v0": 5.0, "lateral": -1.5}),
                 "the ego's start is off the road: a corner of its 4.5 x 1.8 m box lies 0.65 m outside the road"),
    "off_road_heading": (dict(ego={"lane": 2, "pos": 20.0, "v0": 0.0, "h0_deg": 90}), "the ego's start is off the road"),
    "overlap": (dict(objects=[{"edge": "S0", "lane": 1, "pos": 23.0}]),
                "the ego's start overlaps objects[0] (the ego's box spans 19.1 to 23.6 m along S0_1, "
                "the object's 20.5 to 25.5 m along S0_1)"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_validation_errors_are_one_line_exit_2(tmp_path, chain, case):
    spec = CASES[case]
    net, over, want = (spec[0], spec[1], spec[2]) if len(spec) == 3 else (None, spec[0], spec[1])
    if net == "chain":
        over = {"network": str(chain), **over}
    f = _scenario(tmp_path / f"{case}.json", **over)
    out = tmp_path / "run"
    line = _one_error_line(_cli("episode", "--scenario", f, "--planner", "lattice", "--out", out, cwd=tmp_path))
    assert f"{f}: " in line and want in line, line
    assert not out.exists()


def test_shipped_and_example_scenarios_validate():
    for f in sorted((REPO / "sim" / "scenarios").glob("*.json")) + sorted((REPO / "examples").glob("*.json")):
        load_scenario(f)


def test_sumo_home_relative_network():
    from sim.sumo import sumo_home

    sc = load_scenario(REPO / "examples" / "around_object_fokr.json")
    assert Path(sc.network) == (Path(sumo_home()) / "tools/game/fokr_bs_demo/fokr_bs.net.xml.gz").resolve()
    assert sc.route == ("7", "7.40") and sc.objects[0].lane == 3


# ---- net-info -------------------------------------------------------------------------------------------------
def test_net_info_table_json_and_one_edge(tmp_path, chain):
    r = _cli("net-info", chain, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    text = r.stdout
    for edge in ("wide", "tiny1", "tiny2", "drop", "dead", "walk"):
        assert f"\n{edge} " in text
    assert "shape m" in text and "signals: none" in text
    wide = next(line for line in text.splitlines() if line.startswith("wide "))
    assert wide.split()[:4] == ["wide", "a", "b", "3"] and wide.endswith("1, 2")  # passenger lanes 1, 2

    r = _cli("net-info", chain, "--edge", "wide", cwd=tmp_path)
    assert r.returncode == 0 and "tiny1" not in r.stdout and "1 edge(s)" in r.stdout
    lanes = [line.split() for line in r.stdout.splitlines() if line.startswith("    ") and line.split()[0].isdigit()]
    assert [row[:3] for row in lanes] == [["0", "bus", "no"], ["1", "bicycle,", "passenger"], ["2", "all", "yes"]]

    r = _cli("net-info", chain, "--edge", "wide", "--json", cwd=tmp_path)
    info = json.loads(r.stdout)
    (e,) = info["edges"]
    assert e["passenger_lanes"] == [1, 2] and [la["passenger"] for la in e["lanes"]] == [False, True, True]
    net = load_network(chain)
    for la in e["lanes"]:  # the length scenario positions are measured along
        assert la["shape_length"] == pytest.approx(float(arclength(net.lane_shape(la["id"]))[-1]), abs=1e-3)
    assert e["lanes"][0]["allows"] == "bus" and e["lanes"][1]["width"] == pytest.approx(2.6)


def test_net_info_stop_lines_and_signals(tmp_path):
    r = _cli("net-info", NETWORK_DIR / "junction.net.xml", "--edge", "W2J", "--json", cwd=tmp_path)
    info = json.loads(r.stdout)
    lanes = info["edges"][0]["lanes"]
    assert all(la["stop_line"] == {"pos": la["shape_length"], "tls": ["J"]} for la in lanes)
    (sig,) = info["signals"]
    assert sig["tls"] == "J" and "W2J_0" in sig["lanes"] and not any(x.startswith(":") for x in sig["lanes"])
    text = _cli("net-info", NETWORK_DIR / "junction.net.xml", "--edge", "W2J", cwd=tmp_path).stdout
    assert "at 139.00 m (tls J)" in text  # red_light_stop: front bumper 115.4 + 3.6 m, 20 m before it


@pytest.mark.parametrize("case", ["unknown_edge", "missing_file", "not_xml"])
def test_net_info_bad_input_is_one_line(tmp_path, chain, case):
    (tmp_path / "bad.net.xml").write_text("not xml at all")
    args = {"unknown_edge": [chain, "--edge", "nope"], "missing_file": [tmp_path / "missing.net.xml"],
            "not_xml": [tmp_path / "bad.net.xml"]}[case]
    line = _one_error_line(_cli("net-info", *args, cwd=tmp_path))
    assert {"unknown_edge": "no edge 'nope'", "missing_file": "network file not found",
            "not_xml": "is not a SUMO network"}[case] in line
