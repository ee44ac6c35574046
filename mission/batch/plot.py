"""Figures and tables of a batch's results (``secure-route plot``): the paper's Tables I/II and
sensitivity figures from ``missions/batch-tables.toml`` / ``batch-sensitivity.toml``.

Rows are grouped by job (the ``[[job]]`` table's name). In each group the first numeric swept
key is the x axis (``generate.n``, ``r1``, ``r2``, ``stages.S-T``...), the other swept keys make
one line each (``solver``, ``r2``, ``stages.S-1,1-T``...), and repeats (seeds) are averaged
(error bars: standard error). Each group gives one PNG with three panels: W_NE / L_SEA (Tables I
and II), P(the defender flies Algorithm 1's path) and P(the attacker attacks an edge of it) (the
sensitivity figures), and one printed table. A group with ``solver`` swept also reports the
largest relative difference of W_NE between solvers on the same roadmap (enumerate == exact).
"""

from __future__ import annotations

import itertools
import math
import os
import re
from dataclasses import dataclass

from planner.errors import BatchError

from mission.batch.results import read_rows

__all__ = ["PlotResult", "plot_results", "METRICS", "TRACK_METRICS"]

METRICS = (("ratio", "W_NE / L_SEA"),
           ("p_shortest", "P(defender flies Algorithm 1's path)"),
           ("p_attack_shortest_edge", "P(attack on an edge of that path)"))
TRACK_METRICS = (("p_track", "P(defender flies {track})"),
                 ("p_attack_track", "P(attack on an edge of {track})"))


