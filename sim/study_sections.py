"""The study's sections (:mod:`sim.study`): each reads its batches, stores its numbers in ``study.data``,
draws its figures and returns its document blocks (:func:`sim.report.render_md`'s format)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from sim.report import DASH, Episode, _table
from sim.scenario import load_scenario

if TYPE_CHECKING:
    from sim.study import Study


# ---- small statistics and files --------------------------------------------------------------------------
def rate(k: int, n: int) -> dict:
    from sim.metrics import wilson_ci

    lo, hi = wilson_ci(k, n) if n else (math.nan, math.nan)
    return {"k": k, "n": n, "rate": k / n if n else None, "ci": [lo, hi]}


def mean(values: Sequence[float], lo_hi: tuple[float, float] | None = None) -> dict:
    """The mean and its 95 % t-interval, clipped to ``lo_hi`` where the values live in a range."""
    from sim.metrics import mean_ci

    m, lo, hi = mean_ci(list(values))
    if lo_hi is not None and m is not None:
        lo, hi = max(lo, lo_hi[0]), min(hi, lo_hi[1])
    return {"mean": m, "ci": [lo, hi], "n": sum(1 for v in values if v is not None and np.isfinite(v))}


def fmt_rate(r: dict) -> str:
    if not r["n"]:
        return "–"
    return f"{r['k']}/{r['n']} ({100 * r['rate']:.0f} % [{100 * r['ci'][0]:.0f}, {100 * r['ci'][1]:.0f}])"


def fmt_mean(m: dict, digits: int = 1) -> str:
    if m["mean"] is None:
        return "–"
    return f"{m['mean']:.{digits}f} [{m['ci'][0]:.{digits}f}, {m['ci'][1]:.{digits}f}]"


def score(e: Episode) -> float:
    """The episode's score, 0 for a planner error (as the report counts it)."""
    s = e.get("score")
    return float(s) if s is not None else 0.0


def paired(a: Sequence[Episode], b: Sequence[Episode]) -> dict:
    """``b`` against ``a`` on the episodes both ran: passes of each alone, the score difference b - a."""
    by = {e.id: e for e in b if e.counted}
    pairs = [(x, by[x.id]) for x in a if x.counted and x.id in by]
    return {"n": len(pairs), "a_only": sum(x.passed and not y.passed for x, y in pairs),
            "b_only": sum(y.passed and not x.passed for x, y in pairs),
            "score_diff": mean([score(y) - score(x) for x, y in pairs], (-100.0, 100.0))}


def stats(eps: Sequence[Episode]) -> dict:
    counted = [e for e in eps if e.counted]
    by = {}
    for e in counted:
        if e.get("collision") and e.get("collision_by") is not None:
            by[str(e.get("collision_by"))] = by.get(str(e.get("collision_by")), 0) + 1
    return {"success": rate(sum(e.passed for e in counted), len(counted)),
            "collision": rate(sum(bool(e.get("collision")) for e in counted), len(counted)),
            "offroad": rate(sum(bool(e.get("offroad")) for e in counted), len(counted)),
            "score": mean([score(e) for e in counted], (0.0, 100.0)), "collision_by": by}


def write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)



SWEEPS = {  # sweep -> (the paper's scenario, the ego field it sweeps, the size field giving its values)
    "reverse": ("reverse_then_forward", "h0_deg", "h0_deg"),
    "red_light": ("red_light_stop", "v0", "v0"),
}


def _plt():
    from sim.plot import _mpl

    return _mpl()[0]


def _cmd(st: Study) -> str:
    return st.command


# ---- 1. the paper's eight scenarios ----------------------------------------------------------------------
def _cell(e: Episode | None) -> str:
    if e is None:
        return DASH
    if e.error:
        return f"ERROR ({e.error.get('kind')})"
    return ("PASS" if e.passed else f"FAIL ({e.cause})") + f", score {score(e):.1f}"


