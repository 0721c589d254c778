"""Rebuild every network in ``networks/`` from its plain-XML sources.

Each network ``NAME`` is built from ``src/NAME.nod.xml`` + ``src/NAME.edg.xml``
(+ ``src/NAME.con.xml`` / ``src/NAME.tll.xml`` when present) into
``NAME.net.xml`` with the netconvert of the eclipse-sumo wheel.

OpenStreetMap networks (``OSM_NETWORKS``) are built from an ``.osm`` file with
:data:`OSM_OPTIONS`; ``spreewaldring`` comes from the wheel's own
``tools/game/racing/spreewaldring.osm``. Its race track is tagged
``highway.raceway``, which SUMO's OSM type map opens to ``vip`` vehicles
only, so ``src/spreewaldring.typ.xml`` re-types it as a two-lane passenger
road (3.75 m lanes, 100 km/h). Any other ``.osm`` converts the same way:

    python networks/build.py --osm MAP.osm --out DIR [--types EXTRA.typ.xml]

    python networks/build.py [--out DIR]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
SRC = HERE / "src"
NETWORKS = ("straight", "curved", "junction")
OSM_NETWORKS = ("spreewaldring",)

# netconvert options that matter for driving on an OSM import:
OSM_OPTIONS = (
    "--geometry.remove", "true",          # merge edges that only split the geometry (fewer tiny edges)
    "--ramps.guess", "true",              # add acceleration/deceleration lanes at on/off ramps
    "--junctions.join", "true",           # one junction where OSM has a cluster of nodes (dual carriageways)
    "--tls.guess-signals", "true",        # signals tagged on nodes near a junction become its traffic light
    "--keep-edges.by-vclass", "passenger",  # drop footways, cycleways, rail: only what a car can drive
    "--remove-edges.isolated", "true",    # drop pieces not connected to the rest
    "--osm.all-attributes", "false",
    "--no-turnarounds", "true",           # a U-turn at every dead end is not a route we want to sample
    "--no-warnings", "true",
)


def osm_source(name: str) -> Path:
    """The ``.osm`` file of a shipped OSM network (in the eclipse-sumo wheel)."""
    import sumo

    return {"spreewaldring": Path(sumo.SUMO_HOME, "tools", "game", "racing", "spreewaldring.osm")}[name]


def build_osm(osm: Path, out: Path, types: tuple[Path, ...] = ()) -> Path:
    """Convert an OpenStreetMap file into ``out`` (a ``.net.xml``) with :data:`OSM_OPTIONS`.

    ``types``: extra netconvert type files, applied after SUMO's OSM type map.
    Raises ``RuntimeError`` with netconvert's message on failure.
    """
    import sumo

    type_files = [str(Path(sumo.SUMO_HOME, "data", "typemap", "osmNetconvert.typ.xml")), *map(str, types)]
    cmd = [netconvert(), "--osm-files", str(osm), "--type-files", ",".join(type_files),
           "--output-file", str(out), *OSM_OPTIONS]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"netconvert failed for {osm}: {res.stderr.strip()}")
    return Path(out)


def netconvert() -> str:
    import os

    import sumo  # eclipse-sumo wheel: provides the binaries and SUMO_HOME
    os.environ.setdefault("SUMO_HOME", sumo.SUMO_HOME)
    return os.path.join(sumo.SUMO_HOME, "bin", "netconvert")


def build(name: str, out_dir: Path = HERE) -> Path:
    """Build ``out_dir/NAME.net.xml``; raises ``RuntimeError`` with netconvert's message on failure."""
    out = Path(out_dir) / f"{name}.net.xml"
    if name in OSM_NETWORKS:
        extra = SRC / f"{name}.typ.xml"
        return build_osm(osm_source(name), out, (extra,) if extra.is_file() else ())
    cmd = [netconvert(), "--node-files", str(SRC / f"{name}.nod.xml"), "--edge-files", str(SRC / f"{name}.edg.xml"),
           "--output-file", str(out),
           # keep the source coordinates (no shift to the origin) so scenario files can quote them
           "--offset.disable-normalization", "true",
           "--no-turnarounds", "true",
           "--no-warnings", "true"]
    for kind, opt in (("con", "--connection-files"), ("tll", "--tllogic-files")):
        extra = SRC / f"{name}.{kind}.xml"
        if extra.is_file():
            cmd += [opt, str(extra)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"netconvert failed for {name}: {res.stderr.strip()}")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=HERE, help="output folder (default: networks/)")
    p.add_argument("--osm", type=Path, default=None, help="convert this .osm file instead (into --out)")
    p.add_argument("--types", type=Path, action="append", default=[], help="extra type file for --osm")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.osm is not None:
        print(build_osm(args.osm, args.out / (args.osm.name.split(".")[0] + ".net.xml"), tuple(args.types)))
        return 0
    for name in NETWORKS + OSM_NETWORKS:
        print(build(name, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
