"""SegmentStore under kill -9: a real mining writer is SIGKILLed at random moments, round after round.

Each round starts a fresh writer process (``_WRITER``) on the same store folder, so the leftovers
of earlier kills accumulate. The writer feeds a :class:`SegmentMiner` with camera frames and
classified windows of two tracks; the miner streams clips and commits segments through the
store's real write path, and every time :meth:`SegmentStore.commit` returns the writer prints
``ACK <segment_id>`` and flushes. The parent waits for a seeded random number of acknowledgements
(0 to ``MAX_ACKS_BEFORE_KILL``; 0 lets the kill land while the store opens), sleeps a seeded
random delay and sends SIGKILL. After every kill it checks:

* every acknowledged segment, of this round and all earlier ones, is indexed and its files match
  the index (size + sha256); this round's are also loaded and decoded, and their skeleton and
  clip content matches what the writer fed in (frame index encoded in body x and pixel value);
* the index is consistent: SQLite's integrity check passes, every index row (acknowledged or not)
  has healthy files, no row of an earlier round vanished, and at most one row is committed but
  unacknowledged (the commit the kill interrupted between COMMIT and the print);
* the new unreferenced files are this round's and few (what one interrupted write can leave).

After the last round ``check --sweep`` (the CLI's main) must leave a clean store: a second
``check`` passes, no temporary or unreferenced file remains, the SQLite WAL is gone, and every
acknowledged segment still loads intact.

``ROUNDS`` is the figure of the slow test (``pytest -m slow -s`` prints it); ``CI_ROUNDS`` keeps a
version that runs in seconds. Also runnable as a script:
``python tests/sg/adaptation/segments/test_kill9.py [--rounds N] [--seed S] [--store DIR]``.
"""

from __future__ import annotations

import contextlib
import io
import os
import queue
import random
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from sg.adaptation.segments.__main__ import main as segments_main
from sg.adaptation.segments.store import INDEX_NAME, SegmentStore
from sg.core.io import TMP_MARK

ROUNDS = 100                # kill -9 rounds of the slow test (the figure)
CI_ROUNDS = 5               # rounds of the reduced test CI runs
SEED = 16                   # issue 16
MAX_ACKS_BEFORE_KILL = 8    # the kill comes after 0..8 acknowledged segments ...
MAX_EXTRA_DELAY_S = 0.08    # ... plus 0..80 ms (a segment takes ~35 ms here), so it lands anywhere in a write
FPS, T, STRIDE = 30.0, 16, 8
STARTUP_TIMEOUT_S = 120.0   # imports on a loaded machine
ACK_TIMEOUT_S = 60.0
REPO = Path(__file__).resolve().parents[4]

# The writer: argv = store folder, session. Never stops on its own; only SIGKILL ends it.
_WRITER = textwrap.dedent(
    """
    import os, sys
    import numpy as np
    from sg.adaptation.segments.miner import SegmentMiner
    from sg.adaptation.segments.store import SegmentStore
    from sg.core.types import Frame, Prediction, Window

    FPS, T, STRIDE = {fps!r}, {t!r}, {stride!r}
    CLASSES = ("come", "wave", "stop")
    print("READY", flush=True)  # imports done: from here a kill can land in the store's open, too
    store = SegmentStore(sys.argv[1])
    real_commit = store.commit

    def commit(segment, clip):
        record = real_commit(segment, clip)
        print("ACK", record.segment_id, flush=True)  # the store acknowledged: the call returned
        return record

    store.commit = commit  # the miner commits through the store instance
    miner = SegmentMiner(store, threshold=0.3, clip_fps=FPS, pre_roll_s=0.5, post_roll_s=0.5,
                         model_version="kill9", session=sys.argv[2])
    i = 0
    while True:
        # The camera frame index is in the image (two flat halves: its base-16 digits, times 16) and
        # in body x; body y is the track.
        rgb = np.empty((48, 64, 3), np.uint8)
        rgb[:, :32], rgb[:, 32:] = 16 * (i % 16), 16 * ((i // 16) % 16)
        miner.add_frame(Frame(rgb=rgb, t=i / FPS, index=i))
        if i >= T - 1 and (i - (T - 1)) % STRIDE == 0:
            for track, hot in ((1, (i // 64) % 2 == 0), (2, (i // 40) % 3 == 1)):
                body = np.zeros((T, 11, 3), np.float32)
                body[..., 0] = np.arange(i - T + 1, i + 1, dtype=np.float32)[:, None]
                body[..., 1] = track
                body[..., 2] = 1.0
                window = Window(track_id=track, body=body, hands=np.full((T, 42, 3), 0.5, np.float32),
                                face=np.zeros((T, 3), np.float32), t_end=i / FPS, image_size=(64, 48))
                u = 0.6 if hot else 0.1
                p = np.array([0.2, 0.6, 0.2], np.float32)
                miner.observe(window, Prediction(track_id=track, classes=CLASSES, fused=p, body=p, hand=p, u=u,
                                                 u_terms=(u, u / 2, 0.1), t=i / FPS))
        if miner.stats.write_failures:
            print("writer: a segment write failed", file=sys.stderr, flush=True)
            os._exit(3)
        i += 1
    """
).format(fps=FPS, t=T, stride=STRIDE)


