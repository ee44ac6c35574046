"""Tests of replay.summary (reading .rrd files back) and replay.screenshot (headless PNGs).

PNGs are decoded with Pillow, which rerun-sdk itself requires (no extra dependency).

The recordings read here are written directly with rerun (not through replay.recorder), so the
expected entities, rows and time ranges are known independently. Corrupt and truncated files
must give a one-line ReplayError naming the file.
"""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from PIL import Image   # a declared dependency of rerun-sdk 0.41 (Requires-Dist: pillow>=8)

import planner
from planner.errors import SecureRouteError
from replay import viewer as viewer_mod
from replay.errors import ReplayError
from replay.recorder import record_plan
from replay.screenshot import png_size, screenshot
from replay.summary import format_summary, read_column, read_scalars, summarize_rrd

ROOT = Path(__file__).resolve().parents[1]


def _write_reference(path: Path) -> None:
    """A recording with known content: static points, a stage series, a flight series,
    a two-valued series and a text log on timestamps."""
    rec = rr.RecordingStream("secure-route-test", recording_id=uuid.uuid4())
    rec.save(path)
    rec.log("a/points", rr.Points3D([[0, 0, 0], [1, 2, 3], [4, 5, 6]], labels=["p", "q", "r"]),
            static=True)
    for k in range(5):
        rec.set_time("stage", sequence=k)
        rec.log("b/series", rr.Scalars(float(k * k)))
    rec.reset_time()
    rec.send_columns("c/flight", indexes=[rr.TimeColumn("flight_time",
                                                        duration=[0.5, 1.0, 1.5, 2.0])],
                     columns=rr.Scalars.columns(scalars=[3.0, 1.0, 4.0, 1.0]))
    rec.send_columns("c/pair", indexes=[rr.TimeColumn("stage", sequence=[7, 3])],
                     columns=rr.Scalars.columns(scalars=np.array([[1.0, 2.0], [3.0, 4.0]])))
    rec.reset_time()
    for i, ts in enumerate([1_700_000_000.0, 1_700_000_010.0]):
        rec.set_time("wall", timestamp=ts)
        rec.log("d/log", rr.TextLog(f"event {i}"))
    rec.flush()
    rec.disconnect()


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rrd") / "reference.rrd"
    _write_reference(path)
    return path


def test_summary_lists_entities_rows_columns_and_time_ranges(reference):
    s = summarize_rrd(reference)
    assert s.application_id == "secure-route-test" and s.complete and s.recordings == 1
    assert s.bytes == reference.stat().st_size and s.blueprints == 0
    pts = s.entity("a/points")
    assert pts.rows == pts.static_rows == 1 and pts.timelines == ()
    assert {"Points3D:positions", "Points3D:labels"} <= set(pts.columns)
    series = s.entity("/b/series")
    assert series.rows == 5 and series.static_rows == 0 and "stage" in series.timelines
    assert series.columns == ("Scalars:scalars",)
    assert s.entity("c/flight").rows == 4 and s.entity("d/log").rows == 2
    stage = s.timeline("stage")
    assert (stage.kind, stage.min, stage.max, stage.rows) == ("sequence", 0, 7, 7)
    flight = s.timeline("flight_time")
    assert (flight.kind, flight.min, flight.max) == ("duration", 0.5, 2.0)
    wall = s.timeline("wall")
    assert wall.kind == "timestamp" and wall.min == pytest.approx(1_700_000_000.0)
    assert wall.max == pytest.approx(1_700_000_010.0)
    with pytest.raises(KeyError):
        s.entity("nope")
    text = format_summary(s)
    for needle in ("/a/points", "/b/series", "/c/flight", "/d/log", "stage", "#0 .. #7",
                   "0.500 s .. 2.000 s", "2023-11-14T22:13:20.000+00:00"):
        assert needle in text
    assert str(reference) in text.splitlines()[0]


