"""Replaying an episode record in SUMO: ``replay.sumocfg`` beside its ``fcd.xml``.

``sumo-gui -c <episode>/replay.sumocfg`` shows the episode as SUMO saw it
(``sumo -c`` replays it headless). The configuration uses SUMO's own
``fcd-replay`` device (``--device.fcd-replay.files``; SUMO >= 1.20, its
``Simulation/FCDReplay`` page): every vehicle of ``fcd.xml`` -- the ego and
the frozen vehicles -- is inserted at its first record and follows its
recorded positions, angles and lanes step by step. Nothing is converted:
the alternatives (routes rebuilt from the FCD by ``traceExporter.py`` or
``route_from_fcd``, or stops along a route) replay the route, not the
recorded poses, and lose the ego's lateral offsets, reversing and off-lane
moments.

What it names, by path relative to the episode folder where the file lies
in it: ``fcd.xml`` (the record's FCD) and ``vtypes.add.xml`` (the vehicle
types the FCD refers to, :func:`sim.record.write_vtypes`). The network is
named by its absolute path (``config.json``'s ``scenario.network``): a
record is written in a temporary folder (a batch task's may be in ``/tmp``
or on another Ray node) and moved into place, so a path relative to the
folder is not known when it is written, while the network stays where the
episode found it. Time: ``begin`` 0, ``end`` one step past the last
recorded step, ``step-length`` the episode's. The same processing options
as the episode (:data:`sim.sumo.BASE_OPTIONS`: no teleports, collisions
only warned of, which keeps a vehicle in a collision episode in the replay),
and no insertion checks (``_OPTIONS``), so every vehicle is there from the
FCD's first step as in the episode.

Fidelity: the FCD holds positions to 0.01 m, and the replay reproduces them
to that rounding (``tests/sim/test_replay.py``: the ego's front bumper within
:data:`REPLAY_TOLERANCE` of ``trajectory.csv``'s pose at every step).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path
from xml.sax.saxutils import quoteattr

REPLAY_FILE = "replay.sumocfg"
FCD_FILE = "fcd.xml"
VTYPES_FILE = "vtypes.add.xml"
# [m]: the FCD's 2 decimals round each coordinate by up to 0.005 m (0.0071 m in the plane), once when the
# episode writes it and, for the comparison, once more when the replay writes its own FCD
REPLAY_TOLERANCE = 0.015

# the episode's processing options (sim.sumo.BASE_OPTIONS) that matter to a replay, and quiet logs; no
# insertion checks: the device inserts at the lane's speed, and SUMO then refuses (for a step) a recorded
# vehicle standing close behind another (warm-up traffic), which the episode inserted at rest
_OPTIONS = (("processing", "insertion-checks", "none"), ("processing", "time-to-teleport", "-1"),
            ("processing", "collision.action", "warn"),
            ("processing", "collision.mingap-factor", "0"), ("processing", "collision.check-junctions", "true"),
            ("report", "no-step-log", "true"), ("report", "no-warnings", "true"),
            ("report", "duration-log.disable", "true"))


def replay_end(meta: dict) -> float:
    """SUMO's time [s] one step past an episode's last FCD step: the episode's steps start at
    ``sumo_start_time`` (after the insertion step, whose time the FCD labels 0), one each ``step_length``;
    one more advance may have ended the episode (SUMO's driver leaving its route) without a row."""
    dt = float(meta["step_length"])
    return round(float(meta.get("sumo_start_time", dt)) + (int(meta["steps"]) + 1) * dt, 6)


def replay_config(meta: dict, fcd: str = FCD_FILE, vtypes: str = VTYPES_FILE) -> str:
    """The text of ``replay.sumocfg`` for an episode's ``meta`` (``config.json``)."""
    network = str(Path(meta["scenario"]["network"]).resolve())
    sections: dict[str, list[tuple[str, str]]] = {
        "input": [("net-file", network), ("additional-files", vtypes)],
        "time": [("begin", "0"), ("end", f"{replay_end(meta):g}"), ("step-length", f"{float(meta['step_length']):g}")],
        "processing": [("device.fcd-replay.files", fcd)],
        "report": [],
    }
    for section, name, value in _OPTIONS:
        sections[section].append((name, value))
    lines = ["<?xml version=\"1.0\" encoding=\"UTF-8\"?>",
             f"<!-- replay of episode {str(meta['scenario']['name']).replace('--', '-')}: sumo-gui -c {REPLAY_FILE} "
             f"(SUMO's fcd-replay device, sim/replay.py) -->", "<configuration>"]
    for section, options in sections.items():
        lines.append(f"    <{section}>")
        lines += [f"        <{name} value={quoteattr(value)}/>" for name, value in options]
        lines.append(f"    </{section}>")
    lines.append("</configuration>")
    return "\n".join(lines) + "\n"


def write_replay(run_dir: str | Path, meta: dict) -> Path | None:
    """Write ``replay.sumocfg`` into an episode folder that holds its ``fcd.xml``; returns its path
    (None, writing nothing, where the folder has no FCD to replay)."""
    d = Path(run_dir)
    if not (d / FCD_FILE).is_file():
        return None
    path = d / REPLAY_FILE
    path.write_text(replay_config(meta))
    return path


def fcd_poses(path: str | Path, vehicle: str) -> dict[float, tuple[float, float, float]]:
    """``{time [s]: (x [m], y [m], angle [deg])}`` of one vehicle in an FCD file (SUMO's front-bumper
    position and angle, clockwise from north), read incrementally."""
    out = {}
    time = math.nan
    for event, el in ET.iterparse(str(path), events=("start", "end")):
        if event == "start" and el.tag == "timestep":
            time = round(float(el.get("time")), 6)
        elif event == "end" and el.tag == "vehicle":
            if el.get("id") == vehicle:
                out[time] = (float(el.get("x")), float(el.get("y")), float(el.get("angle")))
            el.clear()
        elif event == "end" and el.tag == "timestep":
            el.clear()
    return out
