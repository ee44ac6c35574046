"""Rerun recordings of a Monte Carlo batch (``secure-route simulate --rrd FILE``).

The plan (everything :func:`replay.recorder.record_plan` logs) plus, kept small whatever the
number of sorties: a histogram of the sortie costs, per edge the empirical mean attacked cost
next to w_e (V_0 of its edge-game, Eq. edge_weight), the cost of the first sorties and its
running mean on the ``sortie`` timeline, and a summary (mean, 95% interval, W_NE).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr

from . import entities as ent
from .blueprint import simulation_panels
from .recorder import log_plan, recording_for
from .viewer import ViewerProcess

__all__ = ["SimulationRecording", "record_simulation", "MAX_SORTIES", "histogram"]

MAX_SORTIES = 1000          # sorties whose cost is logged one by one


@dataclass(frozen=True)
class SimulationRecording:
    """What :func:`record_simulation` wrote."""

    rrd: str | None
    viewer: ViewerProcess | None
    entities: tuple[str, ...]
    sorties: int              # sorties logged one by one (the first ones)
    bins: int                 # histogram bins
    seconds: float


def histogram(costs: np.ndarray, bins: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(counts, bin edges) of the sortie costs: ``bins`` or about sqrt(N) bins (5..50); a batch
    of equal costs gets one bin of width 1 around its value."""
    c = np.asarray(costs, dtype=float)
    c = c[np.isfinite(c)]
    n = bins if bins is not None else int(np.clip(round(math.sqrt(max(c.size, 1))), 5, 50))
    if c.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(1)
    lo, hi = float(c.min()), float(c.max())
    if hi <= lo:
        return np.asarray([c.size], dtype=np.int64), np.asarray([lo - 0.5, lo + 0.5])
    return np.histogram(c, bins=int(n), range=(lo, hi))


def record_simulation(sim: Any, route: Any, rrd: str | os.PathLike | None = None, *,
                      spawn: bool = False, viewer: ViewerProcess | None = None,
                      max_sorties: int = MAX_SORTIES, bins: int | None = None
                      ) -> SimulationRecording:
    """Record a Monte Carlo batch (:func:`mission.flight.simulate.simulate`) next to its plan.

    Parameters
    ----------
    sim : mission.flight.simulate.SimulationResult
    route : planner.route.SecureRoute it was played on
    rrd : file to write; spawn / viewer : stream to a loopback viewer
    max_sorties : sorties whose cost is logged one by one
    bins : histogram bins (default about sqrt(runs), 5..50)

    Returns
    -------
    SimulationRecording

    Raises
    ------
    ReplayError
        Nothing to record to, or the file / viewer cannot be written.

    References
    ----------
    Eq. (MGZS-sol) (W_NE, the mean's target at equilibrium), Eq. (edge_weight) (w_e = V_0 of
    the edge-game, Eq. V_k - lvl1).
    """
    t0 = time.perf_counter()
    if rrd is None and not spawn and viewer is None:
        from .errors import ReplayError

        raise ReplayError("record_simulation: nothing to record to (give rrd=FILE or spawn=True)")
    setup = recording_for(route, rrd=rrd, spawn=spawn, viewer=viewer,
                          flight_panels=simulation_panels())
    stream = setup.stream
    try:
        logged, _, _ = log_plan(stream, route, policy_edges=setup.policy_edges)
        costs = np.asarray(sim.costs, dtype=float)
        counts, edges = histogram(costs, bins)
        stream.log(ent.SIM_HISTOGRAM, rr.BarChart(counts.astype(float),
                                                  abscissa=0.5 * (edges[:-1] + edges[1:]),
                                                  widths=np.diff(edges), color=ent.COST_COLOR),
                   static=True)
        emp = np.asarray([e.mean_attacked_cost for e in sim.edges], dtype=float)
        w_e = np.asarray([e.attacked_cost for e in sim.edges], dtype=float)
        stream.log(ent.SIM_EMPIRICAL, rr.BarChart(np.nan_to_num(emp, nan=0.0),
                                                  color=ent.ATTACK_COLOR), static=True)
        stream.log(ent.SIM_WE, rr.BarChart(w_e, color=ent.USE_HIGH), static=True)
        n = int(min(len(costs), max(0, int(max_sorties))))
        index = rr.TimeColumn(ent.SORTIE_TIMELINE, sequence=np.arange(1, n + 1, dtype=np.int64))
        for path, data, color, name, style in (
                (ent.SIM_COSTS, costs[:n], ent.COST_COLOR, "sortie cost", rr.SeriesPoints),
                (ent.SIM_MEAN, np.cumsum(costs[:n]) / np.arange(1, n + 1), ent.VALUE_COLOR,
                 "running mean", rr.SeriesLines)):
            kw = {"colors": [color], "names": [name]}
            if style is rr.SeriesPoints:
                kw["marker_sizes"] = [2.0]
            stream.log(path, style(**kw), static=True)
            if n:
                stream.send_columns(path, indexes=[index],
                                    columns=rr.Scalars.columns(scalars=np.asarray(data)))
        stream.log(ent.SIM_SUMMARY, rr.TextDocument(_summary(sim, route, n, edges.size - 1),
                                                    media_type=rr.MediaType.MARKDOWN),
                   static=True)
        logged += [ent.SIM_HISTOGRAM, ent.SIM_EMPIRICAL, ent.SIM_WE, ent.SIM_COSTS, ent.SIM_MEAN,
                   ent.SIM_SUMMARY]
    finally:
        setup.close()
    return SimulationRecording(rrd=setup.rrd, viewer=setup.viewer, entities=tuple(logged),
                               sorties=n, bins=int(edges.size - 1),
                               seconds=time.perf_counter() - t0)


def _summary(sim: Any, route: Any, n: int, bins: int) -> str:
    half = 1.959963984540054 * sim.stderr if math.isfinite(sim.stderr) else math.nan
    lines = [f"## Monte Carlo: {sim.runs} sorties ({sim.attacker}, {sim.accounting} accounting)",
             "", f"- mean cost {sim.mean_cost:.6g}, 95% CI [{sim.mean_cost - half:.6g}, "
             f"{sim.mean_cost + half:.6g}]",
             f"- W_NE {sim.expected_cost:.6g} (Eq. MGZS-sol); predicted {sim.predicted_cost:.6g}",
             f"- histogram: {bins} bins; the first {n} sorties on the `sortie` timeline", "",
             "### edge bars (index: edge, attacked runs, mean attacked cost, w_e)", "",
             "| bar | edge | attacked runs | empirical | w_e |", "|---|---|---|---|---|"]
    for i, e in enumerate(sim.edges):
        mean = "-" if not math.isfinite(e.mean_attacked_cost) else f"{e.mean_attacked_cost:.6g}"
        lines.append(f"| {i} | {e.from_}-{e.to} | {e.attacked_runs} | {mean} | "
                     f"{e.attacked_cost:.6g} |")
    return "\n".join(lines)
