"""Locating and starting SUMO.

SUMO comes from the ``eclipse-sumo`` wheel: its package ``sumo`` knows
``SUMO_HOME`` and holds the binaries, so users never install SUMO by hand.
Nothing here imports ``libsumo``/``traci`` at module import time, so the
package (and ``--help``) works even where SUMO is missing.

``libsumo`` (default) runs in-process and fast, one simulation per process (a
second ``start`` silently replaces the first). ``traci`` (``gui=True``) talks
to a ``sumo-gui`` subprocess over a socket; both expose the same API, so the
loop receives whichever module was started and calls ``module.vehicle....``.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path
from typing import Any, Sequence

from sim.errors import SimError

# Options of every co-simulation (SPEC section 3): no teleports of the frozen
# vehicles, SUMO's own collision check only as a warning-producing cross-check
# that also looks at junctions and uses the exact boxes (no min-gap).
BASE_OPTIONS = (
    "--time-to-teleport", "-1",
    "--collision.action", "warn",
    "--collision.mingap-factor", "0",
    "--collision.check-junctions", "true",
    "--no-step-log", "true",
    "--no-warnings", "true",
    "--duration-log.disable", "true",
)


PIP_NAMES = {"sumolib": "sumolib", "libsumo": "libsumo", "traci": "traci"}  # module -> its pip package


def module(name: str) -> Any:
    """Import one of SUMO's Python packages (``sumolib``, ``libsumo``, ``traci``), or raise :class:`SimError`
    in one line saying which is missing and how to install it (was: a raw ImportError traceback)."""
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError as e:
        pip = PIP_NAMES.get(name, name)
        raise SimError(f"SUMO's Python package {name} is missing or broken ({type(e).__name__}: {e}): "
                       f"pip install {pip} eclipse-sumo (or reinstall rnnplan: pip install -e .)") from None


def sumo_home() -> str:
    """``SUMO_HOME`` from the environment or the eclipse-sumo wheel; sets the variable if it was unset."""
    home = os.environ.get("SUMO_HOME")
    if home and Path(home, "bin").is_dir():
        return home
    try:
        import sumo  # the eclipse-sumo wheel
    except ImportError:
        raise SimError("SUMO not found: install the eclipse-sumo wheel (pip install eclipse-sumo) "
                       "or set SUMO_HOME") from None
    home = sumo.SUMO_HOME
    os.environ["SUMO_HOME"] = home
    return home


def binary(name: str) -> str:
    """Path of a SUMO executable (``sumo``, ``sumo-gui``, ``netconvert``, ...)."""
    exe = name + (".exe" if sys.platform == "win32" else "")
    path = Path(sumo_home(), "bin", exe)
    if path.is_file():
        return str(path)
    found = shutil.which(name)
    if found:
        return found
    raise SimError(f"SUMO executable {name!r} not found under {sumo_home()}/bin")


def sumo_command(net_file: str | Path, *, gui: bool = False, step_length: float = 0.1,
                 fcd_file: str | Path | None = None, seed: int = 0,
                 extra: Sequence[str] = ()) -> list[str]:
    """The command line for one co-simulation (``sumo`` or ``sumo-gui``)."""
    cmd = [binary("sumo-gui" if gui else "sumo"), "--net-file", str(net_file),
           "--step-length", f"{step_length:g}", "--seed", str(int(seed)), *BASE_OPTIONS]
    if fcd_file is not None:
        cmd += ["--fcd-output", str(fcd_file)]
    if gui:
        # start running and do not wait for the user to press play
        # start running, close with the episode, and play at about real time (0.1 s steps)
        cmd += ["--start", "true", "--quit-on-end", "true", "--delay", "100"]
    return [*cmd, *extra]


_CHECKED: dict[tuple[str, float], None] = {}


def preflight(net_file: str | Path) -> None:
    """Load the network once in a ``sumo`` subprocess; raise SimError with SUMO's message if it fails.

    libsumo prints its load errors to stderr, raises a bare "Process Error"
    and can even crash the interpreter on a malformed network, so every
    network is first tried out of process (once per file and modification
    time, ~0.1 s).
    """
    import subprocess

    p = Path(net_file)
    if not p.is_file():
        raise SimError(f"SUMO failed to start: network file not found: {net_file}")
    key = (str(p.resolve()), p.stat().st_mtime)
    if key in _CHECKED:
        return
    cmd = [binary("sumo"), "--net-file", str(p), "--end", "0", *BASE_OPTIONS]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        raise SimError(f"SUMO failed to start on {net_file}: {e}") from None
    if res.returncode != 0:
        lines = [ln.strip() for ln in (res.stderr + res.stdout).splitlines() if ln.strip()]
        errors = [ln for ln in lines if ln.startswith("Error")] or lines or [f"exit status {res.returncode}"]
        raise SimError(f"SUMO failed to start on {net_file}: {errors[0]}")
    _CHECKED[key] = None


def start(net_file: str | Path, *, gui: bool = False, step_length: float = 0.1,
          fcd_file: str | Path | None = None, seed: int = 0, extra: Sequence[str] = ()) -> Any:
    """Start SUMO and return the API module (``libsumo``, or ``traci`` for the GUI).

    Raises :class:`SimError` with SUMO's own message when it fails to start.
    Close with :func:`close`.
    """
    preflight(net_file)
    cmd = sumo_command(net_file, gui=gui, step_length=step_length, fcd_file=fcd_file, seed=seed, extra=extra)
    if gui:
        api = module("traci")
    else:
        sumo_home()
        api = module("libsumo")
    try:
        if gui:
            api.start(cmd, stdout=open(os.devnull, "w"))
        else:
            api.start(cmd)
    except Exception as e:  # libsumo raises TraCIException / RuntimeError, traci FatalTraCIError
        msg = " ".join(str(e).split()) or type(e).__name__
        raise SimError(f"SUMO failed to start on {net_file}: {msg}") from None
    return api


def close(api: Any) -> None:
    """Close the simulation (flushes the FCD output); safe to call twice."""
    try:
        api.close()
    except Exception:  # already closed
        pass
