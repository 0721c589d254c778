"""Animated top-down replays of an episode record (GIF; matplotlib + Pillow).

:func:`episode_gif` draws the road (route centerline dashed, boundaries
solid), the frozen vehicles' boxes, and per frame: the ego box, the trail of
its path so far, the planned horizon of that step (the latest plan recorded at
or before the frame's time; none for planners that record no plans, like the
``sumo`` baseline), the stop line while a red light is shown, and a title with
the time, speed and planner. The view follows the ego (a ~60 m window), so long
routes stay readable. 800 x 360 px, readable ticks; files stay small: at most
``max_frames`` frames, one fixed palette without dithering (so each GIF
frame stores only the pixels that changed).
"""

from __future__ import annotations

import bisect
import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from sim.plot import _box, _mpl

WINDOW_M = 60.0  # width of the view that follows the ego [m]


def frame_steps(n_rows: int, every: int = 3, max_frames: int = 120) -> list[int]:
    """Row indices shown: every ``every``-th row (stride raised to keep <= ``max_frames``), always the last."""
    if n_rows <= 0:
        return []
    stride = max(1, int(every), math.ceil(n_rows / max(1, max_frames)))
    idx = list(range(0, n_rows, stride))
    if idx[-1] != n_rows - 1:
        if len(idx) >= max_frames:
            idx[-1] = n_rows - 1
        else:
            idx.append(n_rows - 1)
    return idx


COLORS = ("white", "black", "0.6", "tab:blue", "tab:orange", "tab:green", "tab:red", "red")  # all we draw


def _palette():
    """A Pillow "P" image whose palette holds :data:`COLORS`, their blends with white and a grey ramp."""
    from matplotlib.colors import to_rgb
    from PIL import Image

    cols = {(g, g, g) for g in range(0, 256, 17)}
    for c in COLORS:  # antialiased edges on the white background
        rgb = np.array(to_rgb(c))
        cols |= {tuple(int(round(255 * (a * x + 1 - a))) for x in rgb) for a in np.linspace(0.125, 1, 8)}
    flat = [v for c in sorted(cols) for v in c]
    pal = Image.new("P", (1, 1))
    pal.putpalette(flat + flat[:3] * (256 - len(cols)))
    return pal


def _writer(fps: float):
    """A PillowWriter whose frames share one fixed palette, undithered: Pillow then stores only what changed."""
    from matplotlib.animation import PillowWriter
    from PIL import Image

    class PaletteWriter(PillowWriter):
        palette = _palette()

        def grab_frame(self, **kw):
            super().grab_frame(**kw)
            self._frames[-1] = self._frames[-1].convert("RGB").quantize(palette=self.palette,
                                                                        dither=Image.Dither.NONE)

    return PaletteWriter(fps=fps)


def plan_lookup(plans: Sequence[dict]) -> Callable[[float], np.ndarray | None]:
    """``at(t)``: the ``(H, 2)`` world-frame horizon of the latest plan with ``plan["t"] <= t`` (None: none yet)."""
    ordered = sorted((p for p in plans if p.get("xy")), key=lambda p: p["t"])
    ts = [p["t"] for p in ordered]

    def at(t: float) -> np.ndarray | None:
        j = bisect.bisect_right(ts, t + 1e-9) - 1
        return np.asarray(ordered[j]["xy"], dtype=float) if j >= 0 else None

    return at


def _stop_segment(center: np.ndarray, s: float, half: float = 4.0) -> np.ndarray:
    """A ``(2, 2)`` segment across the centerline at arc length ``s``."""
    cs = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(center, axis=0), axis=1))))
    p = np.array((np.interp(s, cs, center[:, 0]), np.interp(s, cs, center[:, 1])))
    i = int(np.clip(np.searchsorted(cs, s), 1, len(center) - 1))
    d = center[i] - center[i - 1]
    n = np.array((-d[1], d[0])) / max(float(np.linalg.norm(d)), 1e-9)
    return np.array((p - half * n, p + half * n))


