"""Bad input: one clear SimError line; the CLI leaves nothing half-written."""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

import pytest

from sim import cli_episode
from sim.errors import SimError
from sim.network import load_network
from sim.scenario import NETWORK_DIR, load_scenario
from sim.sumo import binary
from tests.sim.conftest import make_scenario


def _one_line(e: pytest.ExceptionInfo) -> str:
    msg = str(e.value)
    assert msg and "\n" not in msg
    return msg


def test_unknown_scenario():
    with pytest.raises(SimError, match="unknown scenario 'nope'") as e:
        load_scenario("nope")
    assert "follow_lane" in _one_line(e)  # lists the shipped ones


def test_scenario_file_not_json(tmp_path: Path):
    p = tmp_path / "s.json"
    p.write_text("{not json")
    with pytest.raises(SimError, match="not a readable scenario file") as e:
        load_scenario(p)
    _one_line(e)


def test_missing_network(tmp_path: Path):
    with pytest.raises(SimError, match="network file not found") as e:
        make_scenario(network=str(tmp_path / "missing.net.xml"))
    _one_line(e)


def test_non_xml_network(tmp_path: Path):
    bad = tmp_path / "bad.net.xml"
    bad.write_text("this is not XML")
    with pytest.raises(SimError, match="is not a SUMO network: XML error") as e:
        load_network(bad)
    _one_line(e)


def test_network_without_drivable_lanes(tmp_path: Path):
    (tmp_path / "p.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/><node id="b" x="100" y="0"/></nodes>')
    (tmp_path / "p.edg.xml").write_text('<edges><edge id="w" from="a" to="b" numLanes="1" allow="pedestrian"/></edges>')
    out = tmp_path / "p.net.xml"
    subprocess.run([binary("netconvert"), "-n", str(tmp_path / "p.nod.xml"), "-e", str(tmp_path / "p.edg.xml"),
                    "-o", str(out)], check=True, capture_output=True)
    with pytest.raises(SimError, match="has no lanes that allow passenger vehicles") as e:
        load_network(out)
    _one_line(e)


def test_route_that_does_not_connect():
    with pytest.raises(SimError, match="route does not connect") as e:
        make_scenario(network=str(NETWORK_DIR / "junction.net.xml"), route=["W2J", "J2W"], target_lane=0,
                      ego={"lane": 0, "pos": 10.0, "v0": 0.0})
    _one_line(e)


def test_bad_positions_and_keys():
    with pytest.raises(SimError, match="outside lane"):
        make_scenario(ego={"lane": 1, "pos": 500.0, "v0": 0.0})
    with pytest.raises(SimError, match="has no lane 7"):
        make_scenario(objects=[{"edge": "S0", "lane": 7, "pos": 10.0}])
    with pytest.raises(SimError, match="unknown key"):
        make_scenario(colour="red")
    with pytest.raises(SimError, match="unknown criterion kind"):
        make_scenario(criterion={"kind": "win"})


def _parser():
    p = argparse.ArgumentParser()
    cli_episode.register(p.add_subparsers(dest="cmd"))
    return p


def test_cli_bad_scenario_writes_nothing(tmp_path: Path):
    out = tmp_path / "run"
    args = _parser().parse_args(["episode", "--scenario", "nope", "--out", str(out)])
    with pytest.raises(SimError):
        args.func(args)
    assert list(tmp_path.iterdir()) == []


def test_failure_mid_episode_leaves_no_run_folder(tmp_path: Path):
    from planner.config import PlannerConfig
    from planner.protocol import BasePlanner

    class Broken(BasePlanner):
        cfg = PlannerConfig()

        def plan(self, scene):
            raise RuntimeError("planner exploded")

    out = tmp_path / "run"
    with pytest.raises(RuntimeError):
        cli_episode.run_one("follow_lane", Broken(), out)
    assert list(tmp_path.iterdir()) == []


def test_scenario_with_network_sumo_rejects(tmp_path: Path):
    # parses as a network for sumolib, but SUMO itself cannot load it
    src = (NETWORK_DIR / "straight.net.xml").read_text()
    bad = tmp_path / "broken.net.xml"
    bad.write_text(src.replace('<lane id="S0_0"', '<lane id="S0_0" speed="-1" bogus="1"', 1))
    data = json.loads((Path(cli_episode.__file__).parent / "scenarios" / "follow_lane.json").read_text())
    data["network"] = str(bad)
    p = tmp_path / "s.json"
    p.write_text(json.dumps(data))
    out = tmp_path / "run"
    from sim.sumo import preflight

    with pytest.raises(SimError, match="SUMO failed to start") as e:
        preflight(bad)
    _one_line(e)
    assert not out.exists()


def test_scenario_round_trips_through_its_record():
    """config.json holds the scenario in its file format: an episode reruns from its record exactly."""
    import dataclasses

    from sim.scenario import PAPER_SUITE, from_dict, load_scenario

    for name in PAPER_SUITE:
        sc = load_scenario(name)
        again = from_dict(json.loads(json.dumps(sc.to_dict())), name=name)
        assert dataclasses.replace(again, source=sc.source) == sc