@dataclass
class Kill9Result:
    """Figures of a run of kill rounds."""

    rounds: int
    acknowledged: int          # segments the store acknowledged before a kill
    intact: int                # acknowledged segments found intact after the final sweep
    indexed: int               # index rows at the end (acknowledged + committed-but-unacknowledged)
    rounds_with_debris: int    # kills that left unreferenced files (mid-clip or mid-commit)
    rounds_unacked_commit: int  # kills between the index COMMIT and the acknowledgement
    swept: int                 # files removed by check --sweep
    seconds: float


def _pump(stream, lines: queue.Queue) -> None:
    for line in iter(stream.readline, ""):
        lines.put(line)
    lines.put(None)


def _kill_round(root: Path, session: str, rng: random.Random) -> list[str]:
    """One writer process, SIGKILLed at a random moment; returns the ids it acknowledged."""
    wait_acks = rng.randint(0, MAX_ACKS_BEFORE_KILL)
    delay = rng.uniform(0.0, MAX_EXTRA_DELAY_S)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(root), session], cwd=REPO, env=env,
                                stdout=subprocess.PIPE, stderr=err, text=True)
        lines: queue.Queue = queue.Queue()
        reader = threading.Thread(target=_pump, args=(proc.stdout, lines), daemon=True)
        reader.start()
        acked: list[str] = []
        ended = False

        def take(line: str | None) -> None:
            nonlocal ended
            if line is None:
                ended = True
            elif line.endswith("\n") and line.startswith("ACK "):  # a torn last line is not an acknowledgement
                acked.append(line.split()[1])

        try:
            first = lines.get(timeout=STARTUP_TIMEOUT_S)
            if first != "READY\n":
                take(first)
            while not ended and len(acked) < wait_acks:
                take(lines.get(timeout=ACK_TIMEOUT_S))
            if not ended:
                time.sleep(delay)
                os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
            reader.join(timeout=60)
            while not lines.empty():
                take(lines.get_nowait())
        except queue.Empty:
            proc.kill()
            proc.wait()
            raise AssertionError(f"round {session}: writer sent nothing for too long") from None
        finally:
            proc.stdout.close()
        err.seek(0)
        stderr = err.read()
    assert proc.returncode == -signal.SIGKILL, f"round {session}: writer ended by itself ({proc.returncode}):\n{stderr}"
    return acked


def _file_segment_id(path: Path) -> str:
    """The segment id a store file belongs to (final or temporary name)."""
    name = path.name
    return name.split(TMP_MARK)[0] if TMP_MARK in name else name.rsplit(".", 1)[0]