def scenarios_section(st: Study, runs: dict[str, list[Episode]]) -> list[tuple]:
    from sim.plot import plot_suite

    planners = list(runs)
    blocks: list[tuple] = [("h", 2, "1. The paper's eight scenarios"),
                           ("p", "Every planner on each scenario in closed loop (SUMO, frozen objects); the check "
                                 "each must pass is the scenario's criterion (docs/scenarios.md). "
                                 f"Command: {_cmd(st)} (batch batches/suite).")]
    rows, imgs, data = [], [], {}
    for name in st.size.scenarios:
        sc = load_scenario(name)
        eps = {p: next((e for e in runs[p] if e.name == name), None) for p in planners}
        rows.append([name, f"{sc.v0:g} / {sc.h0_deg:g} / {sc.vd:g}", ", ".join(c["kind"] for c in sc.criterion)]
                    + [_cell(eps[p]) for p in planners])
        data[name] = {p: {"passed": e.passed, "score": score(e), "cause": e.cause} for p, e in eps.items()
                      if e is not None}
        done = [(p, e) for p, e in eps.items() if e is not None and e.metrics is not None]
        if done:
            path = st.figs / f"scenario_{name}.png"
            plot_suite([(*e.load(), e.metrics) for _, e in done], path, cols=1,
                       titles=[f"{p}: {_cell(e)}" for p, e in done], same_view=True)
            imgs.append((path, f"{name}: {', '.join(p for p, _ in done)} (top to bottom); path coloured by "
                               f"speed, plans every second in orange"))
    passed = {p: sum(bool(d.get(p, {}).get("passed")) for d in data.values()) for p in planners}
    st.data["scenarios"] = {"episodes": data, "passed": passed}
    blocks.append(_table(["scenario", "v0 [m/s] / h0 [deg] / vd [m/s]", "check"] + planners, rows))
    blocks.append(("p", "Passed: " + ", ".join(f"{p} {passed[p]}/{len(data)}" for p in planners) + "."))
    blocks.append(("imgs", imgs))
    return blocks


# ---- 2. the model as an optimiser ------------------------------------------------------------------------
def start_scene(name: str, cfg) -> Any:
    """The batch-1 Scene the planner sees at scenario ``name``'s first step (SUMO runs one step)."""
    from sim.loop import run_episode

    got = []

    def hold(obs, k):
        got.append(obs.scene)
        return (0.0, 0.0)

    run_episode(load_scenario(name), None, cfg, controller=hold, max_steps=1, record_cost=False)
    if not got:
        raise RuntimeError(f"scenario {name}: no first step to take a scene from")
    return got[0]


def optimiser_runs(st: Study) -> list[dict]:
    """Per scene: the amortised plan's cost, the paper's weight fine-tuning and the control optimiser
    (L-BFGS from the network's plan), each cost after every iteration; cached in ``sections/optimiser/``."""
    import torch

    from planner.checkpoint import load_planner
    from planner.config import SyntheticConfig
    from planner.model import plan_cost
    from planner.optimize import ControlOptimizer, finetune
    from planner.synthetic import generate

    torch.set_num_threads(1)
    net = load_planner(st.checkpoint)
    size = st.size
    d = st.out / "sections" / "optimiser"
    d.mkdir(parents=True, exist_ok=True)
    names = [f"scenario-{n}" for n in size.optimiser_scenarios] + [f"synthetic-{i:03d}" for i in range(size.scenes)]
    synthetic = None
    results = []
    for name in names:
        f = d / f"{name}.json"
        if f.is_file():
            results.append(json.loads(f.read_text()))
            continue
        st.log(f"study: optimiser on {name}")
        if name.startswith("scenario-"):
            scene = start_scene(name[len("scenario-"):], net.cfg)
        else:
            if synthetic is None:
                synthetic = generate(size.scenes, st.seed, net.cfg, SyntheticConfig())[0]
            scene = synthetic[int(name.rsplit("-", 1)[1])]
        torch.manual_seed(st.seed)
        c_net = float(plan_cost(scene, net.plan(scene), net.cfg)["total"])
        ft = finetune(net, scene, max_iterations=size.finetune_iterations)
        opt = ControlOptimizer(net.cfg, iterations=size.control_iterations, method="lbfgs", tol=1e-6)
        r = opt.optimize(scene, net.plan(scene))
        res = {"scene": name, "network_cost": c_net, "finetune": [float(c) for c in ft.cost_history],
               "finetune_converged": ft.converged, "control": [float(c) for c in r.history[:, 0]]}
        write_text(f, json.dumps(res) + "\n")
        results.append(res)
    return results


def to_converge(history: Sequence[float], within: float = 0.01) -> int:
    """Iterations until the running best comes within ``within`` (relative) of the run's best."""
    best = np.minimum.accumulate(np.asarray(history, dtype=float))
    final = best[-1]
    return int(np.argmax(best <= final + within * abs(final)))


