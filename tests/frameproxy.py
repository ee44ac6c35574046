"""A MAVLink-aware lossy loopback proxy: drops whole frames (127.0.0.1 only).

``frame_proxy(vehicle_port, kind="tcp")`` sits between a GCS and a vehicle listening on TCP
(``tcpin``, like ArduPilot SITL's serial ports) or UDP (``udpin``)::

    GCS (proxy.url) <-> proxy <-> vehicle (tcpin:/udpin:127.0.0.1:vehicle_port)

The byte stream (TCP) or each datagram (UDP) is cut into whole MAVLink frames by
:class:`FrameSplitter` (v2: ``0xFD``, payload length + 12 bytes, + 13 when signed; v1: ``0xFE``,
length + 8; the CRC is checked with the dialect's CRC_EXTRA, so a false start byte in garbage is
skipped), and each frame is dropped with a seeded RNG per direction (``up`` = GCS -> vehicle uses
``seed``, ``down`` = ``seed + 1``), as a radio loses frames, never half of one. :meth:`cut_for`
drops every frame for a while (the connection stays up: a radio dropout, not a closed socket);
``drop_if(direction, frame) -> bool`` (settable at run time) drops chosen frames, for tests of
one particular loss (:func:`decode` reads a frame).

Reuse: the TCP proxy is :class:`tcpproxy.TcpProxy` (its accept/pump thread, one client at a
time, its ``cut(seconds)`` that closes the connection) with a frame filter in its pump; the UDP
proxy is :class:`lossproxy.LossProxy` (drop / duplicate / reorder with its RNGs) applied per
frame instead of per datagram, each kept frame forwarded as its own datagram (the GCS's fast
path reads one frame per datagram). Each runs one daemon thread, stopped by ``close()``.
"""

from __future__ import annotations

import os
import random
import socket
import time
import weakref

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.generator.mavcrc import x25crc  # noqa: E402

try:
    from lossproxy import DirectionStats, LossProxy
    from tcpproxy import TcpProxy
except ImportError:  # pragma: no cover - imported as tests.frameproxy
    from tests.lossproxy import DirectionStats, LossProxy
    from tests.tcpproxy import TcpProxy

__all__ = ["FrameSplitter", "TcpFrameProxy", "UdpFrameProxy", "frame_proxy", "decode"]

_V2, _V1 = 0xFD, 0xFE


def _crc_extra(msg_id: int) -> int | None:
    cls = mavutil.mavlink.mavlink_map.get(msg_id)
    return None if cls is None else cls.crc_extra


def decode(frame: bytes):
    """The pymavlink message of one whole frame (signature not checked), or None."""
    mav = mavutil.mavlink.MAVLink(None)
    mav.robust_parsing = True
    try:
        msgs = mav.parse_buffer(frame) or []
    except Exception:  # noqa: BLE001 - a test helper: a bad frame is no message
        return None
    return msgs[0] if msgs else None


class FrameSplitter:
    """Cut a byte stream into whole MAVLink v1/v2 frames.

    ``feed(data)`` returns the frames completed by ``data`` (bytes objects, signature included);
    bytes that start no valid frame are counted in :attr:`garbage` and dropped. A frame must pass
    its CRC with the CRC_EXTRA of pymavlink's dialect (ardupilotmega, which includes common):
    a message id the dialect does not know cannot be told from garbage and is dropped too.
    """

    def __init__(self) -> None:
        self.buf = bytearray()
        self.garbage = 0
        self.frames = 0

    @staticmethod
    def frame_length(buf: bytes | bytearray) -> int | None:
        """Length of the frame starting at ``buf[0]`` (None: not enough bytes to tell)."""
        if len(buf) < 3:
            return None
        if buf[0] == _V2:
            return buf[1] + 12 + (13 if buf[2] & 0x01 else 0)
        return buf[1] + 8

    @staticmethod
    def crc_ok(frame: bytes | bytearray) -> bool:
        if frame[0] == _V2:
            msg_id, end = frame[7] | frame[8] << 8 | frame[9] << 16, 10 + frame[1]
        else:
            msg_id, end = frame[5], 6 + frame[1]
        extra = _crc_extra(msg_id)
        if extra is None:
            return False    # no such message in the dialect: garbage that looked like a header
        crc = x25crc(bytes(frame[1:end]))
        crc.accumulate(bytes((extra,)))
        return crc.crc == (frame[end] | frame[end + 1] << 8)

    def feed(self, data: bytes) -> list[bytes]:
        self.buf += data
        out: list[bytes] = []
        buf = self.buf
        while buf:
            if buf[0] not in (_V1, _V2):
                nxt = min((i for i in (buf.find(bytes((_V2,))), buf.find(bytes((_V1,)))) if i >= 0),
                          default=len(buf))
                self.garbage += nxt
                del buf[:nxt]
                continue
            n = self.frame_length(buf)
            if n is None or len(buf) < n:
                break
            if not self.crc_ok(buf[:n]):
                self.garbage += 1      # a start byte in garbage (or a corrupt frame): resync
                del buf[:1]
                continue
            out.append(bytes(buf[:n]))
            del buf[:n]
        self.frames += len(out)
        return out


