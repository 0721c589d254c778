"""``rnnplan report DIR``: the evaluation report, rebuilt from the episode records alone.

:func:`build_report` reads ``DIR/batch.json`` (optional: planner and episode
order, and which runs are still pending) and every episode folder
``DIR/episodes/<planner>/<group>/<name>/``: a finished one (``trajectory.csv``
+ ``config.json``) has its metrics RECOMPUTED with
:func:`sim.record.compute_metrics` (``metrics.json`` is never read), a failed
one holds ``error.json`` (``{"reason", "kind"}``). It writes, each file
atomically:

- ``summary.json``: per planner (``planners``), per paper scenario
  (``suite.paper``) and scenario file (``suite.scenarios``) and per group (``groups``), see :func:`summarize`; its
  wall-clock figures (when it was built, plan latency per planner) in
  ``timing``, so that the rest is the same when the same batch runs twice;
- ``episodes.csv``: one row per episode x planner (:data:`CSV_COLUMNS`);
- ``report.md`` and ``report.html`` (self-contained: images as base64 data
  URIs, no external CSS or JS), with the figures under ``DIR/figures/``.

Counting rules. An episode that failed with an error of kind ``setup_error``
(the episode could not be set up: the same for every planner) or
``record_error`` (its files cannot be read) is listed but left out of the
rates. Any other error (``planner_error``, ``sumo_error``, ``crash``) counts
as a failed episode: not passed, score 0 in the mean score, no trajectory for
the collision, off-road, progress and latency statistics, which are over the
finished episodes. Rates have Wilson 95% intervals, means a 95% interval of
the mean (:mod:`sim.metrics`). Metrics that older records lack (score,
progress, ...) are None and shown as "–".
"""

from __future__ import annotations

import argparse
import base64
import csv
import html
import io
import json
import os
import re
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from sim.criteria import GOOD_ENDINGS
from sim.errors import SimError

CSV_COLUMNS = ("planner", "group", "episode", "passed", "reason", "score", "progress_m", "collision", "offroad",
               "min_clearance", "cte_mean", "plan_ms_p50", "plan_ms_p95", "executed_cost", "error", "cause")
UNCOUNTED_ERRORS = ("setup_error", "record_error")
TIMING_STATS = ("plan_ms_p50", "plan_ms_p95", "plan_ms_max")  # summary.json's timing.planners.<planner>
PAPER = "paper"
SCENARIOS = "scenarios"  # the group of users' scenario files (evaluate --scenarios)
SUITE_GROUPS = {PAPER: "Paper suite", SCENARIOS: "Scenario files"}  # groups reported scenario by scenario
# whose paper suite the report draws and replays (else the first planner): the default planner,
# sim.planners.DEFAULT_PLANNER, written out so that building a report never imports torch
GIF_PLANNER = "default"
DASH = "–"
MAX_LISTED = 100  # pending runs named in summary.json


# ---- reading the records ---------------------------------------------------------------------------------
@dataclass
class Episode:
    """One episode x planner: recomputed ``metrics`` and the record, or the ``error`` of a failed run."""

    planner: str
    group: str
    name: str
    dir: Path
    metrics: dict | None = None
    error: dict | None = None
    plan_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))  # finite plan times [ms] of its steps

    @property
    def id(self) -> str:
        return f"{self.group}/{self.name}"

    @property
    def counted(self) -> bool:
        """Whether the episode is in the rates (every finished one; errors but setup/record errors)."""
        return self.error is None or self.error.get("kind") not in UNCOUNTED_ERRORS

    @property
    def passed(self) -> bool:
        return bool(self.metrics and self.metrics.get("passed"))

    def get(self, key: str) -> Any:
        return self.metrics.get(key) if self.metrics else None

    def load(self) -> tuple[dict, dict, list]:
        """``(rows, meta, plans)`` read again (records are not kept in memory: a batch has thousands)."""
        from sim.record import load_record

        return load_record(self.dir)

    @property
    def reason(self) -> str | None:
        return self.error.get("reason") if self.error else self.get("reason")

    @property
    def cause(self) -> str | None:
        """Why it failed (None if it passed): error kind, end reason, or the first failed criterion check."""
        if self.error:
            return f"error:{self.error.get('kind') or 'unknown'}"
        m = self.metrics
        if m.get("passed"):
            return None
        if m.get("collision"):
            return "collision"
        if m.get("offroad"):
            return "offroad"
        reason = str(m.get("reason") or "")
        if reason not in GOOD_ENDINGS:
            return reason.split(":")[0] or "unknown"
        for c in m.get("criteria") or []:
            for name, chk in (c.get("checks") or {}).items():
                if not chk.get("ok"):
                    return f"{c.get('kind')}.{name}"
        return "unknown"


