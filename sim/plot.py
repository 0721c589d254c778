"""Episode plots (matplotlib, Agg backend; imported lazily by the CLI).

:func:`plot_episode` writes one run's figure: road geometry (target
centerline dashed, road boundaries solid, the lane markings between the
route's car lanes dotted where the record's network can be read), the frozen
vehicles' boxes, the stop line when a red light was shown, the ego path
coloured by speed with its box at the start and end, a few planned horizons;
speed and controls over time beneath. :func:`plot_suite` puts several runs'
trajectory panels in a grid with one legend and one speed colorbar; each
panel's title says what was checked and which check failed.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Polygon

    return plt, LineCollection, Polygon


def _box(cx: float, cy: float, yaw: float, length: float, width: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = length / 2, width / 2
    local = np.array(((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)))
    return local @ np.array(((c, s), (-s, c))) + (cx, cy)


def _lane_markings(meta: dict) -> list[np.ndarray]:
    """The lines between neighbouring car lanes of the record's route edges ``[(N, 2) [m], ...]``: each
    lane's left edge (its shape offset by half its width), but the leftmost lane's. Empty where the
    record names no network or it cannot be read here (a record copied from another machine)."""
    sc = meta.get("scenario", {})
    try:
        from sim.network import arclength, load_network

        net = load_network(sc["network"])
        lines = []
        for edge in sc.get("route", []):
            for lane in net.car_lanes(edge)[:-1]:
                length = float(arclength(net.lane_shape(lane.getID()))[-1])
                pos = np.linspace(0.0, length, max(2, int(length) + 1))  # every metre or so
                lines.append(net.lane_points(lane.getID(), pos, np.full(len(pos), lane.getWidth() / 2))[0])
        return lines
    except Exception:  # a figure without markings beats no figure; the record itself is unaffected
        return []


def draw_trajectory(ax, rows: dict, meta: dict, plans: Sequence[dict] = (), title: str | None = None,
                    colorbar: bool = True, norm=None):
    """Draw the road, lane markings, frozen boxes, ego path (coloured by |speed| [m/s], on ``norm`` where
    given) and planned horizons on ``ax``; returns the path's LineCollection (None: no path)."""
    plt, LineCollection, Polygon = _mpl()
    route = meta["route"]
    center, left, right = (np.asarray(route[k]) for k in ("center", "left", "right"))
    ax.plot(left[:, 0], left[:, 1], "k-", lw=1.2, label="road boundary")
    ax.plot(right[:, 0], right[:, 1], "k-", lw=1.2)
    for i, m in enumerate(_lane_markings(meta)):
        ax.plot(m[:, 0], m[:, 1], ":", color="0.45", lw=0.9, label="lane marking" if i == 0 else None)
    ax.plot(center[:, 0], center[:, 1], "--", color="tab:blue", lw=0.8, label="target centerline")
    from sim.metrics import moving as moving_traffic

    moving = moving_traffic(meta)
    for i, o in enumerate(meta.get("objects", [])):
        ax.add_patch(Polygon(_box(o["x"], o["y"], o["yaw"], o["length"], o["width"]), closed=True,
                             fc="0.85" if moving else "0.6", ec="0.5" if moving else "k", lw=0.8,
                             label=("vehicle at the start" if moving else "frozen vehicle") if i == 0 else None))
    for i, o in enumerate(meta.get("objects_end", []) if moving else []):  # near the ego at the last step
        ax.add_patch(Polygon(_box(o["x"], o["y"], o["yaw"], o["length"], o["width"]), closed=True,
                             fc="0.45", ec="k", lw=0.8, label="vehicle at the end" if i == 0 else None))
    x, y, v = (np.asarray(rows[k], dtype=float) for k in ("x", "y", "v"))
    veh = meta["vehicle"]
    off = veh["length"] / 2 - veh["rear_overhang"]
    red = np.asarray(rows.get("red", np.zeros(len(x))), dtype=bool)
    if red.any():
        stop_s = np.asarray(rows["stop_s"], dtype=float)[red][0]
        cs = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(center, axis=0), axis=1))))
        i = int(np.clip(np.searchsorted(cs, stop_s) - 1, 0, len(center) - 2))
        d = center[i + 1] - center[i]
        n = np.array((-d[1], d[0])) / np.linalg.norm(d)
        p = center[i] + (stop_s - cs[i]) / (cs[i + 1] - cs[i]) * d
        seg = np.array((p - 4 * n, p + 4 * n))
        ax.plot(seg[:, 0], seg[:, 1], "-", color="red", lw=3, label="red light stop line")
    for i, pl in enumerate(plans):
        xy = np.asarray(pl["xy"])
        ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:orange", lw=0.7, alpha=0.7,
                label="planned horizon (every 1 s)" if i == 0 else None)
    lc = None
    if len(x) > 1:
        pts = np.stack((x, y), -1)
        segs = np.stack((pts[:-1], pts[1:]), 1)
        lc = LineCollection(segs, cmap="viridis", lw=2.5, norm=norm)
        lc.set_array(np.abs(v[:-1]))
        ax.add_collection(lc)
        if colorbar:
            plt.colorbar(lc, ax=ax, label="|speed| [m/s]", fraction=0.03)
    for j, col, name in ((0, "tab:green", "ego at the start"), (len(x) - 1, "tab:red", "ego at the end")):
        if len(x):
            ax.add_patch(Polygon(_box(x[j] + off * math.cos(rows["yaw"][j]), y[j] + off * math.sin(rows["yaw"][j]),
                                      rows["yaw"][j], veh["length"], veh["width"]), closed=True, fc="none",
                                 ec=col, lw=1.2, label=name))
    if len(x):
        pad = 12.0
        path = np.stack((x, y), -1)
        extra = [np.asarray(p["xy"]) for p in plans] + [path]
        if red.any():
            extra.append(seg)  # keep the stop line in view
        for o in meta.get("objects", []):  # and the vehicles near the path
            if np.min(np.hypot(path[:, 0] - o["x"], path[:, 1] - o["y"])) < 30.0:
                extra.append(_box(o["x"], o["y"], o["yaw"], o["length"], o["width"]))
        allp = np.concatenate(extra)
        lo, hi = allp.min(0) - pad, allp.max(0) + pad
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title, fontsize=9)
    return lc