@dataclass(frozen=True)
class PlotResult:
    """Files written and tables printed by :func:`plot_results`."""

    figures: tuple
    summary: str
    tables: list


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _mean_se(vals: list) -> tuple[float, float]:
    vals = [float(v) for v in vals if _number(v) and math.isfinite(v)]
    if not vals:
        return math.nan, math.nan
    m = sum(vals) / len(vals)
    if len(vals) < 2:
        return m, 0.0
    var = sum((v - m) ** 2 for v in vals) / (len(vals) - 1)
    return m, math.sqrt(var / len(vals))


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _groups(rows: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in rows:
        if r.get("status") == "ok":
            out.setdefault(str(r.get("job") or r.get("name")), []).append(r)
    return out


def _axes(rows: list[dict]) -> tuple[str | None, list[str]]:
    keys: list[str] = []
    for r in rows:
        for k in (r.get("sweep") or {}):
            if k not in keys:
                keys.append(k)
    numeric = [k for k in keys if all(_number((r.get("sweep") or {}).get(k)) for r in rows)]
    x = numeric[0] if numeric else None
    return x, [k for k in keys if k != x]


def _solver_check(rows: list[dict], lines: list[str]) -> dict | None:
    """Largest relative |W_NE difference| between solvers for the same job otherwise."""
    if "solver" not in lines:
        return None
    same: dict = {}
    for r in rows:
        sw = {k: v for k, v in (r.get("sweep") or {}).items() if k != "solver"}
        key = (repr(sorted(sw.items())), r.get("seed"))
        same.setdefault(key, []).append(r)
    worst, pairs = 0.0, 0
    for rs in same.values():
        vals = [float(r["value"]) for r in rs if _number(r.get("value"))]
        if len(vals) > 1:
            pairs += 1
            worst = max(worst, (max(vals) - min(vals)) / max(1.0, abs(vals[0])))
    solvers = sorted({str((r.get("sweep") or {}).get("solver")) for r in rows})
    return {"solvers": solvers, "groups": pairs, "max_rel_diff": worst}


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", name).strip("_")[:100] or "group"


def plot_results(results: str | os.PathLike, out_dir: str | os.PathLike) -> PlotResult:
    """Draw each job group of a batch's results against its swept parameter.

    Parameters
    ----------
    results : ``results.csv``, ``results.jsonl``, or the batch's results folder.
    out_dir : folder for the PNG files (created).

    Returns
    -------
    PlotResult
        ``figures`` (PNG paths), ``summary`` (the printed tables), ``tables`` (the same as
        dicts: group, x, lines, rows of means).

    Raises
    ------
    BatchError
        No results at ``results``, no finished row, or matplotlib missing.

    References
    ----------
    Tables I and II (W_NE / L_SEA against N), the sensitivity figures of Section IV
    (P(pi_def), P(e_att) against r1, r2 and the stages K_e), Algorithm 1.
    """
    src = os.fspath(results)
    if not os.path.exists(src):
        raise BatchError("no such results file or folder", path=src)
    rows = read_rows(src)
    groups = _groups(rows)
    if not groups:
        raise BatchError("no finished (ok) rows to plot", path=src)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise BatchError(f"plot needs matplotlib (pip install -e .[plot]): {exc}") from None
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    figures, tables, text = [], [], []
    for name, grows in groups.items():
        x, lines = _axes(grows)
        series = _series(grows, x, lines)
        metrics = _metrics(grows)
        table = _group_table(name, grows, x, lines, series, metrics)
        tables.append(table)
        text.append(_render(table))
        if x is None:
            continue
        figures.append(_draw_group(plt, name, grows, x, lines, series, metrics, out_dir))
    summary = "\n\n".join(text)
    with open(os.path.join(out_dir, "summary.txt"), "w", encoding="utf-8") as f:
        f.write(summary + "\n")
    return PlotResult(figures=tuple(figures), summary=summary, tables=tables)



def _series(grows: list[dict], x: str | None, lines: list[str]) -> dict[tuple, dict]:
    """A group's rows by line (the values of ``lines``), then by x value."""
    series: dict[tuple, dict] = {}
    for r in grows:
        sw = r.get("sweep") or {}
        lk = tuple(sw.get(k) for k in lines)
        series.setdefault(lk, {}).setdefault(sw.get(x) if x else None, []).append(r)
    return series


def _group_table(name: str, grows: list[dict], x: str | None, lines: list[str],
                 series: dict[tuple, dict], metrics: list[tuple[str, str]]) -> dict:
    """A group's summary table: the mean and standard error of each metric per line and x."""
    table = {"group": name, "x": x, "lines": lines, "jobs": len(grows), "rows": [],
             "metrics": [m for m, _ in metrics]}
    for lk, by_x in series.items():
        for xv in sorted(by_x, key=lambda v: (v is None, v if _number(v) else str(v))):
            rs = by_x[xv]
            entry = {"line": dict(zip(lines, lk)), "x": xv, "jobs": len(rs)}
            for m, _ in metrics:
                entry[m], entry[m + "_se"] = _mean_se([r.get(m) for r in rs])
            table["rows"].append(entry)
    check = _solver_check(grows, lines)
    if check:
        table["solver_check"] = check
    return table


def _draw_group(plt, name: str, grows: list[dict], x: str, lines: list[str],
                series: dict[tuple, dict], metrics: list[tuple[str, str]], out_dir: str) -> str:
    """Draw one group (a panel per metric, a line per ``lines`` value) to a PNG; its path."""
    ncol = 3
    nrow = -(-len(metrics) // ncol)
    fig, axs = plt.subplots(nrow, ncol, figsize=(5 * ncol, 4 * nrow), squeeze=False)
    panels = list(axs.flat)
    for ax in panels[len(metrics):]:
        ax.set_visible(False)
    markers = itertools.cycle("os^vD<>p*")
    for lk, by_x in series.items():
        xs = sorted(by_x)
        label = ", ".join(f"{k}={_fmt(v)}" for k, v in zip(lines, lk)) or None
        mk = next(markers)
        for ax, (m, title) in zip(panels, metrics):
            stats = [_mean_se([r.get(m) for r in by_x[xv]]) for xv in xs]
            ax.errorbar(xs, [s[0] for s in stats], yerr=[s[1] for s in stats], marker=mk,
                        capsize=2, label=label, linewidth=1.2, markersize=4)
    for ax, (m, title) in zip(panels, metrics):
        ax.set_xlabel("N (nodes)" if x == "generate.n" else x)
        ax.set_title(title, fontsize=10)
        ax.grid(True, alpha=0.3)
        if m != "ratio":
            ax.set_ylim(-0.02, 1.02)
    if lines:
        axs[0][0].legend(fontsize=8)
    fig.suptitle(f"{name} ({len(grows)} jobs)")
    fig.tight_layout()
    path = os.path.join(out_dir, f"{_safe(name)}.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

def _metrics(rows: list[dict]) -> list[tuple[str, str]]:
    """The panels of a group: METRICS, and the tracked path's two when the jobs track one."""
    track = next((r.get("track") for r in rows if r.get("p_track") is not None), None)
    extra = [(m, t.format(track=track)) for m, t in TRACK_METRICS] if track else []
    return list(METRICS) + extra


_HEAD = {"ratio": "W_NE/L_SEA", "p_shortest": "P(shortest)",
         "p_attack_shortest_edge": "P(attack on it)", "p_track": "P(track)",
         "p_attack_track": "P(attack on track)"}


def _render(table: dict) -> str:
    head = [f"{table['group']}: {table['jobs']} jobs"
            + (f", x = {table['x']}" if table["x"] else "")
            + (f", lines: {', '.join(table['lines'])}" if table["lines"] else "")]
    cols = list(table["lines"]) + ([table["x"]] if table["x"] else []) + [
        "jobs"] + [_HEAD[m] for m in table["metrics"]]
    body = []
    for e in table["rows"]:
        cells = [_fmt(e["line"][k]) for k in table["lines"]]
        if table["x"]:
            cells.append(_fmt(e["x"]))
        cells += [str(e["jobs"])] + [f"{e[m]:.4f}" for m in table["metrics"]]
        body.append(cells)
    widths = [max(len(c), *(len(b[i]) for b in body)) for i, c in enumerate(cols)]
    lines = head + ["  " + "  ".join(c.rjust(w) for c, w in zip(cols, widths))]
    lines += ["  " + "  ".join(c.rjust(w) for c, w in zip(b, widths)) for b in body]
    chk = table.get("solver_check")
    if chk:
        lines.append(f"  solvers {' vs '.join(chk['solvers'])}: max |W_NE difference| / W_NE "
                     f"= {chk['max_rel_diff']:.2e} over {chk['groups']} roadmaps")
    return "\n".join(lines)