def _subdirs(d: Path) -> list[Path]:
    return sorted(p for p in d.iterdir() if p.is_dir() and not p.name.startswith("."))


def _read_episode(planner: str, group: str, d: Path) -> Episode | None:
    from sim.record import compute_metrics, load_record, timing_metrics

    ep = Episode(planner, group, d.name, d)
    if (d / "error.json").is_file():
        try:
            ep.error = dict(json.loads((d / "error.json").read_text()))
        except (ValueError, TypeError) as e:
            ep.error = {"kind": "record_error", "reason": f"unreadable error.json: {e}"}
        return ep
    if not ((d / "trajectory.csv").is_file() and (d / "config.json").is_file()):
        return None  # not an episode folder (or one being written)
    try:
        rows, meta, plans = load_record(d)
        ep.metrics = {**compute_metrics(rows, meta), **timing_metrics(rows)}  # timings: episodes.csv's plan_ms_*
    except Exception as e:  # a broken record is reported, not fatal for the report
        ep.error = {"kind": "record_error", "reason": f"{type(e).__name__}: {e}"}
        return ep
    ms = np.asarray(rows["plan_ms"], dtype=float)
    ep.plan_ms = ms[np.isfinite(ms)]
    return ep


def read_batch(d: Path) -> dict:
    p = d / "batch.json"
    if not p.is_file():
        return {}
    try:
        return json.loads(p.read_text())
    except ValueError as e:
        raise SimError(f"report: {p} is not valid JSON ({e})") from None


def load_episodes(d: Path, batch: dict | None = None) -> list[Episode]:
    """Every episode folder under ``d/episodes/``, ordered by planner then episode (batch.json order first)."""
    d = Path(d)
    if not d.is_dir():
        raise SimError(f"report: no such folder: {d}")
    root = d / "episodes"
    eps = [ep for pdir in (_subdirs(root) if root.is_dir() else []) for gdir in _subdirs(pdir)
           for edir in _subdirs(gdir) if (ep := _read_episode(pdir.name, gdir.name, edir)) is not None]
    if not eps:
        raise SimError(f"report: no episodes in {d} (expected {root}/<planner>/<group>/<name>/)")
    batch = batch or {}
    p_order = _order(batch.get("planners") or [])
    e_order = _order(e.get("id") for e in batch.get("episodes") or [])
    from sim.scenario import PAPER_SUITE

    paper = _order(PAPER_SUITE)
    eps.sort(key=lambda e: (p_order.get(e.planner, len(p_order)), e.planner,
                            e_order.get(e.id, len(e_order)), e.group != PAPER, e.group,
                            paper.get(e.name, len(paper)) if e.group == PAPER else 0, e.name))
    return eps


def _order(items: Iterable) -> dict:
    out: dict = {}
    for x in items:
        out.setdefault(x, len(out))
    return out


def _unique(items: Iterable) -> list:
    return list(_order(items))


