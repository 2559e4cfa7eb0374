"""SegmentStore: round trip, atomicity under a crash and a full disk, damaged files reported not fatal."""

from __future__ import annotations

import errno
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from sg.adaptation.segments import store as store_mod
from sg.adaptation.segments.store import SegmentStore, SegmentStoreError
from sg.core.types import LabeledClip, Segment

FPS = 10.0


def make_segment(segment_id: str, t0: float = 0.0, n: int = 20, session: str = "s1", track: int = 3) -> Segment:
    """A small synthetic segment with distinctive values (n frames at FPS)."""
    rng = np.random.default_rng(sum(map(ord, segment_id)))
    t = t0 + np.arange(n) / FPS
    return Segment(
        segment_id=segment_id, track_id=track, t_start=float(t[0]), t_end=float(t[-1]),
        body=rng.uniform(0, 1, (n, 11, 3)).astype(np.float32), hands=rng.uniform(0, 1, (n, 42, 3)).astype(np.float32),
        face=rng.uniform(0, 1, (n, 3)).astype(np.float32), frames_t=t, model_version="abc123",
        predictions=("wave", "come"), u=0.41, u_terms=(0.5, 0.2, 0.1), image_size=(64, 48), meta={"session": session},
    )


def make_frames(n: int, t0: float = 0.0) -> tuple[list[np.ndarray], list[float]]:
    """n flat-colour 64x48 RGB frames whose red channel encodes the index."""
    frames = [np.full((48, 64, 3), (min(255, 10 * i), 128, 30), np.uint8) for i in range(n)]
    return frames, [t0 + i / FPS for i in range(n)]


def add(store: SegmentStore, segment_id: str, t0: float = 0.0, n: int = 20):
    seg = make_segment(segment_id, t0, n)
    frames, times = make_frames(n, t0)
    return store.add(seg, frames, times, FPS), seg


def test_round_trip_keeps_skeleton_metadata_and_clip(tmp_path):
    store = SegmentStore(tmp_path / "st")
    rec, seg = add(store, "s1_a", t0=2.0)
    assert rec.ok and rec.status == "ok"
    assert (rec.track_id, rec.model_version, rec.predictions, rec.u, rec.u_terms) == (3, "abc123", ("wave", "come"), 0.41, (0.5, 0.2, 0.1))
    assert rec.clip_frames == 20 and rec.clip_t0 == pytest.approx(2.0) and rec.clip_t1 == pytest.approx(3.9)
    back = store.load("s1_a")
    np.testing.assert_array_equal(back.body, seg.body)
    np.testing.assert_array_equal(back.hands, seg.hands)
    np.testing.assert_array_equal(back.frames_t, seg.frames_t)
    assert back.meta["session"] == "s1"
    frames, times = store.read_clip("s1_a")
    assert frames.shape == (20, 48, 64, 3)
    np.testing.assert_allclose(times, 2.0 + np.arange(20) / FPS)
    # Lossy codec, but the encoded index survives: red channel rises 10 per frame.
    assert abs(int(frames[5, 24, 32, 0]) - 50) < 12 and abs(int(frames[15, 24, 32, 0]) - 150) < 12
    store.close()
    # A second process/session sees the same index.
    again = SegmentStore(tmp_path / "st", create=False)
    assert [r.segment_id for r in again.records()] == ["s1_a"]


def test_mjpg_codec_writes_avi(tmp_path):
    store = SegmentStore(tmp_path / "st", codec="MJPG")
    rec, _ = add(store, "s1_m")
    assert rec.clip_path.suffix == ".avi" and rec.ok
    assert store.read_clip("s1_m")[0].shape[0] == 20


def test_bad_input_is_refused_with_the_field_named(tmp_path):
    store = SegmentStore(tmp_path / "st")
    add(store, "s1_a")
    with pytest.raises(SegmentStoreError, match="already exists"):
        add(store, "s1_a")
    with pytest.raises(SegmentStoreError, match="segment_id"):
        store.open_clip("../escape", FPS, (64, 48))
    seg = make_segment("s1_b")
    bad = Segment(**{**seg.__dict__, "hands": seg.hands[:, :40]})
    frames, times = make_frames(20)
    with pytest.raises(SegmentStoreError, match="field hands"):
        store.add(bad, frames, times, FPS)
    assert not store.has("s1_b") and store.orphans() == []
    with pytest.raises(SegmentStoreError, match="no segment store"):
        SegmentStore(tmp_path / "nowhere", create=False)
    with pytest.raises(SegmentStoreError, match="codec"):
        SegmentStore(tmp_path / "st", codec="H264")


