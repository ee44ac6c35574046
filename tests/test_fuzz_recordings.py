"""Fuzzing the recordings through the CLI: a real ``.tlog`` and ``.rrd`` (``fly --rrd --tlog`` of
``missions/simple.json``, recorded once per session) with bytes flipped, timestamps damaged or the
file cut short, each replayed or summarised in a child process: exit 0 or 2, at most one line on
stderr, no signal, no hang (issue 12, "Bad input found by fuzzing"); and the guard around the
native recording reader against a reader that aborts, hangs or talks.

Examples are derandomized and few. Each CLI case is its own ``python -m mission.cli`` process,
forked from a server that imported the CLI's modules once (tests/cli_forks.py): ~0.2-0.9 s a
case instead of ~1-1.5 s.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, strategies as st

from mission.cli.app import main
from replay import rrd_guard
from replay.errors import ReplayError
from replay.summary import summarize_rrd

try:
    from cli_forks import CliForks
    from fuzzing import CLI_CASES, ROOT, SIMPLE, damage, one_line
except ImportError:  # pragma: no cover
    from tests.cli_forks import CliForks
    from tests.fuzzing import CLI_CASES, ROOT, SIMPLE, damage, one_line

pytestmark = pytest.mark.timeout(300)


# --- recordings through the CLI -----------------------------------------------------------------

def run_cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "mission.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, errors="replace", timeout=timeout)


def _record_offsets(data: bytes) -> list[int]:
    """Byte offsets of the records of a tlog (8-byte timestamp + MAVLink 1/2 packet)."""
    out, off = [], 0
    while off + 10 <= len(data):
        out.append(off)
        if data[off + 8] == 0xFD:
            off += 8 + 12 + data[off + 9] + (13 if data[off + 10] & 1 else 0)
        else:
            off += 8 + 8 + data[off + 9]
    return out


#: what ``replay FLIGHT.tlog --roadmap R -o FILE.rrd`` and ``replay FILE.rrd --summary`` import
TLOG_MODULES = ("mission.cli.app", "mission.cli.replay", "replay.tlog", "replay.flight",
                "planner.route", "planner.maxflow")
SUMMARY_MODULES = ("mission.cli.app", "mission.cli.replay", "replay.summary", "replay.rrd_guard")


@pytest.fixture(scope="module")
def tlog_cli():
    """``python -m mission.cli`` for tlog replays: one forked process a call (run_cli's result).
    Asked for before ``flown``: the server imports while the flight is flown."""
    forks = CliForks(ROOT, TLOG_MODULES).start()
    yield forks.run
    forks.close()


@pytest.fixture(scope="module")
def summary_cli():
    """``python -m mission.cli`` for rrd summaries: one forked process a call."""
    forks = CliForks(ROOT, SUMMARY_MODULES).start()
    yield forks.run
    forks.close()


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """A real flight of missions/simple.json on the embedded vehicle: its .rrd and .tlog."""
    tmp = tmp_path_factory.mktemp("flown")
    rrd, tlog = tmp / "fly.rrd", tmp / "fly.tlog"
    r = run_cli("fly", SIMPLE, "--seed", 3, "--speedup", 100, "--rrd", rrd, "--tlog", tlog)
    assert r.returncode == 0, r.stderr
    return rrd, tlog, tmp


#: what a failure that is not ours looks like: our "internal error", a Python traceback, the
#: Rust runtime's panic line (``thread '<unnamed>' panicked at ...``). Our own one-line error
#: for a reader that panicked says "rerun's reader crashed: panicked at FILE:LINE: why".
RAW_FAILURES = ("internal error", "Traceback", "' panicked at")


def assert_no_raw_failure(text: str) -> None:
    for word in RAW_FAILURES:
        assert word not in text, text[-3000:]


def assert_clean_end(r, bad: Path, out: Path | None = None) -> None:
    """Exit 0 or 2 (no signal), at most one line on stderr; on 2 our one line naming the file
    and nothing written."""
    text = r.stderr + r.stdout
    assert r.returncode in (0, 2), (r.returncode, r.stderr[-3000:])
    assert_no_raw_failure(text)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) <= 1, r.stderr[-3000:]
    if r.returncode == 2:
        assert lines and lines[0].startswith("secure-route: error: ") and str(bad) in lines[0]
        assert out is None or not out.exists()


@CLI_CASES
@given(data=st.data())
def test_damaged_tlog_replay_exits_cleanly(tlog_cli, flown, data):
    _rrd, tlog, tmp = flown
    raw = tlog.read_bytes()
    bad, out = tmp / "damaged.tlog", tmp / "damaged-out.rrd"
    bad.write_bytes(damage(data, raw, stamps=_record_offsets(raw)))
    out.unlink(missing_ok=True)
    assert_clean_end(tlog_cli("replay", bad, "--roadmap", SIMPLE, "-o", out), bad, out)


@pytest.mark.parametrize("byte,value,lenient_ok", [(0, 0x7F, True), (2, 0x00, True)])
def test_a_damaged_timestamp_is_a_one_line_error(tlog_cli, flown, byte, value, lenient_ok):
    """The stamp of one record far beyond 2100 (once: OverflowError in rerun's flight_time) or
    days away from its neighbours: strict is exit 2 naming it; --lenient drops or keeps it."""
    _rrd, tlog, tmp = flown
    raw = bytearray(tlog.read_bytes())
    offsets = _record_offsets(bytes(raw))
    raw[offsets[len(offsets) // 2] + byte] = value
    bad, out = tmp / f"stamp{byte}.tlog", tmp / f"stamp{byte}.rrd"
    bad.write_bytes(bytes(raw))
    r = tlog_cli("replay", bad, "--roadmap", SIMPLE, "-o", out)
    assert_clean_end(r, bad, out)
    assert r.returncode == 2 and "timestamp" in r.stderr
    r = tlog_cli("replay", bad, "--roadmap", SIMPLE, "-o", out, "--lenient")
    assert_clean_end(r, bad, out)
    assert (r.returncode == 0) == lenient_ok and out.exists() == lenient_ok


@CLI_CASES
@given(data=st.data())
def test_damaged_rrd_summary_exits_cleanly(flown, summary_cli, data):
    rrd, _tlog, tmp = flown
    bad = tmp / "damaged.rrd"
    bad.write_bytes(damage(data, rrd.read_bytes()))
    lenient = ["--lenient"] if data.draw(st.booleans(), label="lenient") else []
    assert_clean_end(summary_cli("replay", bad, "--summary", *lenient), bad)


def test_a_good_recording_summarises_as_before(flown, summary_cli):
    """The guarded summary (child process) equals the in-process read, and the CLI prints it."""
    from replay.summary import format_summary, summarize_here

    rrd = flown[0]
    assert summarize_rrd(rrd) == summarize_here(rrd)
    r = summary_cli("replay", rrd, "--summary")
    assert r.returncode == 0 and r.stdout.strip() == format_summary(summarize_here(rrd))


# --- the guard itself: a reader that aborts, hangs or talks --------------------------------------

FAKE_READERS = {
    "panic": ("import os, sys\nsys.stderr.write(\"thread '<unnamed>' panicked at /r/src/index/"
              "arrow-schema-58.3.0/src/ffi.rs:174:40:\\nbad schema\\n\")\nsys.stderr.flush()\n"
              "os.abort()\n", "crashed: panicked at arrow-schema-58.3.0/src/ffi.rs:174:40: bad"),
    "abort": ("import os\nos.abort()\n", "killed by SIGABRT"),
    "hang": ("import time\ntime.sleep(60)\n", "did not finish in 1 s"),
    "noise": ("print('not json')\n", "failed with exit code 0"),
}


@pytest.mark.parametrize("kind", sorted(FAKE_READERS))
def test_a_reader_crash_is_a_one_line_error(flown, tmp_path, monkeypatch, capsys, kind):
    source, expected = FAKE_READERS[kind]
    (tmp_path / f"fake_{kind}.py").write_text(source)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    monkeypatch.setattr(rrd_guard, "CHILD_MODULE", f"fake_{kind}")
    monkeypatch.setattr(rrd_guard, "child_timeout", lambda size: 1.0)
    bad = tmp_path / f"{kind}.rrd"
    bad.write_bytes(flown[0].read_bytes())
    with pytest.raises(ReplayError) as info:
        summarize_rrd(bad)
    one_line(info.value, str(bad))
    assert expected in str(info.value)
    assert main(["replay", str(bad), "--summary"]) == 2
    out = capsys.readouterr()
    err = out.err.strip().splitlines()
    assert len(err) == 1 and expected in err[0] and err[0].startswith("secure-route: error: ")
    assert_no_raw_failure(out.err + out.out)        # the panic text stays in the child
