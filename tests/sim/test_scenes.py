"""Scenes from real geometry: parity with the closed loop, degenerate networks, property tests, bad input."""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings, strategies as st

from planner.config import PRESETS
from planner.scene import Scene
from sim.errors import SimError
from sim.network import load_network
from sim.scenario import NETWORK_DIR
from sim.scenes import generate, scene_at
from tests.sim.conftest import make_scenario

NETS = Path(__file__).parent / "nets"
CFG = PRESETS["default"].planner
RNNPLAN = [sys.executable, "-m", "sim.cli"]

_spec = importlib.util.spec_from_file_location("networks_build_scenes", NETWORK_DIR / "build.py")
build = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(build)


@pytest.fixture(scope="module")
def nets(tmp_path_factory) -> dict[str, Path]:
    """The hand-made degenerate networks of tests/sim/nets/, built by netconvert."""
    out = tmp_path_factory.mktemp("nets")
    built = {}
    for name in ("chain", "ring", "nocar"):
        path = out / f"{name}.net.xml"
        subprocess.run([build.netconvert(), "--node-files", str(NETS / f"{name}.nod.xml"), "--edge-files",
                        str(NETS / f"{name}.edg.xml"), "--output-file", str(path), "--no-turnarounds", "true",
                        "--no-warnings", "true"], check=True, capture_output=True)
        built[name] = path
    return built


def test_generator_scene_equals_closed_loop_observation():
    """One implementation: the generator at a pose the closed loop visited gives the loop's very Scene."""
    from sim.loop import run_episode
    from sim.observe import vehicle_points

    sc = make_scenario(objects=[{"edge": "S0", "lane": 1, "pos": 60.0}, {"edge": "S0", "lane": 0, "pos": 40.0}],
                       time_limit=1.0)
    seen = []

    def controller(obs, k):
        seen.append(obs)
        return (0.3, 0.2 if k < 5 else -0.1)  # leave the centerline so the pose is not trivial

    rec = run_episode(sc, None, CFG, controller=controller, record_cost=False)
    boxes = np.array([[o["x"], o["y"], o["yaw"], o["length"]] for o in rec.meta["objects"]])
    pts = vehicle_points(boxes[:, :2], boxes[:, 2], boxes[:, 3])
    net = load_network(sc.network)
    for k in (0, 7):
        r = rec.rows[k]
        gen = scene_at(net, sc.route, sc.target_lane, CFG, r["x"], r["y"], r["yaw"], r["v"], sc.vd, pts)
        live = seen[k].scene
        for name, a in live.tensors().items():
            assert torch.equal(a, gen.tensors()[name]), name


def test_real_networks_give_valid_scenes_fast():
    nets = [str(NETWORK_DIR / "spreewaldring.net.xml"), str(NETWORK_DIR / "junction.net.xml")]
    scene, meta = generate(nets, 400, 3, CFG)
    assert scene.batch == 400 and torch.isfinite(scene.centerline).all()
    again, _ = generate(nets, 400, 3, CFG)
    assert again.digest() == scene.digest()  # reproducible by seed (route pools are seed-independent)
    m = meta["scenes"][0]
    assert {"net", "edge", "lane", "pos", "route", "hash"} <= set(m)
    assert any(x["red"] for x in meta["scenes"])  # junction.net.xml is signalised
    # the ego frame: +x is the target centerline's tangent at the ego's projection, which lies
    # between points 1 and 2 (the polylines start 5 m behind it, at 3 m spacing)
    d = scene.centerline[:, 2] - scene.centerline[:, 1]
    assert bool((d[:, 0] > 0).all()) and float((d[:, 1].abs() / d[:, 0]).median()) < 0.01


def test_degenerate_networks_are_skipped_with_reasons(nets):
    scene, meta = generate([nets["chain"]], 300, 0, CFG)
    skips = meta["skips"][str(nets["chain"])]
    assert scene.batch == 300
    assert skips["lane_not_for_cars"] >= 2  # the bus lane and the footway
    assert skips["lane_too_short_to_start"] >= 2  # the 0.6 m and 1.4 m edges
    assert skips["route_ends_ahead"] > 0  # the dead end
    assert skips.get("non_finite_scene", 0) == 0
    # lanes of one edge with different widths: the boundaries are the car lanes' outer edges
    net = load_network(nets["chain"])
    r = net.route(("wide", "tiny1", "tiny2", "drop", "dead"), 1)
    assert r.pieces[0].lane_id == "wide_1"
    assert r.left[0, 1] - r.right[0, 1] == pytest.approx(2.6 + 4.2, abs=0.05)  # the bus lane is not road
    assert any(p.lane_id.startswith(":") and len(net.lane_shape(p.lane_id)) <= 2 for p in r.pieces)
    ring, rmeta = generate([nets["ring"]], 300, 0, CFG)  # a loop and a disconnected island
    assert ring.batch == 300
    assert {m["route"][0] for m in rmeta["scenes"]} >= {"ne", "es", "sw", "wn"}


@pytest.mark.parametrize("which", ["chain", "ring", "junction"])
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(lane_pick=st.floats(0, 1), frac=st.floats(0, 1), lat=st.floats(-4, 4), dh=st.floats(-math.pi, math.pi),
       v=st.floats(-5, 20), vd=st.floats(0, 20))
