"""``rnnplan net-info NET [--edge E] [--json]``: what a scenario file needs to know about a network.

Per edge (junction-internal ones left out): its id, from and to node, lane
count and speed; per lane its index, the vehicle classes it allows (and
whether passenger cars, the ego's and the frozen vehicles' class, may use
it), its **shape length** -- the arc length of the lane's drawn shape, which
is what a scenario's ``ego.pos`` and ``objects[].pos`` are measured along
(:meth:`sim.network.Network.lane_point`), not SUMO's ``length`` attribute,
which differs on curves and is shown beside it -- its width, and its stop
line where the lane ends at a traffic light (the position along the lane, the
lane's end, and the signal's id). Then the signals: each traffic light's id
and the (non-internal) lanes it controls (a scenario's ``signals[].tls``).

Bad input (a missing or unreadable network, one without passenger lanes, an
unknown ``--edge``) is one :class:`sim.errors.SimError` line, exit 2.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def net_info(path: str | Path, edge: str | None = None) -> dict:
    """The network's edges, lanes and signals as plain data (see the module docstring); ``edge``: only that one."""
    from sim.network import VCLASS, allowed_classes, arclength, load_network

    net = load_network(path)
    edges = [net.edge(edge)] if edge is not None else net.net.getEdges(withInternal=False)
    out_edges = []
    for e in edges:
        lanes = []
        for lane in e.getLanes():
            tls = sorted({c.getTLSID() for c in lane.getOutgoing() if c.getTLSID()})
            shape = float(arclength(net.lane_shape(lane.getID()))[-1])
            lanes.append({"index": lane.getIndex(), "id": lane.getID(), "allows": allowed_classes(lane),
                          "allows_short": allowed_classes(lane, most=3),
                          VCLASS: lane.allows(VCLASS), "shape_length": round(shape, 3),
                          "sumo_length": round(float(lane.getLength()), 3), "width": round(float(lane.getWidth()), 3),
                          "speed": round(float(lane.getSpeed()), 3),
                          "stop_line": {"pos": round(shape, 3), "tls": tls} if tls else None})
        out_edges.append({"id": e.getID(), "from": e.getFromNode().getID(), "to": e.getToNode().getID(),
                          "lanes": lanes, "speed": max(la["speed"] for la in lanes),
                          f"{VCLASS}_lanes": [la["index"] for la in lanes if la[VCLASS]]})
    shown = {la["id"] for e in out_edges for la in e["lanes"]}
    signals = []
    for t in sorted(net.net.getTrafficLights(), key=lambda t: t.getID()):
        controlled = sorted({c[0].getID() for c in t.getConnections() if not c[0].getID().startswith(":")})
        if edge is None or shown & set(controlled):
            signals.append({"tls": t.getID(), "links": len({c[2] for c in t.getConnections()}),
                            "lanes": controlled})
    return {"network": str(net.path), "edges": out_edges, "signals": signals}


def table(rows: list[list[str]], indent: str = "") -> list[str]:
    """``rows`` (the first one the header) as left-aligned columns."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return [indent + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]


def render(info: dict) -> str:
    """:func:`net_info`'s data as text: an edge table, each edge's lanes under it, then the signals."""
    from sim.network import VCLASS

    lines = [f"{info['network']}: {len(info['edges'])} edge(s), {len(info['signals'])} signal(s)",
             "positions in scenario files (ego.pos, objects[].pos) are arc lengths along a lane's shape: "
             "'shape m' below ('sumo m' is SUMO's length attribute)", ""]
    for e in info["edges"]:
        cars = ", ".join(map(str, e[f"{VCLASS}_lanes"])) or "none"
        lines += table([["edge", "from", "to", "lanes", "speed m/s", f"{VCLASS} lanes"],
                        [e["id"], e["from"], e["to"], str(len(e["lanes"])), f"{e['speed']:.2f}", cars]])
        rows = [["lane", "allows", VCLASS, "shape m", "sumo m", "width m", "speed m/s", "stop line"]]
        for la in e["lanes"]:
            stop = la["stop_line"]
            rows.append([str(la["index"]), la["allows_short"], "yes" if la[VCLASS] else "no", f"{la['shape_length']:.2f}",
                         f"{la['sumo_length']:.2f}", f"{la['width']:.2f}", f"{la['speed']:.2f}",
                         f"at {stop['pos']:.2f} m (tls {', '.join(stop['tls'])})" if stop else "-"])
        lines += table(rows, indent="    ") + [""]
    if info["signals"]:
        lines += ["signals"] + table([["tls", "links", "controlled lanes"]] + [
            [s["tls"], str(s["links"]), ", ".join(s["lanes"])] for s in info["signals"]], indent="    ")
    else:
        lines.append("signals: none")
    return "\n".join(lines)


def cmd_net_info(args: argparse.Namespace) -> int:
    info = net_info(args.net, args.edge)
    print(json.dumps(info, indent=2) if args.json else render(info))
    return 0


def register(subparsers) -> None:
    """Add the ``net-info`` subcommand."""
    n = subparsers.add_parser("net-info", help="a network's edges, lanes, stop lines and signals (for scenario files)",
                              description="Print a SUMO network's edges (id, from/to, lanes, speed), per lane its "
                                          "index, allowed classes (passenger: yes/no), shape length (what scenario "
                                          "positions are measured along), width and stop line, and its traffic "
                                          "lights with the lanes they control.")
    n.add_argument("net", metavar="NET", help="a .net.xml (or .net.xml.gz)")
    n.add_argument("--edge", default=None, metavar="E", help="only this edge (and the signals of its lanes)")
    n.add_argument("--json", action="store_true", help="the same as one JSON object")
    n.set_defaults(func=cmd_net_info)
