"""Stage bookkeeping of the live scheduler (a mixin of :class:`mission.flight.scheduler.Scheduler`).

Which stages have started, been missed or closed; the decision of each (:mod:`mission.flight.stage_plan`:
y_k*(l) with the stage's own uniform, or the baked DO item); the attacks and detections the
vehicle reported (they may arrive before the stage's MISSION_CURRENT: the vehicle reports them the
moment the leg starts, so they are kept per seq and applied when the stage opens); the detection
count l and the stopping state per flown edge (Eq. V_k - lvl1); and the stage costs (field
accounting, :func:`mission.flight.stage_plan.flown_costs`).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from mission.flight.attacker import nominal_cell
from mission.flight.records import StageDecision
from mission.link.io import tlog_time
from mission.link.items import is_nav_command
from mission.link.output_watch import CONFIRM_GRACE, stage_confirmation, unconfirmed_text
from mission.flight.stage_plan import decide, flown_costs, stage_costs
from mission.flight.stage_truth import applied_cell, judge_stages, with_truth
from mission.flight.stage_truth import unconfirmed_text as truth_text

if TYPE_CHECKING:
    from mission.flight.scheduler import Scheduler

    _Base = Scheduler
else:
    _Base = object

from mission.flight.progress import ProgressRules, ScheduleOutcome, noticed_silence

__all__ = ["ScheduleOutcome", "StageBook", "OFF_LEG_NOTE", "noticed_silence", "ProgressRules"]

#: A stage decided farther than this (m) from its leg gets a note (position cross-check).
OFF_LEG_NOTE = 50.0
_DEG = math.pi / 180.0 * 6378137.0


class StageBook(ProgressRules, _Base):
    """Stage state of a :class:`~mission.flight.scheduler.Scheduler` (uses its attributes)."""

    def _decision_for(self, idx: int) -> tuple[Any, bool]:
        p, k = self.keys[idx]
        game = self.route.edge_game(self.mission.edges[p])
        policy = getattr(self, "defend_policy", None)
        if self.live:
            return decide(game, k, self.l[p], self.u[(p, k)], stopped=self.stopped[p],
                          policy=policy), False
        d = decide(game, k, 0, self.u[(p, k)], policy=policy)
        return d, bool(self.bake[p][k - 1]) if self.bake is not None else d.defend

    def _new_decision(self, idx: int, source: str, note: str = "") -> StageDecision:
        p, k = self.keys[idx]
        e = self.mission.edges[p]
        a, b = self.mission.path[p], self.mission.path[p + 1]
        d, baked_defend = self._decision_for(idx)
        defend = d.defend if self.live else baked_defend
        if source == "missed":       # nothing sent: as the vehicle last acknowledged it
            defend = bool(self.cm_on if self.cm_on is not None else self.cm_acked)
            if self.cm_on is None:
                note = "; ".join(x for x in (note, "the last switch was never acknowledged: "
                                             "the countermeasure may have been either way") if x)
        lat, lon, alt, vt = self.pos[:4]
        off = self._off_leg(idx)
        if off > OFF_LEG_NOTE and source != "missed":
            note = "; ".join(x for x in (note, f"position {off:.0f} m off the stage's leg") if x)
        return StageDecision(p, int(e), (self.rm.node_ids[a], self.rm.node_ids[b]), k,
                             self.seq_of[idx], self.now(), vt, lat, lon, alt, self.l[p],
                             d.defend_probability, self.u[(p, k)], bool(defend), self.stopped[p],
                             source, off_leg=off, note=note,
                             decided=bool(d.defend) if source == "missed" else None)

    def _off_leg(self, idx: int) -> float:
        """Cross-check with GLOBAL_POSITION_INT: distance (m) from the last known position to the
        stage's leg (the previous NAV item -> the stage's end waypoint); NaN if unknown."""
        lat, lon, alt = self.pos[:3]
        seq = self.seq_of[idx]
        prev = next((it for it in reversed(self.mission.items[:seq]) if is_nav_command(it.command)
                     and (it.x or it.y)), None)
        if prev is None or not math.isfinite(lat):
            return math.nan
        b = self.mission.items[seq]
        east = lambda it: (it.y / 1e7 - lon) * _DEG * math.cos(math.radians(lat))
        north = lambda it: (it.x / 1e7 - lat) * _DEG
        A = (east(prev), north(prev), (prev.z if prev.frame != 5 else alt) - alt)
        B = (east(b), north(b), b.z - alt)
        AB = [y - x for x, y in zip(A, B)]
        n2 = sum(c * c for c in AB)
        t = 0.0 if n2 == 0 else max(0.0, min(1.0, -sum(a * c for a, c in zip(A, AB)) / n2))
        return math.sqrt(sum((a + t * c) ** 2 for a, c in zip(A, AB)))

    def _start(self, idx: int, late: bool) -> None:
        if self.open_idx is not None:
            self._close(self.open_idx)
        for j in range(self.next_idx, idx):
            self._miss(j)
        self.next_idx, self.open_idx, self.release_at = idx + 1, idx, None
        source = "baked" if not self.live else ("late" if late else "live")
        dec = self._new_decision(idx, source, "commanded after a link loss" if late else "")
        if not self.live:
            item = self.mission.do_seq_of_stage.get(self.keys[idx])
            dec = replace(dec, command=f"mission item {item}" if item is not None else None)
        self.decisions[idx] = dec
        self._notify("on_stage", dec)
        self._opened_at[idx] = self._msg_wall
        if self.live:
            text, ack, sends, secs = self._command(dec.defend, dec.seq)
            self._opened_at[idx] = self._first_send or self._msg_wall
            self.decisions[idx] = replace(self.decisions[idx], command=text, ack=ack,
                                          attempts=sends, ack_seconds=secs)
            self._believe(dec.defend, ack, sends)
        else:
            self.cm_on = self.cm_acked = dec.defend
        self._apply_flags(idx)
        if self.stage_hook is not None and self.live:
            for kind, seq in self.stage_hook(self.decisions[idx], self.cm_on is True):
                self._on_report(kind, seq)

    def _on_stop(self, idx: int) -> None:
        """The edge-game just stopped during the open stage: the countermeasure goes off now."""
        if self.live and self.cm_on is not False and idx == self.open_idx:
            text, ack, sends, _ = self._command(False)
            self._believe(False, ack, sends)
            self.decisions[idx] = replace(self.decisions[idx], release=text, release_ack=ack)

    def _close(self, idx: int) -> None:
        d = self.decisions.get(idx)
        if d is None:             # Ctrl-C while the stage was being decided: nothing to close
            if self.open_idx == idx:
                self.open_idx, self.release_at = None, None
            return
        if d.closed:
            return
        if d.stopped:
            cost = self._after_cost(idx)
        else:
            cost = flown_costs(self.route, self.mission.edges,
                               [(d.path_index, d.stage, d.defend, d.attack, d.detected)])[0][0]
        cm = getattr(self, "countermeasure", None)
        measured = cm.stage_fields(d, self) if cm is not None else {}
        self.decisions[idx] = d = replace(d, closed=True, cost=cost, **measured)
        self._closed_at[idx] = self._msg_wall
        self._confirm(idx)
        d = self.decisions[idx]
        if self.open_idx == idx:
            self.open_idx, self.release_at = None, None
        self._notify("on_stage", d)

    def _confirm(self, idx: int, grace: float = 0.0) -> None:
        """Was the commanded state reported by the vehicle during stage ``idx`` (up to its close
        + ``grace`` s, not past the flight's end)? Records ``confirmed`` and the measured
        ``switch_latency`` (:func:`mission.link.output_watch.stage_confirmation`, the rule the
        .tlog rebuild applies), judged on the arrival stamps of the messages (the .tlog's: the
        moment a busy loop handles a message is not part of the rule)."""
        d, watch = self.decisions[idx], self.watch
        if watch is None or not watch.can_confirm or d.missed or d.confirmed:
            return
        start = self._opened_at.get(idx, self._wall_t0 + d.t)
        end = self._closed_at.get(idx, self._msg_wall)
        if grace:
            until = self._done_wall if self._done_wall is not None else self._msg_wall
            end = max(end, min(end + grace, until))
        ok, lat = stage_confirmation(watch, d.defend, start, end,
                                     d.detected and self.stage_hook is None)
        self.decisions[idx] = replace(d, confirmed=ok, switch_latency=lat)

    def _flag_unconfirmed(self) -> None:
        """End of the flight: every stage judged in the vehicle's time on all the reports
        (:mod:`mission.flight.stage_truth`, the rule the .tlog rebuild applies); a stage whose
        samples did not all show the decided state is flagged (once)."""
        if self._unconfirmed_flagged or self.watch is None or not self.watch.can_confirm:
            return
        self._unconfirmed_flagged = True
        for i in sorted(self.decisions):
            self._confirm(i, grace=CONFIRM_GRACE)     # the wall-clock switch latency
        idxs = sorted(self.decisions)
        truths = judge_stages(self.timeline, self.mission, [self.decisions[i] for i in idxs])
        for i, truth in zip(idxs, truths):
            # (the final judgement is the result's; an observer was told each stage at its close)
            self.decisions[i] = d = with_truth(self.decisions[i], truth)
            if d.confirmed is False:
                self.event("UNCONFIRMED", truth_text(self.watch.types, d), d.seq, i)

    def _after_cost(self, idx: int) -> float:
        p, k = self.keys[idx]
        game = self.route.edge_game(self.mission.edges[p])
        if game.stop == "zero":
            return 0.0
        S = stage_costs(self.rm, self.mission.edges[p])
        return float(S[k - 1][nominal_cell(game, S.shape[1:])])

    def _start_end(self) -> None:
        """The end action started: close the path's stages (unseen ones missed), countermeasure off."""
        if not self._close_path():
            return
        if self.live and self.cm_on is not False:
            text, ack, _, _ = self._command(False)
            self.event("END_OFF", f"{text} {ack}: countermeasure off for the end action")
        self.cm_on = False  # (baked: the mission's last DO item switched it off)

    def outcome(self) -> ScheduleOutcome:
        """The record so far: stages in flight order (closed), events, positions, losses."""
        if self.open_idx is not None:
            if not self.done:
                self._msg_wall = tlog_time()     # (the rebuild: the end of the log)
            self._close(self.open_idx)
        self._reconcile_missed()
        if self.done or self.ended:
            self._flag_unconfirmed()
        idxs = sorted(self.decisions)
        outs = [(self.decisions[i].path_index, self.decisions[i].stage,
                 applied_cell(self.decisions[i]), self.decisions[i].attack,
                 self.decisions[i].detected) for i in idxs]
        for i, (cost, _) in zip(idxs, flown_costs(self.route, self.mission.edges, outs)):
            if self.decisions[i].cost != cost:
                self.decisions[i] = replace(self.decisions[i], cost=cost)
        stages = tuple(self.decisions[i] for i in idxs)
        return ScheduleOutcome(
            stages=stages, events=tuple(self.events), positions=tuple(self.positions),
            missed=tuple((d.path_index, d.stage) for d in stages if d.missed),
            link_losses=tuple(tuple(x) for x in self.link_losses),
            detections=sum(d.detected for d in stages), completed=self.completed,
            message=self.message, cm_on=self.cm_on)

    def _reconcile_missed(self) -> None:
        if self.vehicle_events is None:
            return
        try:
            log = self.vehicle_events()
        except Exception:  # noqa: BLE001 - best effort
            return
        seen = {(ev.kind, ev.seq) for ev in log if ev.kind in ("ATTACK", "DETECTED")}
        for i, d in list(self.decisions.items()):
            if not d.missed:
                continue
            a, det = ("ATTACK", d.seq) in seen, ("DETECTED", d.seq) in seen
            if (a, det) != (d.attack, d.detected):
                self.decisions[i] = replace(d, attack=a or d.attack, detected=det or d.detected,
                                            note=d.note + "; attack/detection from the vehicle's log")