def episode_gif(rows: dict, meta: dict, plans: Sequence[dict], path: str | Path, every: int = 3,
                max_frames: int = 120, dpi: int = 80, fps: float | None = None,
                figsize: tuple[float, float] = (10.0, 4.5)) -> int:
    """Write the episode's top-down replay to ``path`` (GIF); returns the number of frames.

    ``rows``: the record's columns (:func:`sim.record.load_record`; ``x, y, yaw``
    are the rear axle), ``meta``: its config.json (``route``, ``objects``,
    ``vehicle``, ``scenario``, ``planner``), ``plans``: its plans.json
    (``[{"t", "xy"}]``, may be empty). One frame per ``every`` steps (fewer if
    that exceeds ``max_frames``); played at real time by default (``fps`` =
    1 / (step * stride)).
    """
    plt, _, Polygon = _mpl()
    x, y, yaw, v, t = (np.asarray(rows[k], dtype=float) for k in ("x", "y", "yaw", "v", "t"))
    steps = frame_steps(len(t), every, max_frames)
    if not steps:
        raise ValueError("episode_gif: the record has no rows")
    red = np.asarray(rows["red"], dtype=bool) if "red" in rows else np.zeros(len(t), bool)
    stop_s = np.asarray(rows["stop_s"], dtype=float) if "stop_s" in rows else np.full(len(t), np.nan)
    veh = meta["vehicle"]
    off = veh["length"] / 2 - veh["rear_overhang"]
    route = meta["route"]
    center, left, right = (np.asarray(route[k], dtype=float) for k in ("center", "left", "right"))
    stride = steps[1] - steps[0] if len(steps) > 1 else 1
    dt = float(meta.get("step_length") or (np.median(np.diff(t)) if len(t) > 1 else 0.1))
    fps = fps or max(1.0, 1.0 / (dt * stride))

    fig, ax = plt.subplots(figsize=figsize)
    ax.plot(left[:, 0], left[:, 1], "k-", lw=1.0)
    ax.plot(right[:, 0], right[:, 1], "k-", lw=1.0)
    ax.plot(center[:, 0], center[:, 1], "--", color="tab:blue", lw=0.7)
    for o in meta.get("objects", []):
        ax.add_patch(Polygon(_box(o["x"], o["y"], o["yaw"], o["length"], o["width"]), closed=True,
                             fc="0.6", ec="k", lw=0.7))
    trail, = ax.plot([], [], "-", color="tab:green", lw=1.5)
    horizon, = ax.plot([], [], "-", color="tab:orange", lw=1.5)
    stop_line, = ax.plot([], [], "-", color="red", lw=3)
    ego = Polygon(np.zeros((4, 2)), closed=True, fc="tab:red", ec="k", lw=0.8, alpha=0.85)
    ax.add_patch(ego)
    ax.set_aspect("equal", adjustable="box")
    ax.tick_params(labelsize=9)
    ax.set_xlabel("x [m]", fontsize=9)
    ax.set_ylabel("y [m]", fontsize=9)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.12, top=0.9)
    plan_at = plan_lookup(plans)
    half_w = WINDOW_M / 2
    half_h = half_w * figsize[1] / figsize[0]
    name = meta.get("scenario", {}).get("name", "")
    planner = meta.get("planner") or "?"

    writer = _writer(fps)
    with writer.saving(fig, str(path), dpi=dpi):
        for i in steps:
            cx, cy = x[i] + off * math.cos(yaw[i]), y[i] + off * math.sin(yaw[i])
            ego.set_xy(_box(cx, cy, yaw[i], veh["length"], veh["width"]))
            trail.set_data(x[: i + 1], y[: i + 1])
            hz = plan_at(t[i])
            horizon.set_data(*(hz.T if hz is not None else ([], [])))
            if red[i] and np.isfinite(stop_s[i]):
                stop_line.set_data(*_stop_segment(center, stop_s[i]).T)
            else:
                stop_line.set_data([], [])
            ax.set_xlim(cx - half_w, cx + half_w)
            ax.set_ylim(cy - half_h, cy + half_h)
            ax.set_title(f"{name} [{planner}]  t={t[i]:.1f}s  v={v[i]:.1f} m/s" + ("  RED" if red[i] else ""),
                         fontsize=8)
            writer.grab_frame()
    plt.close(fig)
    return len(steps)