def test_random_poses_give_finite_valid_scenes(nets, which, lane_pick, frac, lat, dh, v, vd):
    path = NETWORK_DIR / "junction.net.xml" if which == "junction" else nets[which]
    net = load_network(path)
    from sim.scenes import NetworkSampler

    s = NetworkSampler(net, CFG)
    edge, index, lane_id, length = s.starts[min(int(lane_pick * len(s.starts)), len(s.starts) - 1)][:4]
    route = s.random_route(edge, np.random.default_rng(0), 100.0)
    p, yaw = net.lane_points(lane_id, np.array([frac * length]), np.array([lat]))
    scene = scene_at(net, route, index, CFG, p[0, 0], p[0, 1], yaw[0] + dh, v, vd)
    Scene(*scene.tensors().values())  # validates shapes and finiteness
    assert scene.n_points == CFG.scene.n_points


def _cli(*args, cwd):
    return subprocess.run([*RNNPLAN, *args], capture_output=True, text=True, cwd=cwd, timeout=120)


@pytest.mark.parametrize("case", ["nocar", "osm", "count0", "unwritable"])
def test_bad_input_is_one_error_line(nets, tmp_path, case):
    net = str(NETWORK_DIR / "junction.net.xml")
    out = tmp_path / "s.pt"
    args = {"nocar": ["--net", str(nets["nocar"]), "--count", "5", "--out", str(out)],
            "osm": ["--net", str(build.osm_source("spreewaldring")), "--count", "5", "--out", str(out)],
            "count0": ["--net", net, "--count", "0", "--out", str(out)],
            "unwritable": ["--net", net, "--count", "5", "--out", str(tmp_path / "missing" / "s.pt")]}[case]
    r = _cli("scenes", *args, cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == [] or not out.exists()


def test_osm_converts_to_a_drivable_network(tmp_path):
    out = build.build("spreewaldring", tmp_path)
    scene, meta = generate([out], 50, 0, CFG)
    assert scene.batch == 50
    net = load_network(out)
    assert sum(e.getLength() for e in net.drivable) > 3000  # the 3.5 km track with its ramps


def test_random_episode_runs_end_to_end(tmp_path):
    from sim.cli_episode import run_one
    from sim.planners import make_planner
    from sim.random_episode import RandomEpisodeConfig, random_scenario

    planner = make_planner("rnn")
    sc = random_scenario(NETWORK_DIR / "junction.net.xml", 3, planner.cfg,
                         RandomEpisodeConfig(time_limit=2.0, warmup=20.0))
    assert sc.route and sc.vd > 0
    assert random_scenario(NETWORK_DIR / "junction.net.xml", 3, planner.cfg,
                           RandomEpisodeConfig(time_limit=2.0, warmup=20.0)) == sc  # seeded
    m = run_one(sc, planner, tmp_path / "ep", seed=3, plot=False)
    assert m["reason"] in ("time_limit", "route_end", "collision", "offroad")
    assert (tmp_path / "ep" / "metrics.json").is_file()


def test_random_episodes_do_not_start_on_a_lane_that_folds_back_off_the_road():
    from sim.random_episode import _starts_on_road

    net = load_network(NETWORK_DIR / "spreewaldring.net.xml")
    # an OSM artefact: edge 165986117 is 14.3 m long, its lane 1 drawn as a hairpin loop; a car
    # 3 m along it stands 3 m outside the road that the route's centerline defines
    route = ("165986117", "165986119#3-AddedOnRampEdge", "165986119#3")
    assert not _starts_on_road(net, net.route(route, 1), route[0], 1, 3.16, CFG)
    # the same route from the next edge's lane: on the road
    assert _starts_on_road(net, net.route(route[1:], 1), route[1], 1, 20.0, CFG)


def test_random_routes_take_no_turnaround_unless_asked(tmp_path):
    """Two-way roads a-b-c and b-d: from a->b the walk goes on to c or d, never back b->a
    (a U-turn, which needs full lock and the whole road)."""
    from sim.scenes import GenConfig, NetworkSampler

    (tmp_path / "w.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/><node id="b" x="150" y="0"/>'
                                        '<node id="c" x="300" y="0"/><node id="d" x="150" y="150"/></nodes>')
    (tmp_path / "w.edg.xml").write_text('<edges>' + ''.join(
        f'<edge id="{f}{t}" from="{f}" to="{t}" numLanes="1"/>' for f, t in ("ab", "ba", "bc", "cb", "bd", "db")) + '</edges>')
    path = tmp_path / "w.net.xml"
    subprocess.run([build.netconvert(), "--node-files", str(tmp_path / "w.nod.xml"), "--edge-files",
                    str(tmp_path / "w.edg.xml"), "--output-file", str(path), "--no-warnings", "true"],
                   check=True, capture_output=True)
    net = load_network(path)
    assert any(c.getDirection() == "t" for c in net.connections("ab", "ba"))  # netconvert built the U-turn
    plain, with_u = NetworkSampler(net, CFG), NetworkSampler(net, CFG, gen=GenConfig(turnarounds=True))
    routes = {plain.random_route("ab", np.random.default_rng(i), 1000.0) for i in range(20)}
    assert routes == {("ab", "bc"), ("ab", "bd")}  # and the walk ends at c or d, whose only way on is a U-turn
    assert ("ab", "ba") in {with_u.random_route("ab", np.random.default_rng(i), 1000.0) for i in range(20)}