def _check_content(store: SegmentStore, segment_id: str) -> None:
    """The skeleton and the decoded clip hold what the writer fed in."""
    rec = store.record(segment_id)
    assert rec.ok, f"{segment_id}: {rec.status}"
    seg = store.load(segment_id)
    n = seg.frames_t.shape[0]
    assert n > 0 and np.all(np.diff(seg.frames_t) > 0), f"{segment_id}: frames_t not increasing"
    np.testing.assert_array_equal(seg.body[:, :, 0], np.repeat(np.round(seg.frames_t * FPS)[:, None], seg.body.shape[1], 1),
                                  err_msg=f"{segment_id}: body x is not the frame index")
    assert np.all(seg.body[:, :, 1] == seg.track_id), f"{segment_id}: body y is not the track"
    assert seg.hands.shape == (n, 42, 3) and np.all(seg.hands == 0.5), f"{segment_id}: hands damaged"
    frames, times = store.read_clip(segment_id)
    assert len(frames) == rec.clip_frames and frames.shape[1:] == (48, 64, 3), f"{segment_id}: clip frames lost"
    assert times[0] == pytest.approx(rec.clip_t0) and times[-1] == pytest.approx(rec.clip_t1)
    index = np.round(times * FPS).astype(int)
    for x, digit in ((16, index % 16), (48, (index // 16) % 16)):  # lossy codec: off by a few grey levels, not 16
        off = np.abs(frames[:, 24, x, 0].astype(int) - 16 * digit)
        assert off.max() <= 6, f"{segment_id}: decoded clip frames do not match their times (off {off.max()})"


def run_kill9(root: Path, rounds: int, seed: int = SEED, log=None) -> Kill9Result:
    """Kill a mining writer ``rounds`` times on the store at ``root``, checking the store after each kill."""
    rng = random.Random(seed)
    t0 = time.monotonic()
    acked_all: set[str] = set()
    known_rows: set[str] = set()
    known_orphans: set[str] = set()
    debris_rounds = unacked_rounds = 0
    for k in range(rounds):
        session = f"r{k:03d}"
        acked = _kill_round(root, session, rng)
        acked_all.update(acked)
        assert (root / INDEX_NAME).is_file() or not acked_all, f"round {session}: the index vanished"
        with SegmentStore(root) as store:
            assert store.integrity_check() == "ok", f"round {session}: index fails SQLite's integrity check"
            records = store.records(verify=True)
            bad = [f"{r.segment_id}: {r.status}" for r in records if not r.ok]
            assert not bad, f"round {session}: index rows with damaged or missing files: {bad}"
            rows = {r.segment_id for r in records}
            lost = sorted(acked_all - rows)
            assert not lost, f"round {session}: acknowledged segments lost: {lost}"
            assert known_rows <= rows, f"round {session}: earlier index rows vanished: {sorted(known_rows - rows)}"
            unacked = rows - acked_all - known_rows
            assert len(unacked) <= 1 and all(s.startswith(session + "_") for s in unacked), (
                f"round {session}: committed but unacknowledged rows {sorted(unacked)} (at most the interrupted one)")
            unacked_rounds += bool(unacked)
            for segment_id in acked:
                _check_content(store, segment_id)
            orphans = {str(p.relative_to(root)) for p in store.orphans()}
            new = orphans - known_orphans
            # One kill leaves at most the open clips of both tracks and the skeleton of the commit in flight.
            assert len(new) <= 3, f"round {session}: too many new unreferenced files {sorted(new)}"
            assert all(Path(p).name.startswith(session + "_") for p in new), f"round {session}: stray files {sorted(new)}"
            assert not {_file_segment_id(Path(p)) for p in orphans} & acked_all, (
                f"round {session}: unreferenced files of acknowledged segments")
            assert known_orphans <= orphans, f"round {session}: files of earlier kills vanished"
            debris_rounds += bool(new)
            known_rows, known_orphans = rows, orphans
        if log:
            log(f"round {k + 1}/{rounds}: {len(acked)} acknowledged, {len(rows)} indexed, {len(new)} new leftover files")

    # Final: check --sweep through the CLI, then the store must be clean and everything still intact.
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        swept_ok = segments_main(["check", "--sweep", "--store", str(root)]) == 0
    report = out.getvalue()
    assert swept_ok and "damaged:" not in report, f"check --sweep reports a damaged store:\n{report}"
    assert report.count("orphan: ") == len(known_orphans) and (
        not known_orphans or f"removed {len(known_orphans)} orphaned files" in report), report
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        clean = segments_main(["check", "--store", str(root)]) == 0
    assert clean and out.getvalue() == "index: ok\n", f"check after the sweep is not clean:\n{out.getvalue()}"
    with SegmentStore(root, create=False) as store:
        assert store.orphans() == [] and store.integrity_check() == "ok"
        records = store.records(verify=True)
        referenced = {f"clips/{r.clip_path.name}" for r in records} | {f"skeletons/{r.skeleton_path.name}" for r in records}
        intact = 0
        for segment_id in sorted(acked_all):
            _check_content(store, segment_id)
            intact += 1
    on_disk = {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}
    leftovers = sorted(on_disk - referenced - {INDEX_NAME})
    assert not leftovers, f"files left after check --sweep: {leftovers}"  # temporaries, WAL/SHM, stray files
    return Kill9Result(rounds=rounds, acknowledged=len(acked_all), intact=intact, indexed=len(records),
                       rounds_with_debris=debris_rounds, rounds_unacked_commit=unacked_rounds,
                       swept=len(known_orphans), seconds=time.monotonic() - t0)


def _report(r: Kill9Result) -> str:
    return (f"kill -9 rounds: {r.rounds}; segments acknowledged: {r.acknowledged}; found intact: {r.intact}; "
            f"indexed: {r.indexed}; kills leaving leftover files: {r.rounds_with_debris} ({r.swept} files swept); "
            f"kills between index commit and acknowledgement: {r.rounds_unacked_commit}; {r.seconds:.1f} s")


def test_kill9_reduced_loses_nothing_acknowledged(tmp_path):
    r = run_kill9(tmp_path / "st", CI_ROUNDS)
    assert r.intact == r.acknowledged
    print(_report(r))


@pytest.mark.stress
def test_kill9_many_rounds_loses_nothing_acknowledged(tmp_path):
    r = run_kill9(tmp_path / "st", ROUNDS)
    assert r.rounds >= 50 and r.acknowledged > 0 and r.intact == r.acknowledged
    print(_report(r))


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="kill -9 a mining writer on one segment store, many rounds")
    ap.add_argument("--rounds", type=int, default=ROUNDS)
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--store", default=None, help="store folder (default: a temporary one)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        result = run_kill9(Path(a.store) if a.store else Path(tmp) / "st", a.rounds, a.seed, log=print)
    print(_report(result))
