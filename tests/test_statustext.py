"""mission.link.statustext: long STATUSTEXTs arrive in chunks (MAVLink 2 ``id`` / ``chunk_seq``,
the last chunk shorter than 50 bytes; common.xml) and are read as one text, per sender.
Messages are packed and parsed by pymavlink, as on a link."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

from hypothesis import given, settings, strategies as st  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from mission.link.statustext import TextChunks  # noqa: E402


def wire(text: bytes, ident: int = 0, seq: int = 0, src=(1, 1)):
    """One STATUSTEXT as it arrives: packed by a sender ``src``, parsed by a receiver."""
    tx = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    rx = mavlink2.MAVLink(None)
    msgs = rx.parse_buffer(mavlink2.MAVLink_statustext_message(6, text, ident, seq).pack(tx))
    assert len(msgs) == 1
    return msgs[0]


def chunked(text: str, ident: int, src=(1, 1)) -> list:
    """``text`` as a sender must send it: 50-byte chunks, then a short (maybe empty) last one."""
    data = text.encode()
    parts = [data[i:i + 50] for i in range(0, len(data), 50)] or [b""]
    if len(parts[-1]) == 50:
        parts.append(b"")
    return [wire(p, ident, k, src) for k, p in enumerate(parts)]


def test_short_texts_are_given_out_at_once():
    t = TextChunks()
    assert t.feed(wire(b"Armed by external command")) == ["Armed by external command"]
    assert t.feed(wire(b"x" * 50)) == ["x" * 50]                 # id 0: one message, even at 50


def test_a_px4_rtl_text_over_50_bytes_is_one_text():
    text = "RTL: start return at 634 m (50 m above destination)\t"
    t = TextChunks()
    msgs = chunked(text, 7)
    assert len(msgs) == 2
    assert t.feed(msgs[0]) == [] and t.feed(msgs[1]) == [text]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126),
                        min_size=1, max_size=180), min_size=1, max_size=5))
def test_any_texts_in_any_chunks_come_out_whole_and_in_order(texts):
    t = TextChunks()
    out = []
    for i, text in enumerate(texts):
        for m in (chunked(text, i % 3 + 1) if len(text) > 50 else [wire(text.encode())]):
            out += t.feed(m)
    assert out == texts


def test_a_lost_last_chunk_gives_out_what_came_and_nothing_is_dropped():
    t = TextChunks()
    first = chunked("A" * 50 + "tail lost", 3)
    assert t.feed(first[0]) == []                                # the last chunk never comes
    assert t.feed(wire(b"Landing detected")) == ["A" * 50, "Landing detected"]


def test_two_senders_interleaved():
    a, b = "a" * 60, "b" * 70
    ma, mb = chunked(a, 1, (1, 1)), chunked(b, 1, (1, 154))      # autopilot and a camera
    t = TextChunks()
    got = t.feed(ma[0]) + t.feed(mb[0]) + t.feed(ma[1]) + t.feed(mb[1])
    assert got == [a, b]
