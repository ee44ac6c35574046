"""Loopback TCP forwarding proxy that can cut its connections (127.0.0.1 only).

``TcpProxy`` sits between a GCS and a vehicle that listens on TCP (``tcpin``)::

    GCS (tcp:127.0.0.1:proxy.port) <-> proxy <-> vehicle (tcpin:127.0.0.1:vehicle_port)

Each accepted client gets its own upstream connection to the vehicle and bytes are pumped both
ways. :meth:`TcpProxy.cut` closes the current client and upstream sockets at once (the GCS reads
EOF) and, for the given seconds, accepts new clients and closes them at once (so a reconnect
attempt connects, hears nothing and fails). One daemon thread does everything; it stops on
:meth:`close` (or at interpreter exit).
"""

from __future__ import annotations

import select
import socket
import threading
import time

__all__ = ["TcpProxy"]

HOST = "127.0.0.1"


class TcpProxy:
    """A loopback TCP proxy with a cut switch.

    Parameters
    ----------
    vehicle_port : int
        The TCP port the vehicle listens on (127.0.0.1).
    port : int
        GCS-facing port (0: pick a free one; read :attr:`port`).

    Attributes
    ----------
    port : the GCS-facing port; url : ``tcp:127.0.0.1:<port>``
    connections : clients accepted and forwarded (refused ones not counted)
    refused : clients accepted and closed at once during a cut
    cuts : how many times :meth:`cut` closed live connections
    up_bytes, down_bytes : bytes forwarded GCS -> vehicle and vehicle -> GCS
    """

    def __init__(self, vehicle_port: int, *, port: int = 0):
        self.vehicle_addr = (HOST, int(vehicle_port))
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listen.bind((HOST, int(port)))
        self._listen.listen(4)
        self._listen.setblocking(False)
        self.port = self._listen.getsockname()[1]
        self.url = f"tcp:{HOST}:{self.port}"
        self.connections = 0
        self.refused = 0
        self.cuts = 0
        self.up_bytes = 0
        self.down_bytes = 0
        self.errors: list[str] = []
        self._pairs: dict[socket.socket, socket.socket] = {}  # both directions: a -> b and b -> a
        self._clients: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._refuse_until = 0.0
        self._cut_request: threading.Event | None = None
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._thread = threading.Thread(target=self._loop, name=f"tcpproxy-{self.port}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ control
    def cut(self, seconds: float) -> None:
        """Close the current connections now and refuse new clients for ``seconds``.

        Returns once the sockets are closed (done by the proxy's thread).
        """
        done = threading.Event()
        with self._lock:
            self._refuse_until = time.monotonic() + float(seconds)
            self._cut_request = done
        self._wake()
        if not done.wait(2.0):
            raise RuntimeError(f"tcp proxy on port {self.port}: cut not done within 2 s")

    @property
    def cutting(self) -> bool:
        """New clients are being refused right now."""
        return time.monotonic() < self._refuse_until

    def close(self) -> None:
        """Stop the thread and close every socket (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._wake()
        self._thread.join(2.0)

    def __enter__(self) -> "TcpProxy":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ thread
    def _wake(self) -> None:
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def _drop_all(self) -> None:
        socks = set(self._pairs) | set(self._clients)
        self._pairs.clear()
        self._clients.clear()
        for s in socks:
            _hard_close(s)

    def _drop_pair(self, s: socket.socket) -> None:
        other = self._pairs.pop(s, None)
        if other is not None:
            self._pairs.pop(other, None)
        for x in (s, other):
            if x is not None:
                self._clients.discard(x)
                _hard_close(x)

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self._listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.errors.append(f"accept: {exc}")
                return
            if self.cutting:
                self.refused += 1
                _hard_close(client)
                continue
            try:
                up = socket.create_connection(self.vehicle_addr, timeout=2.0)
            except OSError as exc:
                self.errors.append(f"connect to vehicle {self.vehicle_addr}: {exc}")
                _hard_close(client)
                continue
            for s in (client, up):
                s.setblocking(False)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._pairs[client], self._pairs[up] = up, client
            self._clients.add(client)
            self.connections += 1

    def _pump(self, s: socket.socket) -> None:
        dst = self._pairs.get(s)
        if dst is None:
            return
        try:
            data = s.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:  # one side closed: close both (the other side sees EOF)
            self._drop_pair(s)
            return
        up = s in self._clients
        if up:
            self.up_bytes += len(data)
        else:
            self.down_bytes += len(data)
        data = self._filter(s, up, data)
        if not data:
            return
        try:
            dst.setblocking(True)
            dst.sendall(data)
            dst.setblocking(False)
        except OSError:
            self._drop_pair(s)

    def _filter(self, s: socket.socket, up: bool, data: bytes) -> bytes:
        """What of ``data`` read from ``s`` (``up``: from the GCS) is forwarded: all of it
        (a subclass drops frames here)."""
        return data

    def _loop(self) -> None:
        try:
            while not self._stop.is_set():
                with self._lock:
                    req, self._cut_request = self._cut_request, None
                if req is not None:
                    if self._pairs:
                        self.cuts += 1
                    self._drop_all()
                    req.set()
                socks = [self._listen, self._wake_r, *self._pairs]
                try:
                    readable, _, _ = select.select(socks, [], [], 0.1)
                except (OSError, ValueError):
                    continue  # a socket closed under us: rebuild the list
                for s in readable:
                    if s is self._wake_r:
                        try:
                            self._wake_r.recv(4096)
                        except OSError:
                            pass
                    elif s is self._listen:
                        self._accept()
                    else:
                        self._pump(s)
        finally:
            self._drop_all()
            for s in (self._listen, self._wake_r, self._wake_w):
                s.close()


def _hard_close(s: socket.socket) -> None:
    """Shut down both directions (the peer reads EOF at once) and close."""
    try:
        s.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    try:
        s.close()
    except OSError:
        pass
