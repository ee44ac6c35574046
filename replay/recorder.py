"""Rerun recordings of a secure mixed route: what is logged, where, and how it opens.

``record_plan(route, rrd=...)`` writes one recording (application id ``secure-route``, a
dedicated ``rr.RecordingStream``, never the global one) with the roadmap in 3D and on the map
coloured by the defender's edge usage and marked with the attacker's marginals (Eq. MGZS-sol),
Algorithm 1's path, the sampled path, the bar charts of the mixed strategies and, per edge, the
stage policies y_k*[D], z_k*[A] and values V_k of its edge-game (Eq. V_k - lvl1) on the
``stage`` timeline (that content: :mod:`replay.plan_log`). Entity paths and colours live in
``replay.entities``; the layout in ``replay.blueprint``; the viewer process in ``replay.viewer``.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import rerun as rr

from . import entities as ent
from .blueprint import build_blueprint
from .errors import ReplayError
from .viewer import ViewerProcess, spawn_viewer

__all__ = ["PlanRecording", "RecordingSetup", "record_plan", "recording_for", "attach", "log_plan",
           "policy_edges", "MAX_POLICY_EDGES", "MAX_LABELS"]

from .plan_log import MAX_LABELS, MAX_POLICY_EDGES, log_plan, policy_edges  # noqa: F401


@dataclass(frozen=True)
class RecordingSetup:
    """A recording stream with its sinks, as made by :func:`recording_for`."""

    stream: rr.RecordingStream
    rrd: str | None
    viewer: ViewerProcess | None
    policy_edges: tuple[int, ...]

    def close(self, timeout: float = 60.0) -> None:
        """Flush everything to the sinks (file footer included) and disconnect.

        Raises
        ------
        ReplayError
            A sink could not take the data (e.g. the viewer went away); the file, if any,
            is still complete.
        """
        try:
            self.stream.flush(timeout_sec=timeout)
        except Exception as exc:
            where = self.viewer.url if self.viewer is not None else (self.rrd or "recording")
            text = " ".join(str(exc).split())[:200]
            written = f"; {self.rrd} was written" if self.rrd else ""
            raise ReplayError(f"{where}: could not send the recording ({text}){written}") from None
        finally:
            self.stream.disconnect()


@dataclass(frozen=True)
class PlanRecording:
    """What :func:`record_plan` wrote."""

    rrd: str | None                    # file written (None: viewer only / caller's stream)
    viewer: ViewerProcess | None       # viewer started for ``spawn=True`` (end it with .stop())
    entities: tuple[str, ...]          # entity paths logged
    policy_edges: tuple[int, ...]      # edges whose stage policies were logged
    all_policies: bool                 # policies for every edge (else only used/attacked ones)
    labels: bool                       # every node/edge labelled
    seconds: float
    messages: tuple[str, ...] = field(default=())


def new_stream() -> rr.RecordingStream:
    """A dedicated recording stream (never rerun's global one)."""
    stream = rr.RecordingStream(ent.APPLICATION_ID, recording_id=uuid.uuid4())
    if not stream.is_enabled():
        raise ReplayError("rerun logging is disabled (environment RERUN=off): nothing would be "
                          "recorded")
    return stream


def check_output(rrd) -> str | None:
    """The .rrd path as a string, after checking it can be written (one-line ReplayError)."""
    if rrd is None:
        return None
    path = os.fspath(rrd)
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise ReplayError(f"{path}: cannot write the recording: directory {parent} "
                          "does not exist")
    if os.path.isdir(path):
        raise ReplayError(f"{path}: cannot write the recording: is a directory")
    if not os.access(path if os.path.exists(path) else parent, os.W_OK):
        raise ReplayError(f"{path}: cannot write the recording: permission denied")
    return path


def recording_for(route, *, rrd: str | os.PathLike | None = None, spawn: bool = False,
                  flight_panels: Sequence = (), max_policy_edges: int = MAX_POLICY_EDGES,
                  viewer: ViewerProcess | None = None) -> RecordingSetup:
    """A dedicated ``secure-route`` recording stream for ``route``, sinks and blueprint attached.

    Parameters
    ----------
    route : planner.route.SecureRoute (the blueprint needs its roadmap and edge set).
    rrd : write the recording to this file (with the default blueprint and a footer).
    spawn : start a viewer on 127.0.0.1 (``replay.viewer.spawn_viewer``) and stream to it.
    flight_panels : extra blueprint views (the flight recorder's).
    viewer : an already running viewer to stream to (instead of ``spawn``).

    Returns
    -------
    RecordingSetup (call ``.close()`` when done).

    Raises
    ------
    ReplayError
        The file cannot be written, rerun logging is disabled (``RERUN=off``), or no viewer.
    """
    edges = policy_edges(route, max_edges=max_policy_edges)
    blueprint = build_blueprint(route, policy_edges=edges, flight_panels=flight_panels)
    return attach(blueprint, rrd=rrd, spawn=spawn, viewer=viewer, policy_edges=edges)


def attach(blueprint: Any, *, rrd: str | os.PathLike | None = None, spawn: bool = False,
           viewer: ViewerProcess | None = None, policy_edges: tuple = ()) -> RecordingSetup:
    """A new stream with its sinks (the .rrd file, the given or a spawned viewer) and
    ``blueprint`` attached; a viewer spawned here is stopped again if attaching fails.

    Raises
    ------
    ReplayError
        The file cannot be written, rerun logging is disabled, or the sinks cannot be attached.
    """
    stream = new_stream()
    path = check_output(rrd)
    spawned = spawn and viewer is None
    if spawned:
        viewer = spawn_viewer()
    sinks = ([rr.FileSink(path)] if path is not None else []) + \
        ([rr.GrpcSink(viewer.url)] if viewer is not None else [])
    if sinks:
        try:
            stream.set_sinks(*sinks, default_blueprint=blueprint)
        except Exception as exc:
            if spawned:
                viewer.stop()
            raise ReplayError(f"{path or viewer.url}: cannot attach the recording: "
                              f"{' '.join(str(exc).split())[:200]}") from None
    return RecordingSetup(stream=stream, rrd=path, viewer=viewer, policy_edges=policy_edges)


def record_plan(route, *, rrd: str | os.PathLike | None = None, spawn: bool = False,
                sample=None, recording: rr.RecordingStream | None = None,
                viewer: ViewerProcess | None = None,
                max_policy_edges: int = MAX_POLICY_EDGES,
                max_labels: int = MAX_LABELS) -> PlanRecording:
    """Record a secure mixed route (``secure-route plan --rrd FILE`` / ``--spawn``).

    Parameters
    ----------
    route : planner.route.SecureRoute
    rrd : file to write (``.rrd``).
    spawn : open a viewer (bound to 127.0.0.1) and stream to it.
    sample : planner.route.SampledPath to draw (the path to fly), optional.
    recording : log into this stream instead (its owner set the sinks and blueprint and
        closes it); ``rrd``/``spawn``/``viewer`` must then be unset.
    viewer : stream to this already running viewer (``replay.viewer.spawn_viewer``).
    max_policy_edges, max_labels : size limits, see :func:`policy_edges` / ``MAX_LABELS``.

    Returns
    -------
    PlanRecording

    Raises
    ------
    ReplayError
        Cannot write / spawn (see :func:`recording_for`).

    References
    ----------
    Eq. (MGZS-sol) (path and attack mixes), Eq. (V_k - lvl1) (stage policies and values),
    Algorithm 1 (the heuristic path).
    """
    t0 = time.perf_counter()
    if recording is not None:
        if rrd is not None or spawn or viewer is not None:
            raise ReplayError("record_plan: pass either recording= or rrd=/spawn=/viewer=, "
                              "not both")
        setup = None
        stream = recording
        edges = policy_edges(route, max_edges=max_policy_edges)
    else:
        if rrd is None and not spawn and viewer is None:
            raise ReplayError("record_plan: nothing to record to (give rrd=FILE or spawn=True)")
        setup = recording_for(route, rrd=rrd, spawn=spawn, viewer=viewer,
                              max_policy_edges=max_policy_edges)
        stream = setup.stream
        edges = setup.policy_edges
    try:
        logged, messages, labels = log_plan(stream, route, sample=sample, policy_edges=edges,
                                            max_labels=max_labels)
    finally:
        if setup is not None:
            setup.close()
    return PlanRecording(rrd=None if setup is None else setup.rrd,
                         viewer=None if setup is None else setup.viewer,
                         entities=tuple(logged), policy_edges=tuple(edges),
                         all_policies=len(edges) == route.roadmap.n_edges, labels=labels,
                         seconds=time.perf_counter() - t0, messages=tuple(messages))


# -- what is logged -------------------------------------------------------------------------------
