"""The embedded vehicle's MAVLink port (a mixin of :class:`mission.vehicle.sim.Vehicle`).

Its listening connection (``udpin:`` / ``tcpin:``, MAVLink 2, signed when the vehicle has a
key) and the URLs a GCS or MAVSDK connects with; the thread that owns the socket and the
simulation (``start()`` / ``stop()``, a context manager, or ``run()`` in the calling thread); the
loop that waits on the socket, drains what arrived and hands each message to the mission,
command or parameter server (or the stream scheduler, TIMESYNC) before the vehicle's
``_update`` advances the simulation.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported (as mission.vehicle.sim does)

import select
import threading
import time
from typing import TYPE_CHECKING, Any, Callable

from pymavlink import mavutil

from mission.vehicle.address import drop_closed_client
from mission.vehicle.commands import CommandServer
from mission.vehicle.mission_server import MissionServer
from mission.vehicle.params import ParamServer
from planner.errors import VehicleError

if TYPE_CHECKING:
    from mission.vehicle.sim import Vehicle

__all__ = ["VehiclePort"]


def _reject_unsigned(mav: Any, msg_id: int) -> bool:
    return False


class VehiclePort:
    """The port, thread and receive loop; needs the state of :class:`mission.vehicle.sim.Vehicle`
    (``kind``, ``host``, ``_requested_port``, ids, ``signing_key``, the servers, ``_update``)."""

    # ------------------------------------------------------------------ addresses
    @property
    def address(self) -> str:
        """The pymavlink URL we listen on (actual port once started)."""
        return f"{self.kind}:{self.host}:{self.port if self.port is not None else self._requested_port}"

    @property
    def connect_url(self) -> str:
        """The URL a pymavlink GCS connects with (``udpout:`` / ``tcp:``)."""
        scheme = "udpout" if self.kind == "udpin" else "tcp"
        return f"{scheme}:{self.host}:{self.port}"

    @property
    def mavsdk_url(self) -> str:
        """The URL MAVSDK's ``add_any_connection`` connects with."""
        scheme = "udpout" if self.kind == "udpin" else "tcpout"
        return f"{scheme}://{self.host}:{self.port}"

    @property
    def mav(self) -> Any:
        """pymavlink's MAVLink encoder/sender of the open connection."""
        return self._conn.mav

    # ------------------------------------------------------------------ lifecycle
    def _open(self) -> None:
        if self._conn is not None:
            raise VehicleError(f"vehicle on {self.address} is already running")
        url = f"{self.kind}:{self.host}:{self._requested_port}"
        try:
            conn = mavutil.mavlink_connection(url, source_system=self.system_id,
                                              source_component=self.component_id)
        except OSError as exc:
            raise VehicleError(f"cannot listen on {url}: {exc.strerror or exc}") from None
        sock = conn.port if self.kind == "udpin" else conn.listen
        self.port = sock.getsockname()[1]
        if self.signing_key is not None:
            conn.setup_signing(self.signing_key, sign_outgoing=True,
                               allow_unsigned_callback=_reject_unsigned, link_id=0)
        self._conn = conn
        self._stop.clear()
        self._t0 = time.monotonic()

    def _close(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.close()
            except OSError:
                pass

    def start(self) -> "Vehicle":
        """Bind and run the vehicle in a background thread; returns self."""
        self._open()
        self._thread = threading.Thread(target=self._thread_main, name=f"vehicle-{self.port}",
                                        daemon=True)
        self._thread.start()
        return self

    def _thread_main(self) -> None:
        try:
            self._loop()
        except Exception as exc:  # pragma: no cover - the loop itself failing
            self.errors.append(f"vehicle loop stopped: {type(exc).__name__}: {exc}")
        finally:
            self._close()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the vehicle's thread (or a ``run()`` in another thread) and close the port."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)  # the thread closes the port itself

    def run(self, ready: Callable[["Vehicle"], None] | None = None) -> None:
        """Run in the calling thread until :meth:`stop` (or Ctrl-C, which ends it cleanly);
        ``ready(self)`` is called once the port is bound (:attr:`port` known)."""
        self._open()
        try:
            if ready is not None:
                ready(self)
            self._loop()
        except KeyboardInterrupt:
            pass
        finally:
            self._close()

    def __enter__(self) -> "Vehicle":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    # ------------------------------------------------------------------ main loop
    def _loop(self) -> None:
        conn = self._conn
        next_due = time.monotonic()
        while not self._stop.is_set():
            timeout = min(0.005, max(0.0, next_due - time.monotonic()))
            try:
                readable, _, _ = select.select([conn.fd], [], [], timeout)
            except (OSError, ValueError):
                if self._stop.is_set():
                    break
                raise
            with self._lock:
                now = time.monotonic()
                if readable and not drop_closed_client(conn):
                    self._drain(now)
                next_due = self._update(now)

    def _drain(self, now: float) -> None:
        for _ in range(1000):
            try:
                m = self._conn.recv_msg()
            except (OSError, ValueError) as exc:  # a broken TCP peer, say
                self._error(f"receive failed: {exc}")
                return
            if m is None:
                return
            try:
                self._dispatch(m, now)
            except Exception as exc:  # never let one message kill the vehicle
                self._error(f"{m.get_type()}: {type(exc).__name__}: {exc}")

    def _dispatch(self, m: Any, now: float) -> None:
        t = m.get_type()
        if t == "BAD_DATA":
            self.rejected_packets += 1  # corrupt, or unsigned / wrongly signed when signing
            return
        peer = (m.get_srcSystem(), m.get_srcComponent())
        if peer == (self.system_id, self.component_id):
            return
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        if ts not in (0, self.system_id) or tc not in (0, self.component_id):
            return
        if t in MissionServer.HANDLED:
            self._mission.handle(m, peer, now)
        elif t in CommandServer.HANDLED:
            self._commands.handle(m, peer, now)
        elif t in ParamServer.HANDLED:
            self.param_server.handle(m, peer, now)
        elif t == "REQUEST_DATA_STREAM":  # ArduPilot's stream groups; PX4 ignores it
            self._telemetry.streams.request_data_stream(int(m.req_stream_id),
                                                        int(m.req_message_rate), bool(m.start_stop))
        elif t == "TIMESYNC" and int(m.tc1) == 0:  # a GCS's request: answer with our time
            self._telemetry.timesync(ts1=int(m.ts1))
