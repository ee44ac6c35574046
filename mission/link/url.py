"""Connection URLs (pymavlink and MAVSDK forms) and MAVLink 2 signing key files.

Signing key files: exactly 32 bytes = the raw secret key; anything else = a passphrase (first
line, surrounding whitespace stripped) hashed with SHA-256, as MAVProxy's ``signing setup
<passphrase>`` does.
"""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass

from planner.errors import LinkError

__all__ = ["LinkURL", "parse_url", "load_signing_key"]

_URL_HELP = ("use udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, DEVICE[,BAUD], "
             "or udp://[HOST]:PORT, udpin://, udpout://, tcp://, tcpin://, serial://DEVICE[:BAUD]")


@dataclass(frozen=True)
class LinkURL:
    """A parsed connection URL. ``kind``: udpin (listen), udpout, tcp (client), tcpin (server), serial."""

    kind: str
    host: str | None
    port: int | None
    device: str | None
    baud: int | None
    original: str

    def pymavlink(self) -> str:
        """The pymavlink ``mavlink_connection`` device string."""
        if self.kind == "serial":
            return str(self.device)
        return f"{self.kind}:{self.host}:{self.port}"

    def mavsdk(self) -> str:
        """The MAVSDK ``add_any_connection`` URL."""
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        scheme = {"udpin": "udpin", "udpout": "udpout", "tcp": "tcpout", "tcpin": "tcpin"}[self.kind]
        return f"{scheme}://{self.host}:{self.port}"

    def __str__(self) -> str:
        return self.original


def _host_port(url: str, text: str, *, host_required: bool, default_host: str = "0.0.0.0") -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep:
        raise LinkError(f"bad link URL {url!r}: missing :PORT ({_URL_HELP})")
    host = host.strip("[]")
    if not host:
        if host_required:
            raise LinkError(f"bad link URL {url!r}: missing host ({_URL_HELP})")
        host = default_host
    try:
        p = int(port)
    except ValueError:
        raise LinkError(f"bad link URL {url!r}: port {port!r} is not a number") from None
    if not 1 <= p <= 65535:
        raise LinkError(f"bad link URL {url!r}: port {p} outside 1..65535")
    return host, p


def _baud(url: str, text: str) -> int:
    try:
        b = int(text)
    except ValueError:
        raise LinkError(f"bad link URL {url!r}: baud rate {text!r} is not a number") from None
    if b <= 0:
        raise LinkError(f"bad link URL {url!r}: baud rate must be positive, got {b}")
    return b


def parse_url(url: str, *, baud: int | None = None) -> LinkURL:
    """Parse a pymavlink or MAVSDK style connection URL.

    Parameters
    ----------
    url : str
        pymavlink: ``udpin:H:P`` (``udp:`` is the same), ``udpout:H:P``, ``tcp:H:P``, ``tcpin:H:P``,
        a serial device ``/dev/ttyUSB0`` / ``COM3`` with ``,BAUD`` or `` --baud BAUD``.
        MAVSDK: ``udp://[H]:P`` (listen, host defaults to 0.0.0.0), ``udpin://``, ``udpout://``,
        ``tcp://H:P`` and ``tcpout://`` (client), ``tcpin://``, ``serial:///dev/ttyUSB0[:BAUD]``.
    baud : int, optional
        Serial baud rate when the URL gives none (default 57600).

    Returns
    -------
    LinkURL

    Raises
    ------
    LinkError
        The URL is not one of the forms above (the message lists them).
    """
    text = str(url).strip()
    if not text:
        raise LinkError(f"bad link URL {url!r}: empty ({_URL_HELP})")
    m = re.search(r"\s+--baud[=\s]+(\S+)\s*$", text)
    if m:
        baud = _baud(url, m.group(1))
        text = text[: m.start()].strip()
    if "://" in text:
        scheme, rest = text.split("://", 1)
        scheme = scheme.lower()
        if scheme in ("udp", "udpin"):
            h, p = _host_port(url, rest, host_required=False)
            return LinkURL("udpin", h, p, None, None, str(url))
        if scheme == "udpout":
            h, p = _host_port(url, rest, host_required=True)
            return LinkURL("udpout", h, p, None, None, str(url))
        if scheme in ("tcp", "tcpout"):
            h, p = _host_port(url, rest, host_required=True)
            return LinkURL("tcp", h, p, None, None, str(url))
        if scheme == "tcpin":
            h, p = _host_port(url, rest, host_required=False)
            return LinkURL("tcpin", h, p, None, None, str(url))
        if scheme == "serial":
            dev, b = rest, None
            m = re.match(r"^(.*?):(\d+)$", rest)
            if m:
                dev, b = m.group(1), _baud(url, m.group(2))
            if not dev:
                raise LinkError(f"bad link URL {url!r}: missing serial device ({_URL_HELP})")
            return LinkURL("serial", None, None, dev, b or baud or 57600, str(url))
        raise LinkError(f"bad link URL {url!r}: unknown scheme {scheme!r} ({_URL_HELP})")
    head, sep, rest = text.partition(":")
    kind = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpin": "tcpin"}.get(head.lower())
    if kind and sep:
        h, p = _host_port(url, rest, host_required=kind in ("udpout", "tcp"))
        return LinkURL(kind, h, p, None, None, str(url))
    if text.startswith("/") or re.match(r"^COM\d+", text, re.IGNORECASE):
        dev, _, b = text.partition(",")
        return LinkURL("serial", None, None, dev.strip(), _baud(url, b.strip()) if b else (baud or 57600), str(url))
    raise LinkError(f"bad link URL {url!r}: not a known form ({_URL_HELP})")


def load_signing_key(source: str | bytes | os.PathLike) -> bytes:
    """The 32-byte MAVLink 2 signing secret from a key file (or raw ``bytes`` of length 32).

    Parameters
    ----------
    source : path or bytes
        A file of exactly 32 bytes is the raw key; otherwise its first line is a passphrase and the
        key is ``sha256(passphrase.encode("utf-8"))`` (MAVProxy's ``signing setup`` convention).

    Raises
    ------
    LinkError
        The file cannot be read, or is empty.
    """
    if isinstance(source, (bytes, bytearray)):
        if len(source) != 32:
            raise LinkError(f"signing key must be 32 bytes, got {len(source)}")
        return bytes(source)
    try:
        with open(source, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise LinkError(f"{source}: cannot read signing key: {exc.strerror or exc}") from None
    if len(data) == 32:
        return data
    line = data.decode("utf-8", errors="replace").splitlines()[0].strip() if data.strip() else ""
    if not line:
        raise LinkError(f"{source}: signing key file is empty (32 raw bytes or a passphrase line)")
    return hashlib.sha256(line.encode("utf-8")).digest()
