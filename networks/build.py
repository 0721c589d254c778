"""Rebuild every network in ``networks/`` from its plain-XML sources.

Each network ``NAME`` is built from ``src/NAME.nod.xml`` + ``src/NAME.edg.xml``
(+ ``src/NAME.con.xml`` / ``src/NAME.tll.xml`` when present) into
``NAME.net.xml`` with the netconvert of the eclipse-sumo wheel.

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


def netconvert() -> str:
    import os

    import sumo  # eclipse-sumo wheel: provides the binaries and SUMO_HOME
    os.environ.setdefault("SUMO_HOME", sumo.SUMO_HOME)
    return os.path.join(sumo.SUMO_HOME, "bin", "netconvert")


def build(name: str, out_dir: Path = HERE) -> Path:
    """Build ``out_dir/NAME.net.xml``; raises ``RuntimeError`` with netconvert's message on failure."""
    out = Path(out_dir) / f"{name}.net.xml"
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
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in NETWORKS:
        print(build(name, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
