"""Where the simulated vehicle listens: loopback ``udpin:`` / ``tcpin:`` addresses only.

Default ``udpin:127.0.0.1:14560``: away from 14550 (where a GCS such as QGroundControl or
MAVProxy listens for PX4) and 14540 (MAVSDK's API port), so it can run next to them.
"""

from __future__ import annotations

import ipaddress
import socket
from typing import Any

from planner.errors import VehicleError

__all__ = ["DEFAULT_LISTEN", "LISTEN_HELP", "parse_listen", "drop_closed_client"]

DEFAULT_LISTEN = "udpin:127.0.0.1:14560"
LISTEN_HELP = "use udpin:127.0.0.1:PORT, tcpin:127.0.0.1:PORT, udp://:PORT or tcpin://127.0.0.1:PORT"


def parse_listen(url: str) -> tuple[str, str, int]:
    """Split a listening URL into ``(kind, host, port)``, kind ``"udpin"`` or ``"tcpin"``.

    Parameters
    ----------
    url : str
        ``udpin:H:P`` / ``udp:H:P`` / ``tcpin:H:P`` (pymavlink) or ``udp://[H]:P`` /
        ``udpin://[H]:P`` / ``tcpin://[H]:P`` (MAVSDK); an empty host means 127.0.0.1;
        port 0 picks a free port.

    Returns
    -------
    (kind, host, port) : (str, str, int)

    Raises
    ------
    VehicleError
        Not a listening form, a bad port, or a host that is not a loopback address.
    """
    text = str(url).strip()
    if "://" in text:
        scheme, rest = text.split("://", 1)
        kind = {"udp": "udpin", "udpin": "udpin", "tcpin": "tcpin"}.get(scheme.lower())
    else:
        scheme, _, rest = text.partition(":")
        kind = {"udp": "udpin", "udpin": "udpin", "tcpin": "tcpin"}.get(scheme.lower())
    if kind is None or not rest:
        raise VehicleError(f"listen URL {url!r}: the vehicle must listen ({LISTEN_HELP})")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise VehicleError(f"listen URL {url!r}: bad or missing :PORT ({LISTEN_HELP})")
    host = host or "127.0.0.1"
    if host == "localhost":
        host = "127.0.0.1"
    try:
        loopback = ipaddress.IPv4Address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise VehicleError(f"listen URL {url!r}: host {host!r} is not a loopback IPv4 address "
                           "(the simulated vehicle binds 127.0.0.0/8 only)")
    return kind, host, int(port_text)


def drop_closed_client(conn: Any) -> bool:
    """A ``tcpin`` connection whose client hung up goes back to listening; True if it did.

    pymavlink's ``mavtcpin`` takes an orderly EOF for "no data yet" and keeps the dead socket
    (it re-listens only after a send or receive *fails*), so a GCS that reconnects would not be
    accepted while the vehicle sends nothing: peek, and on EOF close it and listen again.
    """
    port = getattr(conn, "port", None)
    listen = getattr(conn, "listen", None)
    if port is None or listen is None:
        return False
    try:
        if port.recv(1, socket.MSG_PEEK) != b"":
            return False
    except (BlockingIOError, InterruptedError):
        return False
    except OSError:
        pass                                   # reset by the peer: drop it as well
    port.close()
    conn.port = None
    conn.fd = listen.fileno()
    return True