class _FrameLoss:
    """Per-direction frame dropping with seeded RNGs, and timed cuts (mixin)."""

    def _init_loss(self, drop: float | tuple[float, float], seed: int) -> None:
        self._rng = {"up": random.Random(seed), "down": random.Random(seed + 1)}
        self.stats = {"up": DirectionStats(), "down": DirectionStats()}
        self.set_loss(drop)
        self._cut_until = 0.0
        self.drop_if = None

    def set_loss(self, drop: float | tuple[float, float]) -> None:
        """Drop probability per frame: one value for both directions, or ``(up, down)``."""
        up, down = (drop if isinstance(drop, (tuple, list)) else (drop, drop))
        self.drop = {"up": float(up), "down": float(down)}

    def cut_for(self, seconds: float) -> None:
        """Drop every frame, both ways, for ``seconds`` from now (connections stay up)."""
        self._cut_until = time.monotonic() + float(seconds)

    @property
    def cutting(self) -> bool:
        return time.monotonic() < self._cut_until

    def _keep(self, direction: str, frame: bytes) -> bool:
        st = self.stats[direction]
        st.received += 1
        if time.monotonic() < self._cut_until:
            st.cut += 1
            return False
        if self.drop_if is not None and self.drop_if(direction, frame):
            st.dropped += 1
            return False
        if self._rng[direction].random() < self.drop[direction]:
            st.dropped += 1
            return False
        st.forwarded += 1
        return True


class TcpFrameProxy(_FrameLoss, TcpProxy):
    """Lossy TCP proxy: frames of the byte stream dropped whole (``url``: ``tcp:127.0.0.1:<port>``).

    Parameters
    ----------
    vehicle_port : the vehicle's ``tcpin`` port on 127.0.0.1
    drop : frame drop probability, or ``(up, down)``
    seed : RNG seed (up ``seed``, down ``seed + 1``)
    port : GCS-facing port (0: a free one)
    """

    def __init__(self, vehicle_port: int, *, drop: float | tuple[float, float] = 0.0, seed: int = 0,
                 port: int = 0):
        self._init_loss(drop, seed)
        self._splitters: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
        self.garbage = 0
        super().__init__(vehicle_port, port=port)

    def _filter(self, s: socket.socket, up: bool, data: bytes) -> bytes:  # the proxy's thread
        split = self._splitters.setdefault(s, FrameSplitter())
        before = split.garbage
        kept = b"".join(f for f in split.feed(data) if self._keep("up" if up else "down", f))
        self.garbage += split.garbage - before
        return kept


class UdpFrameProxy(LossProxy):
    """Lossy UDP proxy: each datagram split into frames, each frame dropped (or duplicated,
    reordered: :class:`lossproxy.LossProxy`'s options) on its own (``url``: ``udpout:...``)."""

    def __init__(self, vehicle_port: int, *, drop: float | tuple[float, float] = 0.0, seed: int = 0,
                 port: int = 0, **loss):
        self._cut_until = 0.0
        self.garbage = 0
        self.drop_if = None
        super().__init__(vehicle_port, drop=drop, seed=seed, port=port, **loss)

    def cut_for(self, seconds: float) -> None:
        """Drop every frame, both ways, for ``seconds`` from now."""
        self._cut_until = time.monotonic() + float(seconds)

    @property
    def cutting(self) -> bool:
        return time.monotonic() < self._cut_until

    def _handle(self, direction: str, data: bytes) -> None:  # the proxy's thread
        split = FrameSplitter()
        frames = split.feed(data)
        self.garbage += split.garbage + len(split.buf)      # a datagram holds whole frames
        for frame in frames:
            cut = time.monotonic() < self._cut_until
            if cut or (self.drop_if is not None and self.drop_if(direction, frame)):
                st = self.stats[direction]
                st.received += 1
                if cut:
                    st.cut += 1
                else:
                    st.dropped += 1
                continue
            super()._handle(direction, frame)


def frame_proxy(vehicle_port: int, *, kind: str = "tcp", drop: float | tuple[float, float] = 0.0,
                seed: int = 0, port: int = 0) -> TcpFrameProxy | UdpFrameProxy:
    """A frame-dropping proxy in front of a vehicle on ``kind`` ("tcp" or "udp") loopback."""
    if kind == "tcp":
        return TcpFrameProxy(vehicle_port, drop=drop, seed=seed, port=port)
    if kind == "udp":
        return UdpFrameProxy(vehicle_port, drop=drop, seed=seed, port=port)
    raise ValueError(f"kind must be 'tcp' or 'udp', not {kind!r}")