def test_read_scalars_and_columns(reference):
    t, v = read_scalars(reference, "b/series")
    np.testing.assert_array_equal(t, np.arange(5))
    np.testing.assert_array_equal(v, np.arange(5) ** 2)
    t, v = read_scalars(reference, "/c/flight", timeline="flight_time")
    np.testing.assert_allclose(t, [0.5, 1.0, 1.5, 2.0])
    np.testing.assert_array_equal(v, [3.0, 1.0, 4.0, 1.0])
    t, v = read_scalars(reference, "c/pair")                 # sorted by time, two per row
    np.testing.assert_array_equal(t, [3, 7])
    np.testing.assert_array_equal(v, [[3.0, 4.0], [1.0, 2.0]])
    assert read_column(reference, "a/points", "labels") == [["p", "q", "r"]]
    assert read_column(reference, "a/points", "Points3D:positions") == [
        [[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]]
    assert read_column(reference, "d/log", "text", timeline="wall") == [["event 0"], ["event 1"]]


def test_reading_unknown_things_is_a_clear_error(reference):
    with pytest.raises(ReplayError, match="no entity '/zzz'"):
        read_scalars(reference, "zzz")
    with pytest.raises(ReplayError, match="has no column 'colors'.*Points3D:labels"):
        read_column(reference, "a/points", "colors")
    with pytest.raises(ReplayError, match="no scalars on timeline 'stage'"):
        read_scalars(reference, "c/flight")


def _cases(src: bytes) -> dict[str, bytes]:
    n = len(src)
    rng = np.random.default_rng(7)
    scrambled = bytearray(src)
    scrambled[n // 4: n // 4 + n // 2] = rng.integers(0, 256, n // 2, dtype=np.uint8).tobytes()
    return {"cut-10pct": src[: n // 10], "cut-half": src[: n // 2], "cut-90pct": src[: 9 * n // 10],
            "cut-last-byte": src[:-1], "cut-footer": src[:-10], "header-only": src[:16],
            "four-bytes": src[:4], "empty": b"", "garbage": bytes(rng.integers(0, 256, 4000,
                                                                               dtype=np.uint8)),
            "text": b"hello, this is not a recording\n" * 10, "scrambled": bytes(scrambled)}


@pytest.mark.parametrize("case", ["cut-10pct", "cut-half", "cut-90pct", "cut-last-byte",
                                  "cut-footer", "header-only", "four-bytes", "empty", "garbage",
                                  "text", "scrambled"])
def test_corrupt_or_truncated_file_is_one_line_replay_error(reference, tmp_path, case):
    bad = tmp_path / f"{case}.rrd"
    bad.write_bytes(_cases(reference.read_bytes())[case])
    for call in (lambda: summarize_rrd(bad), lambda: read_scalars(bad, "b/series"),
                 lambda: read_column(bad, "a/points", "labels")):
        with pytest.raises(ReplayError) as info:
            call()
        msg = str(info.value)
        assert "\n" not in msg and msg.startswith(f"{bad}: ") and len(msg) < 400
        assert isinstance(info.value, SecureRouteError) and info.value.exit_code == 2


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ReplayError, match="no such file"):
        summarize_rrd(tmp_path / "none.rrd")
    with pytest.raises(ReplayError, match="is a directory"):
        summarize_rrd(tmp_path)


def test_lenient_read_of_a_file_without_footer(reference, tmp_path):
    cut = tmp_path / "nofooter.rrd"
    cut.write_bytes(reference.read_bytes()[:-10])
    with pytest.raises(ReplayError, match="truncated"):
        summarize_rrd(cut)
    s = summarize_rrd(cut, strict=False)
    full = summarize_rrd(reference)
    assert not s.complete and s.entity_paths == full.entity_paths and s.rows == full.rows
    t, v = read_scalars(cut, "b/series", strict=False)
    np.testing.assert_array_equal(v, np.arange(5) ** 2)


# -- PNG size -------------------------------------------------------------------------------------
def test_png_size_reads_ihdr(tmp_path):
    p = tmp_path / "x.png"
    Image.new("RGB", (37, 11), (10, 20, 30)).save(p)
    assert png_size(p) == (37, 11)
    (tmp_path / "bad.png").write_bytes(b"GIF89a" + b"\0" * 40)
    with pytest.raises(ReplayError, match="not a PNG"):
        png_size(tmp_path / "bad.png")


# -- screenshots --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def plan_rrd(tmp_path_factory) -> Path:
    route = planner.solve(planner.load_roadmap(str(ROOT / "missions" / "simple.json")))
    path = tmp_path_factory.mktemp("shot") / "simple.rrd"
    record_plan(route, rrd=path, sample=route.sample(1))
    return path


def test_screenshot_is_not_blank(plan_rrd, tmp_path):
    png = tmp_path / "plan.png"
    shot = screenshot(plan_rrd, png, size=(640, 400), timeout=90, time=("stage", 2))
    assert shot.path == str(png) and png.exists() and shot.window == (640, 400)
    assert shot.time == ("stage", 2.0)
    img = np.asarray(Image.open(png).convert("RGB"))
    assert img.shape == (shot.height, shot.width, 3) == (400, 640, 3)
    rgb = img.astype(float)
    assert rgb.std() > 10.0                                   # not a flat image
    colours, counts = np.unique(img.reshape(-1, 3), axis=0, return_counts=True)
    assert len(colours) > 100 and counts.max() < 0.9 * counts.sum()
    # the plan's blue path bars and red attack bars are on screen
    blue = (rgb[..., 2] > 180) & (rgb[..., 0] < 90)
    red = (rgb[..., 0] > 150) & (rgb[..., 1] < 80) & (rgb[..., 2] < 80)
    assert blue.mean() > 0.005 and red.mean() > 0.005


def test_screenshot_errors(plan_rrd, tmp_path, monkeypatch):
    with pytest.raises(ReplayError, match="no such recording"):
        screenshot(tmp_path / "none.rrd", tmp_path / "x.png")
    with pytest.raises(ReplayError, match="does not exist"):
        screenshot(plan_rrd, tmp_path / "no" / "x.png")
    garbage = tmp_path / "garbage.rrd"
    garbage.write_bytes(b"RRF2" + bytes(range(256)) * 8)
    with pytest.raises(ReplayError) as info:
        screenshot(garbage, tmp_path / "g.png", size=(320, 200), timeout=60)
    assert "could not load" in str(info.value) and "\n" not in str(info.value)
    assert str(garbage) in str(info.value) and not (tmp_path / "g.png").exists()
    monkeypatch.setattr(viewer_mod, "LVP_ICD", str(tmp_path / "lvp_icd.missing.json"))
    with pytest.raises(ReplayError) as info:
        screenshot(plan_rrd, tmp_path / "x.png")
    assert "install mesa-vulkan-drivers libvulkan1" in str(info.value)
    assert "\n" not in str(info.value) and not (tmp_path / "x.png").exists()