# ---- statistics ------------------------------------------------------------------------------------------
def _num(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


def _rate(k: int, n: int) -> tuple[float | None, list | None]:
    from sim.metrics import wilson_ci

    if n == 0:
        return None, None
    lo, hi = wilson_ci(k, n)
    return k / n, [_num(lo), _num(hi)]


def _mean(values: Iterable) -> tuple[float | None, list | None]:
    """``(mean, [lo, hi])`` of the numbers among ``values`` (None, or a missing metric's other type, skipped)."""
    from sim.metrics import mean_ci

    m, lo, hi = mean_ci([v for v in values if isinstance(v, (int, float, np.number)) and not isinstance(v, bool)])
    return (None, None) if m is None else (_num(m), [_num(lo), _num(hi)])


def _pct(a: np.ndarray, q: float) -> float | None:
    return float(np.percentile(a, q)) if len(a) else None


def planner_stats(eps: Sequence[Episode]) -> dict:
    """The summary of one planner's episodes (see the module docstring for what counts)."""
    counted = [e for e in eps if e.counted]
    fin = [e for e in eps if e.metrics is not None]
    errors = [e for e in eps if e.error is not None]
    k = sum(e.passed for e in counted)
    out: dict = {"episodes": len(counted), "finished": len(fin), "successes": k}
    out["success_rate"], out["success_rate_ci"] = _rate(k, len(counted))
    for key in ("collision", "offroad"):
        out[f"{key}s"] = sum(bool(e.get(key)) for e in fin)
        out[f"{key}_rate"], out[f"{key}_rate_ci"] = _rate(out[f"{key}s"], len(fin))
    by = Counter(e.get("collision_by") for e in fin if e.get("collision") and (e.get("traffic") or "frozen") != "frozen")
    if by:  # moving traffic: whose front made contact (sim.metrics.collision_by; None: not decided)
        out["collision_by"] = {str(k): n for k, n in sorted(by.items(), key=lambda kv: str(kv[0]))}
    scores = [e.get("score") for e in fin if e.get("score") is not None]
    if scores:  # a planner error scores 0
        scores += [0.0] * sum(1 for e in counted if e.error is not None)
    out["score"], out["score_ci"] = _mean(scores)
    if out["score_ci"]:  # the score lives in [0, 100]
        out["score_ci"] = [min(max(c, 0.0), 100.0) if c is not None else None for c in out["score_ci"]]
    out["progress_m_mean"], out["progress_m_ci"] = _mean([e.get("progress_m") for e in fin])
    ms = np.concatenate([e.plan_ms for e in fin]) if fin else np.zeros(0)
    out.update(plan_ms_p50=_pct(ms, 50), plan_ms_p95=_pct(ms, 95), plan_ms_max=_pct(ms, 100))
    out["executed_cost_mean"], _ = _mean([e.get("executed_cost") for e in fin])
    out["errors"] = len(errors)
    out["uncounted_errors"] = len(errors) - sum(e.counted for e in errors)
    out["error_kinds"] = dict(Counter(str(e.error.get("kind")) for e in errors))
    out["failure_causes"] = dict(Counter(e.cause for e in counted if not e.passed).most_common())
    return out


def summarize(eps: Sequence[Episode], batch: dict | None = None) -> dict:
    """``summary.json``: ``planners``, ``suite.paper`` (if any), ``groups``, counts, pending runs."""
    planners = _unique(e.planner for e in eps)
    by = {p: [e for e in eps if e.planner == p] for p in planners}
    summary: dict = {"planners": {p: planner_stats(v) for p, v in by.items()}}
    for group in SUITE_GROUPS:
        suite: dict = {}
        for e in eps:
            if e.group == group:
                suite.setdefault(e.name, {})[e.planner] = {
                    "passed": e.passed, "reason": e.reason, "score": _num(e.get("score")),
                    "cause": e.cause, "error": e.error.get("kind") if e.error else None}
        if suite:
            summary.setdefault("suite", {})[group] = suite
    groups: dict = {}
    for g in _unique(e.group for e in eps):
        for p in planners:
            sel = [e for e in by[p] if e.group == g]
            if sel:
                s = planner_stats(sel)
                groups.setdefault(g, {})[p] = {k: s[k] for k in (
                    "episodes", "successes", "success_rate", "success_rate_ci", "score", "errors")}
    summary["groups"] = groups
    summary["episodes"] = len(_unique(e.id for e in eps))
    summary["runs"] = len(eps)
    have = {(e.planner, e.id) for e in eps}
    batch = batch or {}
    pending = [f"{p}/{i['id']}" for p in batch.get("planners") or [] for i in batch.get("episodes") or []
               if (p, i.get("id")) not in have]
    summary["pending"] = len(pending)
    summary["pending_runs"] = pending[:MAX_LISTED]
    from sim.planners import DEFAULT_PLANNER

    # what `--planners default` and a plain `rnnplan episode` run, so a reader knows which row is the product's
    summary["default_planner"] = DEFAULT_PLANNER
    # the random episodes' other vehicles: frozen (the paper's static obstacles) or moving (SUMO drives them)
    summary["traffic"] = (batch.get("options") or {}).get("traffic", "frozen")
    # wall-clock figures apart: the rest of the summary is the same when the same batch runs twice
    summary["timing"] = {"generated": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                         "planners": {p: {k: st.pop(k) for k in TIMING_STATS}
                                      for p, st in summary["planners"].items()}}
    return summary


# ---- output files ----------------------------------------------------------------------------------------
def _atomic(path: Path, write: Callable[[Path], None]) -> None:
    """``write(tmp)`` into a temporary file beside ``path``, then ``os.replace`` it onto ``path``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o644)  # mkstemp makes it private
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _write_text(path: Path, text: str) -> None:
    _atomic(path, lambda p: p.write_text(text))


def _csv_value(x) -> str:
    if x is None:
        return ""
    if isinstance(x, (bool, np.bool_)):
        return str(bool(x))
    if isinstance(x, (float, np.floating)):
        return format(float(x), ".6g") if np.isfinite(x) else ""
    return str(x)


def episodes_csv(eps: Sequence[Episode]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for e in eps:
        vals = {"planner": e.planner, "group": e.group, "episode": e.name, "passed": e.passed,
                "reason": e.reason, "error": e.error.get("kind") if e.error else None, "cause": e.cause}
        w.writerow([_csv_value(vals[c] if c in vals else e.get(c)) for c in CSV_COLUMNS])
    return buf.getvalue()


def _fmt(x, digits: int = 2, pct: bool = False) -> str:
    """``x`` with ``digits`` decimals, or (``pct``) as a percentage with ``digits - 2``; None -> "–"."""
    if x is None:
        return DASH
    return f"{100 * x:.{max(digits - 2, 0)}f}%" if pct else f"{x:.{digits}f}"


def _with_ci(x, ci, digits: int = 2, pct: bool = False) -> str:
    if x is None:
        return DASH
    if not ci or ci[0] is None:
        return _fmt(x, digits, pct)
    return f"{_fmt(x, digits, pct)} [{_fmt(ci[0], digits, pct)}, {_fmt(ci[1], digits, pct)}]"


# ---- figures ---------------------------------------------------------------------------------------------
class Figures:
    """Unique, file-safe names for the figures written into ``root``."""

    def __init__(self, root: Path):
        self.root = root
        self.names: set[str] = set()

    def path(self, stem: str, ext: str) -> Path:
        base = re.sub(r"[^A-Za-z0-9_.-]+", "_", stem).strip("_") or "fig"
        name, i = f"{base}.{ext}", 1
        while name in self.names:
            i += 1
            name = f"{base}-{i}.{ext}"
        self.names.add(name)
        return self.root / name


def _boxplot(data: dict[str, np.ndarray], ylabel: str, path: Path, title: str, log: bool = False,
             points: bool = False, whis=1.5) -> None:
    from sim.plot import _mpl

    plt, _, _ = _mpl()
    names = list(data)
    fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * len(names) + 2), 3.4))
    ax.boxplot([data[n] for n in names], showfliers=not points, whis=whis)
    ax.set_xticks(range(1, len(names) + 1), names, fontsize=8, rotation=20 if len(names) > 4 else 0)
    if points:
        rng = np.random.default_rng(0)
        for i, n in enumerate(names, 1):
            ax.plot(i + rng.uniform(-0.15, 0.15, len(data[n])), data[n], ".", color="tab:blue", alpha=0.6, ms=4)
    if log:
        ax.set_yscale("log")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _failure_bars(stats: dict, path: Path) -> None:
    from sim.plot import _mpl

    plt, _, _ = _mpl()
    names = list(stats)
    causes = _unique(c for s in stats.values() for c in s["failure_causes"])
    fig, ax = plt.subplots(figsize=(7.0, 0.5 * len(names) + 1.6))
    left = np.zeros(len(names))
    cmap = plt.get_cmap("tab20")
    for j, c in enumerate(causes):
        w = np.array([stats[n]["failure_causes"].get(c, 0) for n in names], dtype=float)
        ax.barh(names, w, left=left, color=cmap(j % 20), label=c)
        left += w
    ax.invert_yaxis()
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_xlabel("failed episodes")
    ax.set_title("failures by cause", fontsize=9)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _worst(eps: Sequence[Episode], k: int) -> list[Episode]:
    """The ``k`` finished episodes with the lowest score (failed, collided, off-road ones first among equals)."""
    def key(e: Episode):
        s = e.get("score")
        return (s if s is not None else (0.0 if not e.passed else 100.0), e.passed, not e.get("collision"),
                not e.get("offroad"))
    return sorted((e for e in eps if e.metrics is not None and e.get("steps")), key=key)[:k]


def _caption(e: Episode) -> str:
    verdict = "PASS" if e.passed else f"FAIL ({e.cause})"
    return f"{e.planner} · {e.id}: {verdict}, score {_fmt(_num(e.get('score')), 1)}"


# ---- the document: blocks rendered to Markdown and HTML --------------------------------------------------
def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> tuple:
    return ("table", list(header), [list(r) for r in rows])


def render_md(blocks: Sequence[tuple]) -> str:
    out = []
    for b in blocks:
        if b[0] == "h":
            out.append(f"{'#' * b[1]} {b[2]}\n")
        elif b[0] == "p":
            out.append(b[1] + "\n")
        elif b[0] == "table":
            cell = lambda s: str(s).replace("|", "\\|")  # noqa: E731
            out.append("| " + " | ".join(map(cell, b[1])) + " |")
            out.append("|" + "---|" * len(b[1]))
            out += ["| " + " | ".join(map(cell, r)) + " |" for r in b[2]]
            out.append("")
        elif b[0] == "imgs":
            out += [f"![{cap}](figures/{p.name})" for p, cap in b[1]]
            out.append("")
    return "\n".join(out) + "\n"


STYLE = """body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:13px}th,td{border:1px solid #ccc;padding:3px 8px;text-align:left}
th{background:#eee}.pass{color:#080}.fail{color:#b00}figure{display:inline-block;margin:6px;vertical-align:top}
figcaption{font-size:12px;max-width:640px}img{max-width:100%}"""


def _data_uri(path: Path) -> str:
    mime = {"png": "image/png", "gif": "image/gif"}[path.suffix[1:].lower()]
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def render_html(blocks: Sequence[tuple], title: str) -> str:
    esc = html.escape
    out = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{esc(title)}</title>"
           f"<style>{STYLE}</style></head><body>"]
    for b in blocks:
        if b[0] == "h":
            out.append(f"<h{b[1]}>{esc(b[2])}</h{b[1]}>")
        elif b[0] == "p":
            out.append(f"<p>{esc(b[1])}</p>")
        elif b[0] == "table":
            def td(s: str, tag: str = "td") -> str:
                cls = " class='pass'" if s.startswith("PASS") else " class='fail'" if s.startswith(("FAIL", "ERR")) \
                    else ""
                return f"<{tag}{cls}>{esc(str(s))}</{tag}>"
            out.append("<table><tr>" + "".join(td(h, "th") for h in b[1]) + "</tr>")
            out += ["<tr>" + "".join(td(str(c)) for c in r) + "</tr>" for r in b[2]]
            out.append("</table>")
        elif b[0] == "imgs":
            out += [f"<figure><img src='{_data_uri(p)}' alt='{esc(cap)}'><figcaption>{esc(cap)}</figcaption></figure>"
                    for p, cap in b[1]]
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def _suite_cell(r: dict | None) -> str:
    if r is None:
        return DASH
    if r["error"]:
        return f"ERROR ({r['error']})"
    # the score is nuPlan's, which knows nothing of the scenario's own checks: a FAIL may score 100
    verdict = "PASS" if r["passed"] else f"FAIL ({r['cause']})"
    return f"{verdict}, score {_fmt(r['score'], 1)}"


def _score_terms_table(eps: Sequence[Episode], planners: Sequence[str]) -> tuple | None:
    keys = _unique(f"{part}.{k}" for e in eps if e.metrics for part in ("score_multipliers", "score_terms")
                   for k in (e.get(part) or {}))
    if not keys:
        return None
    rows = []
    for p in planners:
        fin = [e for e in eps if e.planner == p and e.metrics]
        vals = []
        for key in keys:
            part, k = key.split(".", 1)
            v, _ = _mean([(e.get(part) or {}).get(k) for e in fin])
            vals.append(_fmt(v, 3))
        rows.append([p, *vals])
    return _table(["planner", *[k.split(".", 1)[1] for k in keys]], rows)


def document(d: Path, eps: Sequence[Episode], summary: dict, batch: dict, fig_dir: Path, *, worst: int = 3,
             gifs: bool = True, log: Callable[[str], None] | None = None) -> list[tuple]:
    """Write the figures into ``fig_dir`` and return the report's blocks."""
    figs = Figures(fig_dir)
    stats = {p: {**st, **summary["timing"]["planners"][p]} for p, st in summary["planners"].items()}
    planners = list(stats)
    blocks = _overview(d, eps, summary, batch, stats, figs)
    blocks += _distributions(eps, stats, figs)
    blocks += _worst_plots(eps, planners, worst, figs)
    if gifs:
        blocks += _replays(eps, planners, figs, log)
    return blocks


def _overview(d: Path, eps: Sequence[Episode], summary: dict, batch: dict, stats: dict, figs: Figures) -> list[tuple]:
    """The header, the comparison table, the suites (with their figure) and the groups."""
    planners = list(stats)
    blocks: list[tuple] = [("h", 1, f"Evaluation report: {d.name}"),
                           ("p", f"{summary['runs']} runs ({summary['episodes']} episodes x {len(planners)} planners), "
                                 f"rebuilt from the records in {d} at {summary['timing']['generated']}. "
                                 "95% intervals: Wilson for rates, of the mean for score and progress. "
                                 "Errors other than setup/record errors count as failed episodes (score 0); "
                                 "collision, off-road, progress and latency are over finished episodes.")]
    if summary["pending"]:
        more = ", ".join(summary["pending_runs"][:20]) + (" ..." if summary["pending"] > 20 else "")
        blocks.append(("p", f"{summary['pending']} runs of batch.json have no record yet: {more}"))
    if batch.get("options"):
        blocks.append(("p", "Options: " + json.dumps(batch["options"], sort_keys=True)))
    blocks += [("h", 2, "Comparison"), _table(
        ["planner", "episodes", "success [95% CI]", "collision", "off-road", "score [95% CI]", "progress m",
         "plan ms p50", "plan ms p95", "errors"],
        [[p, str(s["episodes"]), _with_ci(s["success_rate"], s["success_rate_ci"], 3, True),
          _with_ci(s["collision_rate"], s["collision_rate_ci"], 3, True),
          _with_ci(s["offroad_rate"], s["offroad_rate_ci"], 3, True), _with_ci(s["score"], s["score_ci"], 1),
          _with_ci(s["progress_m_mean"], s["progress_m_ci"], 1), _fmt(s["plan_ms_p50"]), _fmt(s["plan_ms_p95"]),
          str(s["errors"])] for p, s in stats.items()])]
    terms = _score_terms_table(eps, planners)
    if terms:
        blocks += [("h", 3, "Score multipliers and terms (means over finished episodes)"), terms]
    for group, title in SUITE_GROUPS.items():
        suite = summary.get("suite", {}).get(group)
        if not suite:
            continue
        blocks += [("h", 2, title),
                   _table(["scenario", *planners], [[name, *[_suite_cell(r.get(p)) for p in planners]]
                                                   for name, r in suite.items()])]
        gp = GIF_PLANNER if GIF_PLANNER in planners else planners[0]
        finished = [e for e in eps if e.planner == gp and e.group == group and e.metrics is not None]
        if finished:
            from sim.plot import plot_suite

            plot_suite([(*e.load(), e.metrics) for e in finished], path := figs.path(f"{group}_suite_{gp}", "png"))
            blocks.append(("imgs", [(path, f"{title.lower()}, {gp}: paths coloured by speed")]))
    blocks += [("h", 2, "Groups"), _table(["group", *planners], [
        [g, *[DASH if p not in r else f"{r[p]['successes']}/{r[p]['episodes']} "
              f"({_fmt(r[p]['success_rate'], 2, True)}), score {_fmt(r[p]['score'], 1)}" for p in planners]]
        for g, r in summary["groups"].items()])]

    return blocks


def _distributions(eps: Sequence[Episode], stats: dict, figs: Figures) -> list[tuple]:
    """Scores, failures by cause, errors and plan latency."""
    planners = list(stats)
    blocks: list[tuple] = []
    blocks.append(("h", 2, "Score distributions"))
    scores = {p: np.array([e.get("score") for e in eps if e.planner == p and e.get("score") is not None])
              for p in planners}
    scores = {p: v for p, v in scores.items() if len(v)}
    if scores:
        _boxplot(scores, "score", path := figs.path("scores", "png"), "closed-loop score per episode", points=True)
        blocks.append(("imgs", [(path, "score per finished episode, per planner")]))
    else:
        blocks.append(("p", "These records have no scores."))

    blocks.append(("h", 2, "Failures by cause"))
    causes = _unique(c for s in stats.values() for c in s["failure_causes"])
    if causes:
        blocks.append(_table(["cause", *planners], [[c, *[str(stats[p]["failure_causes"].get(c, 0))
                                                          for p in planners]] for c in causes]))
        _failure_bars(stats, path := figs.path("failures", "png"))
        blocks.append(("imgs", [(path, "failed episodes per planner by cause")]))
    else:
        blocks.append(("p", "No failed episodes."))
    errors = [e for e in eps if e.error]
    if errors:
        blocks += [("h", 3, "Errors"), _table(["planner", "episode", "kind", "counted", "reason"], [
            [e.planner, e.id, str(e.error.get("kind")), "yes" if e.counted else "no",
             str(e.error.get("reason"))[:200]] for e in errors])]

    blocks.append(("h", 2, "Plan latency"))
    lat = {p: np.concatenate([e.plan_ms for e in eps if e.planner == p and e.metrics is not None] or [np.zeros(0)])
           for p in planners}
    lat = {p: v for p, v in lat.items() if len(v)}
    if lat:
        _boxplot(lat, "plan time [ms]", path := figs.path("latency", "png"),
                 "plan latency per step (whiskers: p5, p95)", log=True, whis=(5, 95))
        blocks.append(("imgs", [(path, "plan time per step, per planner (log scale)")]))
    else:
        blocks.append(("p", "No plan timings in these records."))

    return blocks


def _worst_plots(eps: Sequence[Episode], planners: Sequence[str], worst: int, figs: Figures) -> list[tuple]:
    from sim.plot import plot_episode

    blocks: list[tuple] = []
    blocks.append(("h", 2, f"Worst episodes per planner (lowest score, {worst} each)"))
    for p in planners:
        shown = []
        for e in _worst([x for x in eps if x.planner == p], worst):
            rows, meta, plans = e.load()
            plot_episode(rows, meta, plans, path := figs.path(f"worst_{p}_{e.group}_{e.name}", "png"),
                         metrics=e.metrics)
            shown.append((path, _caption(e)))
        blocks += [("h", 3, p), ("imgs", shown) if shown else ("p", "No finished episodes.")]

    return blocks


def _replays(eps: Sequence[Episode], planners: Sequence[str], figs: Figures,
             log: Callable[[str], None] | None) -> list[tuple]:
    """Animated replays of the suites' episodes and of each planner's worst one."""
    from sim.animate import episode_gif

    blocks: list[tuple] = []
    gp = GIF_PLANNER if GIF_PLANNER in planners else planners[0]
    replays = [e for e in eps if e.planner == gp and e.group in SUITE_GROUPS and e.get("steps")]
    worst1 = [w for p in planners for w in _worst([x for x in eps if x.planner == p], 1)]
    blocks.append(("h", 2, "Replays"))
    made: dict[tuple, Path] = {}
    sections = [(f"{title} ({gp})", [e for e in replays if e.group == g]) for g, title in SUITE_GROUPS.items()]
    for title, sel in sections + [("Worst episode per planner", worst1)]:
        shown, again = [], []
        for e in sel:
            if (e.planner, e.id) in made:
                again.append(f"{e.planner} · {e.id}")
                continue
            rows, meta, plans = e.load()
            path = made[e.planner, e.id] = figs.path(f"replay_{e.planner}_{e.group}_{e.name}", "gif")
            episode_gif(rows, {**meta, "planner": e.planner}, plans, path)
            shown.append((path, _caption(e)))
            if log:
                log(f"  {path.name}: {path.stat().st_size // 1024} KB")
        if shown or again:
            blocks.append(("h", 3, title))
        if again:
            blocks.append(("p", "Shown above: " + ", ".join(again)))
        if shown:
            blocks.append(("imgs", shown))
    return blocks


def _earlier_repairs(d: Path) -> list:
    """``repaired_runs`` of the summary.json already in ``d`` ([] if none or unreadable)."""
    try:
        old = json.loads((d / "summary.json").read_text())
        runs = old.get("repaired_runs") if isinstance(old, dict) else None
    except (OSError, ValueError):
        return []
    return [str(r) for r in runs] if isinstance(runs, list) else []


def build_report(d: str | Path, *, worst: int = 3, gifs: bool = True,
                 log: Callable[[str], None] | None = None, repaired: Sequence[str] | None = None) -> dict:
    """Rebuild ``summary.json``, ``episodes.csv``, ``report.md``, ``report.html`` and ``figures/`` in ``d``.

    ``repaired``: the runs ``evaluate --resume`` ran again because their
    record did not load or was a setup error (``summary.json``'s
    ``repaired`` count and ``repaired_runs``); None (``rnnplan report``)
    keeps those of the summary.json already there. Returns the summary as
    written. Raises :class:`SimError` when ``d`` is missing or holds no episode.
    """
    from sim.record import atomic_dir, write_json

    d = Path(d)
    if worst < 0:
        raise SimError(f"report: --worst must be >= 0, got {worst}")
    batch = read_batch(d) if d.is_dir() else {}
    eps = load_episodes(d, batch)
    summary = summarize(eps, batch)
    runs = _earlier_repairs(d) if repaired is None else list(repaired)
    summary["repaired"] = len(runs)
    summary["repaired_runs"] = runs[:MAX_LISTED]
    with atomic_dir(d / "figures") as fig_dir:
        blocks = document(d, eps, summary, batch, fig_dir, worst=worst, gifs=gifs, log=log)
        page = render_html(blocks, f"rnnplan report: {d.name}")
    _atomic(d / "summary.json", lambda p: write_json(p, summary))
    _write_text(d / "episodes.csv", episodes_csv(eps))
    _write_text(d / "report.md", render_md(blocks))
    _write_text(d / "report.html", page)
    return json.loads((d / "summary.json").read_text())


# ---- command line ----------------------------------------------------------------------------------------
def cmd_report(args: argparse.Namespace) -> int:
    d = Path(args.dir)
    s = build_report(d, worst=args.worst, gifs=not args.no_gifs, log=print)
    for name, p in s["planners"].items():
        print(f"{name:24s} {p['successes']}/{p['episodes']} passed ({_fmt(p['success_rate'], 3, True)}), "
              f"score {_fmt(p['score'], 1)}, errors {p['errors']}")
    print(f"-> {d / 'report.html'}")
    return 0


def register(subparsers) -> None:
    """Add the ``report`` subcommand."""
    r = subparsers.add_parser("report", help="rebuild an evaluation's report from its episode records",
                              description="Read DIR/episodes/<planner>/<group>/<name>/ (metrics recomputed from "
                                          "trajectory.csv + config.json) and write DIR/summary.json, "
                                          "DIR/episodes.csv, DIR/report.md, DIR/report.html and DIR/figures/.")
    r.add_argument("dir", metavar="DIR", help="an evaluate output folder")
    r.add_argument("--worst", type=int, default=3, help="trajectory plots of this many worst episodes per planner")
    r.add_argument("--no-gifs", action="store_true", help="skip the animated replays (faster)")
    r.set_defaults(func=cmd_report)
