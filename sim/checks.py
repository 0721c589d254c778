"""Checks of what a user gives the CLI, made before any work starts.

**Numbers** from the command line and from scenario files go through one
check, :func:`number`: finite, within the field's range, and named in the
message when not (NaN slips past a plain ``v <= 0`` test).

**Output folders**, one policy for every verb that writes one (``episode``,
``evaluate``): a missing or empty folder is used; a non-empty one is refused
unless ``--overwrite`` is given, and even then it is replaced only when
everything in it is what that verb writes (an :class:`Output`), so the tool
never deletes a file it did not write. A file is never replaced by a folder.

An output **file** (``scenes --out``, ``grow --out``) that exists is
refused unless ``--overwrite``. Every output path is checked writable
(:func:`writable`) before any work starts, so a bad ``--out`` costs nothing
and its message names the path given, not a temporary one.

Light on purpose (no torch, no SUMO): the CLI calls it before loading either.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from sim.errors import SimError


def number(value, name: str, *, above: float | None = None, at_least: float | None = None,
           unit: str = "") -> float:
    """``value`` (a number, or its text) as a float that is finite, ``> above`` and ``>= at_least`` [``unit``].

    Else :class:`SimError`, one line naming ``name`` (the option or the
    file and field) and the value given. A JSON ``true`` is not a number.
    """
    bounds = ([f"> {above:g}"] if above is not None else []) + ([f">= {at_least:g}"] if at_least is not None else [])
    want = "a finite number" + "".join(f" {w}" for w in (" and ".join(bounds), unit) if w)
    try:
        if isinstance(value, bool):
            raise TypeError(value)
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and (above is None or v > above) and (at_least is None or v >= at_least)):
        raise SimError(f"{name} must be {want}, got {value!r}")
    return v


@dataclass(frozen=True)
class Output:
    """What one verb writes into its output folder (top-level entries only)."""

    what: str                # "an episode record", for messages
    names: frozenset[str]    # every entry the verb writes
    marks: frozenset[str]    # the entries every finished one holds

    def foreign(self, d: Path) -> list[str]:
        """Entries of folder ``d`` this verb did not write; its own leftovers ``.NAME.*`` (a killed
        atomic write's temporary or replaced copy) count as its own."""
        return sorted(p.name for p in d.iterdir()
                      if p.name not in self.names and not any(p.name.startswith(f".{n}.") for n in self.names))

    def holds(self, d: Path) -> bool:
        """Whether folder ``d`` is one of these outputs and nothing else."""
        return not self.foreign(d) and all((d / n).exists() for n in self.marks)


# sim.record.save_episode's files, and the FCD output the loop writes beside them
EPISODE = Output("an episode record",
                 frozenset({"trajectory.csv", "config.json", "plans.json", "metrics.json", "vtypes.add.xml",
                            "fcd.xml", "plot.png", "timing.csv", "timing.json", "replay.sumocfg"}),
                 frozenset({"trajectory.csv", "config.json", "metrics.json"}))
# sim.evaluate's batch.json and episodes/, and sim.report.build_report's files
BATCH = Output("an evaluate output",
               frozenset({"batch.json", "episodes", "summary.json", "episodes.csv", "report.md", "report.html",
                          "figures"}),
               frozenset({"batch.json"}))


def output_dir(path: str | Path, kind: Output, *, overwrite: bool, flag: str = "--out",
               alternatives: str = "") -> bool:
    """Check that folder ``path`` may receive a ``kind`` output; True when it holds an earlier one to replace.

    Raises :class:`SimError` (one line) for a file, for a non-empty folder
    without ``overwrite``, and, with it, for a folder holding anything
    ``kind`` does not write. ``alternatives``: other ways out the message
    offers (evaluate's ``--resume``).
    """
    p = Path(path)
    writable(p, flag)
    if not p.exists():
        return False
    if not p.is_dir():
        raise SimError(f"{flag} {p}: is a file, not a folder; choose another {flag}")
    if not any(p.iterdir()):
        return False
    if not overwrite:
        raise SimError(f"{p} already holds results: {alternatives + ', ' if alternatives else 'add '}"
                       f"--overwrite to replace them, or choose another {flag}")
    if not kind.holds(p):
        foreign = kind.foreign(p)
        held = f"it holds {', '.join(foreign[:3])}{' ...' if len(foreign) > 3 else ''}" if foreign else \
            f"it lacks {', '.join(sorted(n for n in kind.marks if not (p / n).exists()))}"
        raise SimError(f"{flag} {p}: not {kind.what} ({held}); --overwrite replaces only {kind.what}, "
                       f"so remove those files yourself or choose another {flag}")
    return True


def output_file(path: str | Path, *, overwrite: bool, flag: str = "--out") -> None:
    """Check that file ``path`` may be written: its folder exists and takes files, and it is not a folder,
    nor an existing file unless ``overwrite``. Raises :class:`SimError` (one line)."""
    p = Path(path)
    if p.is_dir():
        raise SimError(f"{flag} {p}: is a folder, not a file; choose another {flag}")
    writable(p, flag, parents=False)
    if p.exists() and not overwrite:
        raise SimError(f"{flag} {p}: exists (pass --overwrite to replace it)")


def writable(path: str | Path, flag: str = "--out", *, parents: bool = True) -> None:
    """Check that ``path`` can be created (or, an existing folder, written into) by trying it.

    ``parents``: missing folders above it will be made, so the nearest existing
    one must take a new entry; otherwise its own folder must exist. A real
    probe (a temporary folder made and removed at once), because
    :func:`os.access` says yes to root for ``/proc`` and read-only mounts.
    """
    p = Path(path).absolute()
    above = p.parent
    while parents and not above.exists():
        above = above.parent  # "/" always exists
    if not above.exists():
        raise SimError(f"{flag} {path}: its folder {above} does not exist")
    if not above.is_dir():
        raise SimError(f"{flag} {path}: {above} is a file, not a folder")
    for d in (above, p) if p.is_dir() else (above,):
        try:
            os.rmdir(tempfile.mkdtemp(prefix=".rnnplan-probe-", dir=d))
        except OSError as e:
            raise SimError(f"{flag} {path}: cannot write in {d} ({e.strerror or type(e).__name__})") from None