def test_corrupt_or_missing_clip_is_reported_not_fatal(tmp_path, capsys):
    from sg.adaptation.segments.__main__ import main

    store = SegmentStore(tmp_path / "st")
    r1, _ = add(store, "s1_a", 0.0)
    r2, _ = add(store, "s1_b", 5.0)
    r3, _ = add(store, "s1_c", 9.0)
    data = bytearray(r1.clip_path.read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = b"\x00" * 64  # same size, different content
    r1.clip_path.write_bytes(bytes(data))
    r2.clip_path.unlink()
    r3.skeleton_path.write_bytes(b"truncated")
    status = {r.segment_id: r.status for r in store.records()}
    assert status["s1_a"].startswith("corrupt clip file") and "sha256" in status["s1_a"]
    assert status["s1_b"].startswith("missing clip file")
    assert status["s1_c"].startswith("corrupt skeleton file")
    with pytest.raises(SegmentStoreError, match="skeleton file is unreadable"):
        store.load("s1_c")
    with pytest.raises(SegmentStoreError, match="clip file is missing"):
        store.read_clip("s1_b")
    store.close()
    assert main(["list", "--store", str(tmp_path / "st")]) == 0
    out = capsys.readouterr().out
    assert "3 segments, 3 with damaged files" in out and "missing clip file" in out
    assert main(["check", "--store", str(tmp_path / "st")]) == 1


_CRASH_CHILD = textwrap.dedent(
    """
    import os, sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_store import add, make_segment, make_frames, FPS
    from sg.adaptation.segments.store import SegmentStore
    store = SegmentStore({root!r})
    add(store, "s1_a", 0.0)
    add(store, "s1_b", 5.0)
    real_replace = os.replace
    calls = []
    def crashing_replace(src, dst):
        calls.append(dst)
        real_replace(src, dst)
        if len(calls) == {after}:
            os._exit(17)  # power cut: no cleanup, no exception handlers, no atexit
    os.replace = crashing_replace
    add(store, "s1_c", 9.0)
    """
)


@pytest.mark.parametrize("after", [1, 2], ids=["after-clip-rename", "after-both-renames"])
def test_crash_mid_write_leaves_a_consistent_index(tmp_path, after):
    root = tmp_path / "st"
    code = _CRASH_CHILD.format(tests=str(Path(__file__).parent), root=str(root), after=after)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 17, proc.stderr
    store = SegmentStore(root)
    assert store.integrity_check() == "ok"
    records = store.records()
    assert [r.segment_id for r in records] == ["s1_a", "s1_b"]  # no half segment, no earlier one lost
    assert all(r.ok for r in records)
    assert store.load("s1_b").frames_t.shape == (20,)
    leftovers = {p.name for p in store.orphans()}
    assert "s1_c.mp4" in leftovers
    assert store.sweep() and store.orphans() == []
    rec, _ = add(store, "s1_c", 9.0)  # the same id can be written again after the crash
    assert rec.ok and len(store.records()) == 3


def test_full_disk_mid_write_loses_nothing_and_leaves_no_files(tmp_path, monkeypatch):
    store = SegmentStore(tmp_path / "st")
    add(store, "s1_a")
    real = store_mod._fsync
    calls = {"n": 0}

    def full_disk(fd):
        calls["n"] += 1
        if calls["n"] == 2:  # the clip fsync passes, the skeleton fsync hits a full disk
            raise OSError(errno.ENOSPC, "No space left on device")
        real(fd)

    monkeypatch.setattr(store_mod, "_fsync", full_disk)
    with pytest.raises(OSError) as exc:
        add(store, "s1_b", 5.0)
    assert exc.value.errno == errno.ENOSPC
    monkeypatch.setattr(store_mod, "_fsync", real)
    assert [r.segment_id for r in store.records()] == ["s1_a"] and store.records()[0].ok
    assert store.orphans() == []
    assert add(store, "s1_b", 5.0)[0].ok


def test_labels_three_second_rule_and_decisions(tmp_path):
    store = SegmentStore(tmp_path / "st")
    add(store, "s1_a", 0.0, n=60)
    clips = [LabeledClip("s1_a", 0.0, 2.5, "wave", "test"), LabeledClip("s1_a", 2.5, 5.9, "salute", "test")]
    rows = store.set_labels("s1_a", clips, min_clip_s=3.0)
    assert [(r.label, r.kept) for r in rows] == [("wave", False), ("salute", True)]
    assert "shorter than 3 s" in rows[0].drop_reason
    kept = store.labels(kept=True, pending=True)
    assert len(kept) == 1 and kept[0].verified_label is None
    assert store.decide(kept[0].label_id, "relabel", "thumbs_up", reviewer="ana").verified_label == "thumbs_up"
    assert store.labels(pending=True, kept=True) == []
    assert store.decide(rows[0].label_id, "reject").verified_label is None
    with pytest.raises(SegmentStoreError, match="final_label"):
        store.decide(rows[0].label_id, "relabel")
    with pytest.raises(SegmentStoreError, match="decision"):
        store.decide(rows[0].label_id, "maybe")
    # Relabelling a segment replaces its proposals (and their decisions) in one transaction.
    store.set_labels("s1_a", clips[1:])
    assert [r.decision for r in store.labels(segment_id="s1_a")] == [None]
    with pytest.raises(SegmentStoreError, match="no segment"):
        store.set_labels("nope", clips)