def _title(meta: dict, metrics: dict | None) -> str:
    """``name: PASS (what was checked)`` or ``name: FAIL (the failed checks with value and limit)``; a
    random episode (no criteria): its end reason and score."""
    name = meta["scenario"]["name"]
    if not metrics:
        return name
    crit = metrics.get("criteria") or []
    if not crit:
        score = metrics.get("score")
        tail = "" if score is None else f", score {score:.0f}"
        return f"{name}: {'PASS' if metrics['passed'] else 'FAIL'} ({metrics['reason']}{tail})"
    failed = [f"{k} {c['value']:.3g} vs {c['limit']:.3g}" for cr in crit for k, c in cr.get("checks", {}).items()
              if not c.get("ok", True) and isinstance(c.get("value"), (int, float))
              and isinstance(c.get("limit"), (int, float))]
    if metrics["passed"]:
        return f"{name}: PASS ({', '.join(cr['kind'] for cr in crit)} checks)"
    return f"{name}: FAIL ({'; '.join(failed) or metrics['reason']})"


def plot_episode(rows: dict, meta: dict, plans: Sequence[dict], path: str | Path, metrics: dict | None = None) -> None:
    """Write the episode figure to ``path`` (PNG)."""
    plt, _, _ = _mpl()
    fig = plt.figure(figsize=(10, 8))
    gs = fig.add_gridspec(3, 1, height_ratios=(3, 1, 1))
    ax = fig.add_subplot(gs[0])
    draw_trajectory(ax, rows, meta, plans, title=_title(meta, metrics))
    t = np.asarray(rows["t"], dtype=float)
    a1 = fig.add_subplot(gs[1])
    a1.plot(t, rows["v"], label="speed")
    a1.plot(t, rows["vd"], "--", label="desired")
    a1.set_ylabel("m/s")
    a1.legend(fontsize=8, loc="best")
    a1.grid(alpha=0.3)
    a2 = fig.add_subplot(gs[2], sharex=a1)
    a2.plot(t, rows["accel"], label="accel [m/s²]")
    a2.plot(t, np.degrees(np.asarray(rows["steer"], dtype=float)), label="steer/heading-rate [deg]")
    a2.set_xlabel("t [s]")
    a2.legend(fontsize=8, loc="best")
    a2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_suite(runs: Sequence[tuple[dict, dict, Sequence[dict], dict | None]], path: str | Path,
               cols: int = 2, titles: Sequence[str] | None = None, same_view: bool = False) -> None:
    """One figure with each run's trajectory panel: ``runs = [(rows, meta, plans, metrics), ...]``, wide
    panels (the paper's roads are long and narrow) in ``cols`` columns, one legend above, one speed
    colorbar (the same scale in every panel) beside them; ``titles``: the panels' (default: each run's
    scenario and verdict); ``same_view``: every panel shows the same area (runs of one scenario)."""
    plt, _, _ = _mpl()
    from matplotlib.colors import Normalize

    n = len(runs)
    c = max(1, min(cols, n))
    r = max(1, math.ceil(n / c))
    speeds = [np.abs(np.asarray(rows["v"], dtype=float)) for rows, *_ in runs]
    vmax = max([float(np.nanmax(v)) for v in speeds if len(v)] + [1.0])
    norm = Normalize(0.0, vmax)
    fig, axes = plt.subplots(r, c, figsize=(7.5 * c + 1.2, 2.9 * r + 0.9), squeeze=False)
    lc = None
    for i, (ax, (rows, meta, plans, metrics)) in enumerate(zip(axes.flat, runs)):
        title = titles[i] if titles is not None else _title(meta, metrics)
        lc = draw_trajectory(ax, rows, meta, plans, title=title, colorbar=False, norm=norm) or lc
    if same_view and n:
        used = list(axes.flat)[:n]
        x0, x1 = min(a.get_xlim()[0] for a in used), max(a.get_xlim()[1] for a in used)
        y0, y1 = min(a.get_ylim()[0] for a in used), max(a.get_ylim()[1] for a in used)
        for a in used:
            a.set_xlim(x0, x1)
            a.set_ylim(y0, y1)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    handles = {}
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.tight_layout(rect=(0, 0, 0.93, 1 - 0.55 / (2.9 * r + 0.9)))
    fig.legend(handles.values(), handles.keys(), loc="upper center", ncol=min(4, len(handles)), fontsize=9,
               frameon=False)
    if lc is not None:
        cax = fig.add_axes((0.945, 0.15, 0.012, 0.7))
        fig.colorbar(lc, cax=cax, label="|speed| [m/s]")
    fig.savefig(path, dpi=110)
    plt.close(fig)
