"""STATUSTEXT chunks joined into whole texts (MAVLink 2 ``id`` / ``chunk_seq``).

A STATUSTEXT carries at most 50 bytes. A longer text goes in chunks that share a non-zero
``id``, numbered by ``chunk_seq`` from 0; the chunk with a NUL in its text (here: shorter than 50
bytes, pymavlink strips the padding) is the last one. ``id`` 0 is a text of one message. PX4
sends its long texts so (``RTL: start return at 634 m (50 m above destination)``, ``Arming
denied: Resolve system health failures first``); QGroundControl and MAVSDK show them joined.
The live link, the flight's event log and the .tlog rebuild all read texts through
:class:`TextChunks`, so a long text is one line everywhere. A text whose last chunk never comes
is given out as far as it got when the next text starts (nothing is dropped).

References
----------
MAVLink common.xml, ``STATUSTEXT`` (fields ``id``, ``chunk_seq``).
"""

from __future__ import annotations

__all__ = ["TextChunks", "CHUNK_BYTES"]

#: the bytes of STATUSTEXT's ``text`` field
CHUNK_BYTES = 50


def _text(msg) -> str:
    text = msg.text
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return (text or "").rstrip("\x00")


class TextChunks:
    """Joins the chunks of STATUSTEXTs, per sender (system, component): :meth:`feed` each one in
    arrival order."""

    def __init__(self) -> None:
        self._open: dict[tuple, tuple[int, list[str]]] = {}   # sender -> (id, chunks so far)

    def feed(self, msg) -> list[str]:
        """The texts that ``msg`` completes: none while a long text is still coming, usually one,
        two when its sender starts a new text before the last one ended."""
        text, ident = _text(msg), int(getattr(msg, "id", 0) or 0)
        sender = (msg.get_srcSystem(), msg.get_srcComponent()) if hasattr(msg, "get_srcSystem") \
            else None
        out = []
        was = self._open.pop(sender, None)
        if was is not None and was[0] != ident:
            out.append("".join(was[1]))            # its last chunk was lost: as far as it got
            was = None
        if ident == 0:
            out.append(text)
            return out
        parts = (was[1] if was is not None else []) + [text]
        if len(text.encode("utf-8")) < CHUNK_BYTES:
            out.append("".join(parts))
        else:
            self._open[sender] = (ident, parts)
        return out