def optimiser_section(st: Study, runs: list[dict]) -> list[tuple]:
    plt = _plt()
    rows, data = [], []
    for r in runs:
        ft, ct, c = r["finetune"], r["control"], r["network_cost"]
        item = {"scene": r["scene"], "network_cost": c, "finetune_best": min(ft), "finetune_iterations": len(ft),
                "finetune_to_1pct": to_converge(ft), "finetune_converged": r["finetune_converged"],
                "control_best": min(ct), "control_to_1pct": to_converge(ct)}
        data.append(item)
        rows.append([r["scene"], f"{c:.4g}", f"{item['finetune_best']:.4g} ({item['finetune_best'] / c:.2f})",
                     f"{item['finetune_to_1pct']} / {len(ft)}{'' if r['finetune_converged'] else ' (cap)'}",
                     f"{item['control_best']:.4g} ({item['control_best'] / c:.2f})", str(item["control_to_1pct"])])
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), sharey=True)
    for ax, key, title in ((axes[0], "finetune", "the paper's weight fine-tuning (Adam, lr 1e-4)"),
                           (axes[1], "control", "control optimiser (L-BFGS from the network's plan)")):
        for i, r in enumerate(runs):
            h = np.minimum.accumulate(np.asarray(r[key], dtype=float)) / r["network_cost"]
            start = r["scene"].startswith("scenario")
            ax.plot(np.arange(len(h)), h, lw=1.2 if start else 0.8, alpha=0.9, color=f"C{i}" if start else "0.6",
                    label=r["scene"] if start else ("synthetic scenes" if i == len(st.size.optimiser_scenarios)
                                                     else None))
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
        ax.set_xlabel("iteration")
        ax.set_title(title, fontsize=10)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("best cost so far / the amortised plan's cost")
    axes[0].axvspan(300, 400, color="tab:orange", alpha=0.15, label="the paper's 300-400 iterations")
    axes[0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    path = st.figs / "optimiser_curves.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    its = [d["finetune_to_1pct"] for d in data]
    st.data["optimiser"] = data
    ratio_ft = [d["finetune_best"] / d["network_cost"] for d in data]
    ratio_ct = [d["control_best"] / d["network_cost"] for d in data]
    return [("h", 2, "2. The model as a per-scene optimiser"),
            ("p", f"The paper fine-tunes the network's weights on one scene and reports convergence in 300-400 "
                  f"iterations. On {len(runs)} scenes (the first step of {len(st.size.optimiser_scenarios)} "
                  f"scenarios, and {st.size.scenes} synthetic scenes of seed {st.seed}): iterations until the "
                  f"best cost is within 1 % of the run's best, median {np.median(its):.0f} (range "
                  f"{min(its)}-{max(its)}; cap {st.size.finetune_iterations}); fine-tuning reaches a median "
                  f"{np.median(ratio_ft):.2f} of the amortised plan's cost, the control optimiser "
                  f"{np.median(ratio_ct):.2f} (cap {st.size.control_iterations} iterations). "
                  f"Command: {_cmd(st)} (sections/optimiser/)."),
            _table(["scene", "amortised cost", "fine-tuned best (ratio)", "fine-tuning: to 1 % / run",
                    "control optimiser best (ratio)", "control: to 1 %"], rows),
            ("imgs", [(path, "Best cost so far over the iterations, relative to the amortised plan (dashed); "
                             "coloured: scenario starts, grey: synthetic scenes")])]


# ---- 3. emergent behaviours ------------------------------------------------------------------------------
def sweep_files(st: Study) -> list[Path]:
    """The sweeps' scenario files in ``scenarios/``: the paper's scenario with one ego value changed (the
    red-light approach at vd = v0, so that only the light makes it stop)."""
    from sim.scenario import SCENARIO_DIR

    d = st.out / "scenarios"
    d.mkdir(parents=True, exist_ok=True)
    files = []
    for sweep, (base, key, size_key) in SWEEPS.items():
        data = json.loads((SCENARIO_DIR / f"{base}.json").read_text())
        for v in getattr(st.size, size_key):
            doc = json.loads(json.dumps(data))
            doc["ego"][key] = float(v)
            if sweep == "red_light":
                doc["vd"] = float(v)
            doc["name"] = f"{sweep}_{key}_{v:g}"
            doc["description"] = f"{data['name']} with ego.{key} = {v:g}" + (" and vd = v0" if sweep == "red_light"
                                                                              else "")
            f = d / f"{doc['name']}.json"
            text = json.dumps(doc, indent=2) + "\n"
            if not f.is_file() or f.read_text() != text:
                write_text(f, text)
            files.append(f)
    return files


def _reverse_m(e: Episode) -> float:
    """Distance driven in reverse [m]: |v| summed over the steps with v < 0, times the step length."""
    rows, meta, _ = e.load()
    v = np.asarray(rows["v"], dtype=float)
    return float(np.sum(np.clip(-v, 0.0, None)) * meta["step_length"])


def _stop_margin(e: Episode) -> float | None:
    for c in e.get("criteria") or []:
        chk = (c.get("checks") or {}).get("max_past_stop_line")
        if chk and chk.get("value") is not None:
            return -float(chk["value"])
    return None


def behaviours_section(st: Study, sweep: dict[str, list[Episode]], suite: dict[str, list[Episode]]) -> list[tuple]:
    plt = _plt()
    planners = list(sweep)
    rev = {p: [] for p in planners}
    red = {p: [] for p in planners}
    for p, eps in sweep.items():
        for e in eps:
            if e.metrics is None:
                continue
            kind, _, value = e.name.rpartition("_")
            if e.name.startswith("reverse_"):
                rev[p].append({"h0_deg": float(value), "reverse_m": _reverse_m(e), "passed": e.passed})
            elif e.name.startswith("red_light_"):
                red[p].append({"v0": float(value), "stop_margin_m": _stop_margin(e), "passed": e.passed,
                               "final_speed": e.get("final_speed")})
    for d in (rev, red):
        for p in d:
            d[p].sort(key=lambda r: next(iter(r.values())))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for i, p in enumerate(planners):  # a marker and dash each: equal results lie on top of one another
        style = dict(marker="os^dv"[i % 5], ls=("-", "--", ":", "-.")[i % 4], ms=8 - 2 * (i % 3), label=p)
        axes[0].plot([r["h0_deg"] for r in rev[p]], [r["reverse_m"] for r in rev[p]], **style)
        axes[1].plot([r["v0"] for r in red[p]], [r["stop_margin_m"] if r["stop_margin_m"] is not None else np.nan
                                                  for r in red[p]], **style)
    axes[0].set(xlabel="start heading h0 [deg]", ylabel="distance driven in reverse [m]",
                title="reverse-then-forward over h0")
    axes[1].axhline(0.0, color="red", lw=1.5, label="stop line")
    axes[1].set(xlabel="approach speed v0 = vd [m/s]", ylabel="stopped short of the line [m]",
                title="red light: stop margin over v0")
    for p, eps in suite.items():  # pass-and-return: the lateral offset along the road
        e = next((e for e in eps if e.name == "around_object" and e.metrics is not None), None)
        if e is not None:
            rows = e.load()[0]
            axes[2].plot(rows["s"], rows["lateral"], label=p)
    axes[2].set(xlabel="arc length s [m]", ylabel="lateral offset [m] (+left)",
                title="around_object: pass and return")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = st.figs / "behaviours.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    st.data["behaviours"] = {"reverse": rev, "red_light": red}
    rows_rev = [[f"{r['h0_deg']:g}"] + [next((f"{x['reverse_m']:.2f} m, {'PASS' if x['passed'] else 'FAIL'}"
                                              for x in rev[p] if x["h0_deg"] == r["h0_deg"]), DASH)
                                        for p in planners] for r in rev[planners[0]]]
    rows_red = [[f"{r['v0']:g}"] + [next((f"{_m(x['stop_margin_m'])}, {'PASS' if x['passed'] else 'FAIL'}"
                                          for x in red[p] if x["v0"] == r["v0"]), DASH)
                                    for p in planners] for r in red[planners[0]]]
    return [("h", 2, "3. Emergent behaviours"),
            ("p", "Reverse-then-forward: the paper's reverse_then_forward start with its heading swept "
                  "(distance driven in reverse; PASS: heading recovered and driving on). Red light: the "
                  "red_light_stop approach with vd = v0, so only the light (a row of objects at the stop line) "
                  "makes it stop (the margin is how far short of the line it stood; negative: past it). "
                  f"Command: {_cmd(st)} (batch batches/sweeps, scenario files in scenarios/)."),
            _table(["h0 [deg]"] + planners, rows_rev),
            _table(["v0 = vd [m/s]"] + planners, rows_red),
            ("imgs", [(path, "Left: reverse distance over the start heading; middle: the red-light stop margin "
                             "over the approach speed; right: the lateral profile around the parked car")])]


def _m(x: float | None) -> str:
    return DASH if x is None else f"{x:.1f} m"


# ---- 4. ablations ----------------------------------------------------------------------------------------
def _stats_row(name: str, eps: Sequence[Episode]) -> list[str]:
    s = stats(eps)
    return [name, fmt_rate(s["success"]), str(s["collision"]["k"]), str(s["offroad"]["k"]), fmt_mean(s["score"])]


def ablations_section(st: Study, runs: dict[str, list[Episode]]) -> list[tuple]:
    subject = st.size.planners[0]
    rows = [_stats_row(p, eps) for p, eps in runs.items()]
    pair_rows, data = [], {}
    for p, eps in runs.items():
        if p == subject:
            continue
        pr = paired(runs[subject], eps)
        data[p] = {**pr, **stats(eps)}
        pair_rows.append([p, str(pr["n"]), str(pr["a_only"]), str(pr["b_only"]), fmt_mean(pr["score_diff"])])
    st.data["ablations"] = {"subject": subject, "stats": {p: stats(e) for p, e in runs.items()}, "paired": data}
    return [("h", 2, "4. Ablations, paired on the same episodes"),
            ("p", f"{len(st.size.nets)} networks x {st.size.episodes} random episodes (seed {st.seed}), every "
                  f"planner on the same ones. {subject}[paper_cost]: the paper's cost (midpoint cross-track, "
                  "collision radius 5 m) in the judge; [no_t_weight]: no time weighting; [midpoint_cte]: the "
                  "paper's midpoint cross-track error. rnn is the network alone (its own cheapest mode, no "
                  "judge)" + (f": {subject} against rnn is what the exact judge adds" if subject != "rnn" else "")
                  + ". Not built: the compiled "
                  "refinement, an imitate variant (no demonstrations are used anywhere). "
                  f"Command: {_cmd(st)} (batch batches/random)."),
            _table(["planner", "success [95 % CI]", "collisions", "off-road", "score [95 % CI]"], rows),
            _table(["against " + subject, "pairs", f"only {subject} passed", "only it passed",
                    "score difference (it - subject) [95 % CI]"], pair_rows)]


# ---- 5. the static assumption ----------------------------------------------------------------------------
CONDITIONS = {"moving": "moving, seen static", "extrapolated": "moving, extrapolated"}


def static_section(st: Study, frozen: dict[str, list[Episode]], moving: dict[str, dict[str, list[Episode]]],
                   planners: Sequence[str]) -> list[tuple]:
    """``moving``: the batches of each moving condition (``moving``, ``extrapolated``), each planner's episodes."""
    rows, data = [], {}
    for p in planners:
        for cond, eps in (("frozen", frozen[p]), *((CONDITIONS[c], moving[c][p]) for c in CONDITIONS)):
            s = stats(eps)
            data.setdefault(p, {})[cond] = s
            by = ", ".join(f"{k}: {n}" for k, n in sorted(s["collision_by"].items())) or DASH
            rows.append([p, cond, fmt_rate(s["success"]), str(s["collision"]["k"]),
                         by if cond != "frozen" else DASH, fmt_mean(s["score"])])
        for c in CONDITIONS:
            data[p][f"paired_{c}"] = paired(frozen[p], moving[c][p])
    st.data["static"] = data
    pairs = "; ".join(f"{p}, {CONDITIONS[c]}: minus frozen score {fmt_mean(data[p][f'paired_{c}']['score_diff'])}, "
                      f"passed only frozen {data[p][f'paired_{c}']['a_only']}, only moving "
                      f"{data[p][f'paired_{c}']['b_only']}" for p in planners for c in CONDITIONS)
    return [("h", 2, "5. The static assumption"),
            ("p", "The same random episodes with the warm-up traffic frozen (the paper's assumption) and moving "
                  "(SUMO's drivers go on, IDM / LC2013, the ego visible to them; the planner sees every vehicle "
                  "standing where it is at each step, read by a context subscription around the ego). "
                  "Extrapolated: moving, and the planner also sees each vehicle ahead where constant velocity "
                  "takes it every 1 s over its 6 s horizon (the paper's next step for dynamic objects). "
                  "'Who hit whom': whose front made the contact (ego, other). "
                  f"Command: {_cmd(st)} (batches random, moving and extrapolated)."),
            _table(["planner", "traffic", "success [95 % CI]", "collisions", "who hit whom", "score [95 % CI]"],
                   rows),
            ("p", pairs + ".")]


# ---- 6. where it fails, by geometry ----------------------------------------------------------------------
TURN_STEP = 5.0  # [m] the spacing at which a route's turning is summed
BINS = {  # feature -> (label, unit, bin edges: [lo, hi) each)
    "turning": ("route turning over the first 150 m", "deg/100 m", (0, 5, 20, 60, 180, math.inf)),
    "lanes": ("car lanes of the start edge", "", (1, 2, 3, math.inf)),
    "junctions": ("junction passages", "", (0, 1, 2, math.inf)),
    "objects": ("vehicles within 150 m ahead", "", (0, 1, 3, 6, math.inf)),
    "heading": ("start heading error", "deg", (0, 10, 45, 90, math.inf)),
}


def features(e: Episode) -> dict[str, float]:
    """The episode's geometry: :data:`BINS`' features, from its record (and its network's lane counts)."""
    from sim.network import arclength, load_network

    rows, meta, _ = e.load()
    center = np.asarray(meta["route"]["center"], dtype=float)
    cs = arclength(center)
    s0 = float(rows["s"][0]) if len(rows["s"]) else 0.0
    # the heading every 5 m over the first 150 m ahead: decimetre steps where lane shapes meet do not count
    grid = np.arange(s0, min(s0 + 150.0, cs[-1]), TURN_STEP)
    turn = 0.0
    if len(grid) > 2:
        xy = np.stack([np.interp(grid, cs, center[:, k]) for k in (0, 1)], 1)
        yaw = np.unwrap(np.arctan2(*np.diff(xy, axis=0).T[::-1]))
        turn = float(np.degrees(np.sum(np.abs(np.diff(yaw))))) * 100.0 / max(grid[-1] - grid[0], 1.0)
    lane = [str(x) for x in rows.get("lane", [])]
    edge = str(meta["scenario"]["route"][0])
    lanes = len(load_network(meta["scenario"]["network"]).car_lanes(edge))
    junctions = sum(1 for a, b in zip([""] + lane, lane) if b.startswith(":") and not a.startswith(":"))
    objects = sum(1 for o in meta.get("objects", []) if o.get("s") is not None and s0 <= o["s"] < s0 + 150.0)
    return {"turning": turn, "lanes": lanes, "junctions": junctions, "objects": objects,
            "heading": abs(math.degrees(float(rows["heading_err"][0]))) if len(rows["heading_err"]) else 0.0}


def _bin_label(edges: Sequence[float], j: int, unit: str) -> str:
    lo, hi = edges[j], edges[j + 1]
    u = f" {unit}" if unit else ""
    if hi == math.inf:
        return f">= {lo:g}{u}"
    if unit == "":  # counts: the whole numbers the bin holds
        return f"{lo:g}" if hi - lo == 1 else f"{lo:g}-{hi - 1:g}"
    return f"{lo:g}-{hi:g}{u}"


def geometry_section(st: Study, runs: dict[str, list[Episode]]) -> list[tuple]:
    planners = [p for p in st.size.planners if p in runs]
    feats = {e.id: features(e) for e in runs[planners[0]] if e.metrics is not None}
    blocks: list[tuple] = [("h", 2, "6. Where it fails, by geometry"),
                           ("p", "The random episodes of section 4 binned by their geometry (from the records: "
                                 "the route's centerline, the start edge's lanes, the ego's lanes, the vehicles); each "
                                 "bin: its episode count, success with its interval, mean score. "
                                 f"Command: {_cmd(st)} (batch batches/random).")]
    data = {}
    for key, (label, unit, edges) in BINS.items():
        rows = []
        for j in range(len(edges) - 1):
            ids = {i for i, f in feats.items() if edges[j] <= f[key] < edges[j + 1]}
            if not ids:
                continue
            cells = []
            for p in planners:
                eps = [e for e in runs[p] if e.id in ids and e.counted]
                s = stats(eps)
                data.setdefault(key, {}).setdefault(_bin_label(edges, j, unit), {})[p] = s
                cells.append(f"{fmt_rate(s['success'])}; {fmt_mean(s['score'])}")
            rows.append([_bin_label(edges, j, unit), str(len(ids))] + cells)
        blocks.append(("p", f"By {label}:"))
        blocks.append(_table(["bin", "episodes"] + [f"{p}: success; score" for p in planners], rows))
    st.data["geometry"] = {"features": feats, "bins": data}
    return blocks


# ---- 7. the amortisation gap -----------------------------------------------------------------------------
AMORT_EVERY = 1.0      # [s] how often a closed-loop step's Scene is kept for the amortisation gap
AMORT_ITERATIONS = 25  # projected-Newton iterations of the refined plan (with the optimiser's continuation)


def amortisation_runs(st: Study) -> list[dict]:
    """The closed-loop amortisation gap: the subject driven through each optimiser scenario in SUMO; at every
    :data:`AMORT_EVERY` s with a whole horizon of the episode still ahead, in that step's Scene, the cost of
    the network's own plan, of the subject's plan, of the refined plan (projected Newton from both,
    :data:`AMORT_ITERATIONS` iterations) and of what the loop then drove over the same horizon (the record's
    states at the plan's steps, in the Scene's frame). Cached per scenario in ``sections/amortisation/``."""
    import torch

    from planner.checkpoint import load_planner
    from planner.cost import evaluate as cost_evaluate
    from planner.model import plan_cost
    from planner.optimize import CONTINUATION, ControlOptimizer, multistart
    from planner.scene import Scene
    from sim.loop import run_episode
    from sim.planners import make_planner

    torch.set_num_threads(1)
    net = load_planner(st.checkpoint)
    cfg, subject = net.cfg, st.size.planners[0]
    d = st.out / "sections" / "amortisation"
    d.mkdir(parents=True, exist_ok=True)
    results, planner = [], None
    kept = []  # (Scene, the plan the loop executes) of every step of the episode being run, in order
    for name in st.size.optimiser_scenarios:
        f = d / f"{name}.json"
        if f.is_file():
            results.append(json.loads(f.read_text()))
            continue
        st.log(f"study: amortisation gap on {name} ({subject} in closed loop)")
        sc = load_scenario(name)
        if planner is None:  # one planner for every scenario (run_episode resets it), its plans kept
            planner = make_planner(subject, st.checkpoint)
            plan = planner.plan

            def keep_plan(scene):
                kept.append((scene, plan(scene)))
                return kept[-1][1]

            planner.plan = keep_plan
        kept.clear()
        torch.manual_seed(st.seed)
        rows = run_episode(sc, planner, seed=st.seed, record_cost=False).columns()
        ratio = int(round(cfg.dynamics.dt / sc.step_length))
        t = cfg.dynamics.horizon
        every = max(1, int(round(AMORT_EVERY / sc.step_length)))
        full = [k for k in range(0, min(len(kept), len(rows["x"]) - ratio * t), every)]
        res = {"scene": name, "subject": subject, "steps": full, "t": [], "network": [],
               "subject_cost": [], "refined": [], "executed": []}
        if full:
            scenes = Scene.cat([kept[k][0] for k in full])
            u_sub = torch.cat([kept[k][1] for k in full])
            with torch.no_grad():
                u_net = net.plan(scenes)
            opt = ControlOptimizer(cfg, iterations=AMORT_ITERATIONS, method="pnewton", continuation=CONTINUATION)
            r = multistart(opt, scenes, [u_sub, u_net])
            executed = torch.stack([_executed(rows, k, ratio, t) for k in full])
            with torch.no_grad():
                res["network"] = plan_cost(scenes, u_net, cfg)["total"].tolist()
                res["subject_cost"] = plan_cost(scenes, u_sub, cfg)["total"].tolist()
                res["executed"] = cost_evaluate(scenes, executed, cfg.cost, cfg.vehicle)["total"].tolist()
            res["refined"] = r.cost.tolist()
            res["t"] = [k * sc.step_length for k in res["steps"]]
        write_text(f, json.dumps(res) + "\n")
        results.append(res)
    return results


def _executed(rows: dict, k: int, ratio: int, t: int):
    """The record's states at the plan steps of step ``k`` (rows ``k + ratio``, ..., ``k + ratio * t``) in
    that step's ego frame -> ``(T, 4)`` (x, y, yaw, v). The frame is read from row ``k``: its origin is the
    rear axle there and its +x points ``heading_err`` behind the ego's heading (sim.observe)."""
    import torch

    i = k + ratio * np.arange(1, t + 1)
    frame_yaw = rows["yaw"][k] - rows["heading_err"][k]
    c, s = math.cos(frame_yaw), math.sin(frame_yaw)
    dx, dy = rows["x"][i] - rows["x"][k], rows["y"][i] - rows["y"][k]
    yaw = np.angle(np.exp(1j * (rows["yaw"][i] - frame_yaw)))  # wrapped to (-pi, pi], as the plan's headings
    local = np.stack((c * dx + s * dy, -s * dx + c * dy, yaw, rows["v"][i]), -1)
    return torch.as_tensor(local, dtype=torch.float32)


# the closed-loop ratios of section 7, numerator over denominator: refined / network, refined / subject,
# driven / the subject's plan
_GAPS = (("refined", "network"), ("refined", "subject_cost"), ("executed", "subject_cost"))


def _over(run: dict, num: str, den: str) -> list[float]:
    """Per kept step of an :func:`amortisation_runs` record: ``run[num] / run[den]``, steps with a zero
    denominator left out."""
    return [x / n for x, n in zip(run[num], run[den]) if n > 0]


def amortisation_section(st: Study, optimiser: list[dict], closed: list[dict]) -> list[tuple]:
    plt = _plt()
    subject = st.size.planners[0]
    ratio = [min(min(r["control"]), min(r["finetune"])) / r["network_cost"] for r in optimiser]
    # per kept closed-loop step: the refined plan's cost over the network's (<= 1: the gap), over the
    # subject's, and the cost the loop drove over the plan's (open loop against closed loop)
    net_gap, sub_gap, drove = ([x for r in closed for x in _over(r, *q)] for q in _GAPS)
    fig, axes = plt.subplots(1, 2, figsize=(14, 4), gridspec_kw={"width_ratios": (1, 1.3)})
    axes[0].hist(ratio, bins=20, color="tab:blue")
    axes[0].set(xlabel="best optimised / amortised cost (open loop, one scene)", ylabel="scenes",
                title="open loop: the network's amortisation gap")
    for i, r in enumerate(closed):
        if r["t"]:
            axes[1].plot(r["t"], [x / max(n, 1e-9) for x, n in zip(r["refined"], r["network"])], "o-", ms=3,
                         color=f"C{i}", label=f"{r['scene']}: refined / network")
            axes[1].plot(r["t"], [e / max(p, 1e-9) for e, p in zip(r["executed"], r["subject_cost"])], "s--", ms=3,
                         color=f"C{i}", alpha=0.6, label=f"{r['scene']}: driven / {subject}'s plan")
    axes[1].axhline(1.0, color="k", lw=0.8, ls=":")
    axes[1].set_yscale("log")
    axes[1].set(xlabel="episode time of the plan [s]", ylabel="cost ratio (in that step's Scene)",
                title=f"closed loop ({subject} driving)")
    if any(r["t"] for r in closed):
        axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = st.figs / "amortisation.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)

    def med(x):
        return f"{np.median(x):.2f}" if x else DASH

    st.data["amortisation"] = {"open_loop_ratio": ratio, "closed_loop": closed, **{
        key: float(np.median(x)) if x else None for key, x in
        (("closed_refined_over_network_median", net_gap), ("closed_refined_over_subject_median", sub_gap),
         ("closed_driven_over_planned_median", drove))}}
    rows = [[r["scene"], str(len(r["t"]))] + [med(_over(r, *q)) for q in _GAPS] for r in closed]
    return [("h", 2, "7. The amortisation gap"),
            ("p", f"Open loop: on the {len(ratio)} scenes of section 2 the better of the two optimisers ends at a "
                  f"median {np.median(ratio):.2f} of the cost of the network's own plan (1.00: no gap). Closed loop: "
                  f"{subject} drives each scenario of section 2 in SUMO; every {AMORT_EVERY:g} s with a whole horizon "
                  f"still ahead, in that step's Scene, the network's own plan, {subject}'s plan and a refined plan "
                  f"(projected Newton from both, {AMORT_ITERATIONS} iterations) are costed, and so is what the loop "
                  f"then drove over the same horizon (the paper's cost on the executed states). Median over the "
                  f"{len(net_gap)} steps: refined / network {med(net_gap)}, refined / {subject} {med(sub_gap)}, "
                  f"driven / planned {med(drove)} (above 1: re-planning drove a costlier path than the plan "
                  f"promised). Command: {_cmd(st)}."),
            _table(["scenario", "steps", "refined / network (median)", f"refined / {subject} (median)",
                    f"driven / {subject}'s plan (median)"], rows),
            ("imgs", [(path, "Left: optimised over amortised cost per scene (open loop). Right: per kept step of "
                             "the closed loop, the refined plan's cost over the network's, and the driven "
                             "trajectory's over the plan's")])]
