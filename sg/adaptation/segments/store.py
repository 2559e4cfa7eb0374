"""Segment store: each uncertain segment as an RGB clip and a skeleton .npz, indexed in SQLite.

Layout of a store folder::

    index.sqlite            segments, proposed labels and review decisions
    clips/<id>.mp4          RGB clip (OpenCV VideoWriter, mp4v; or MJPG .avi)
    skeletons/<id>.npz      "sg-segment/1": body, hands, face, frames_t, clip_t, meta (JSON)
    keyframes/<id>-<n>.png  key-frame strips written by the review step

Writes are atomic: both files are written under temporary names, fsynced and renamed, and only
then is the index row inserted in one transaction. A crash or a full disk mid-write therefore
leaves at most unreferenced files (reported by :meth:`SegmentStore.orphans`, removed by
:meth:`SegmentStore.sweep`), never an index row that points at a half-written segment, and
never touches an earlier segment. Several processes may write one store at once (SQLite locks
the index; their segment ids must differ, which the miner's per-session ids ensure) and any
number may read; only :meth:`SegmentStore.sweep` needs the writers to be stopped.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import re
import sqlite3
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np

from sg.core.io import TMP_MARK, read_npz_member
from sg.core.types import LabeledClip, Segment

SEGMENT_FORMAT = "sg-segment/1"
INDEX_NAME = "index.sqlite"
SCHEMA_VERSION = 1
CODECS: dict[str, str] = {"mp4v": ".mp4", "MJPG": ".avi"}  # fourcc -> file extension
DECISIONS = ("accept", "reject", "relabel")
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS store_meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS segments (
    segment_id TEXT PRIMARY KEY,
    session TEXT NOT NULL,
    track_id INTEGER NOT NULL,
    t_start REAL NOT NULL,
    t_end REAL NOT NULL,
    created_utc TEXT NOT NULL,
    model_version TEXT NOT NULL,
    u REAL NOT NULL,
    u_entropy REAL NOT NULL,
    u_disagreement REAL NOT NULL,
    u_confidence REAL NOT NULL,
    predictions TEXT NOT NULL,
    n_frames INTEGER NOT NULL,
    image_w INTEGER NOT NULL,
    image_h INTEGER NOT NULL,
    clip_file TEXT NOT NULL,
    clip_bytes INTEGER NOT NULL,
    clip_sha256 TEXT NOT NULL,
    clip_frames INTEGER NOT NULL,
    clip_fps REAL NOT NULL,
    clip_t0 REAL NOT NULL,
    clip_t1 REAL NOT NULL,
    skeleton_file TEXT NOT NULL,
    skeleton_bytes INTEGER NOT NULL,
    skeleton_sha256 TEXT NOT NULL,
    meta TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS labels (
    label_id INTEGER PRIMARY KEY AUTOINCREMENT,
    segment_id TEXT NOT NULL REFERENCES segments(segment_id),
    t_start REAL NOT NULL,
    t_end REAL NOT NULL,
    label TEXT NOT NULL,
    source TEXT NOT NULL,
    kept INTEGER NOT NULL,
    drop_reason TEXT NOT NULL,
    proposed_utc TEXT NOT NULL,
    decision TEXT,
    final_label TEXT,
    reviewer TEXT,
    note TEXT,
    decided_utc TEXT
);
CREATE INDEX IF NOT EXISTS labels_by_segment ON labels(segment_id);
"""


class SegmentStoreError(ValueError):
    """A store, segment file or request that is invalid; the message names the file and field."""


@dataclass(frozen=True)
class SegmentRecord:
    """One index row plus the on-disk health of its files (``status`` is "ok" or the problem)."""

    segment_id: str
    session: str
    track_id: int
    t_start: float
    t_end: float
    created_utc: str
    model_version: str
    u: float
    u_terms: tuple[float, float, float]
    predictions: tuple[str, ...]
    n_frames: int
    image_size: tuple[int, int]
    clip_path: Path
    clip_frames: int
    clip_fps: float
    clip_t0: float
    clip_t1: float
    skeleton_path: Path
    meta: dict = field(default_factory=dict)
    status: str = "ok"

    @property
    def duration(self) -> float:
        """Length of the merged uncertain span, seconds."""
        return self.t_end - self.t_start

    @property
    def ok(self) -> bool:
        """True when both files are present and match the index."""
        return self.status == "ok"


@dataclass(frozen=True)
class LabelRecord:
    """A proposed single-action clip of a segment, with its review decision once made."""

    label_id: int
    segment_id: str
    t_start: float
    t_end: float
    label: str
    source: str
    kept: bool
    drop_reason: str
    decision: str | None = None
    final_label: str | None = None
    reviewer: str | None = None
    note: str | None = None

    @property
    def duration(self) -> float:
        """Clip length, seconds."""
        return self.t_end - self.t_start

    @property
    def verified_label(self) -> str | None:
        """The label to train on: set only when a reviewer accepted or relabelled the clip."""
        return self.final_label if self.decision in ("accept", "relabel") else None


def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _fsync(fd: int) -> None:
    """Flush a file descriptor to the device (its own function so tests can simulate a full disk)."""
    os.fsync(fd)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # some platforms cannot open directories; the rename is still atomic
        return
    try:
        _fsync(fd)
    finally:
        os.close(fd)


def _sync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        _fsync(fd)
    finally:
        os.close(fd)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def validate_segment_id(segment_id: str) -> str:
    """Segment ids become file names: letters, digits, '.', '_' and '-' only."""
    if not isinstance(segment_id, str) or not _ID_RE.match(segment_id):
        raise SegmentStoreError(
            f"segment_id {segment_id!r} is not a valid id (1-128 of [A-Za-z0-9._-], starting with a letter or digit)"
        )
    return segment_id


class ClipWriter:
    """Streams RGB frames of one segment into a temporary video file of the store."""

    def __init__(self, path: Path, tmp_path: Path, fourcc: str, fps: float, size: tuple[int, int]):
        self.path = path
        self.tmp_path = tmp_path
        self.fps = float(fps)
        self.size = (int(size[0]), int(size[1]))
        self.times: list[float] = []
        self._writer = cv2.VideoWriter(str(tmp_path), cv2.VideoWriter_fourcc(*fourcc), self.fps, self.size)
        if not self._writer.isOpened():
            tmp_path.unlink(missing_ok=True)
            raise OSError(f"{tmp_path}: OpenCV could not open a {fourcc} video writer at {self.size} {fps} fps")
        self._open = True

    @property
    def n_frames(self) -> int:
        """Frames written so far."""
        return len(self.times)

    def write(self, rgb: np.ndarray, t: float) -> None:
        """Append one RGB uint8 frame captured at time ``t`` (resized if its size differs)."""
        if not self._open:
            raise RuntimeError(f"{self.tmp_path}: clip writer already finished")
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise SegmentStoreError(f"{self.path.name}: frame must be (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
        if (rgb.shape[1], rgb.shape[0]) != self.size:
            rgb = cv2.resize(rgb, self.size, interpolation=cv2.INTER_AREA)
        self._writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.times.append(float(t))

    def finish(self) -> None:
        """Close the video and flush it to the device (still under its temporary name)."""
        if self._open:
            self._writer.release()
            self._open = False
            _sync_file(self.tmp_path)

    def abort(self) -> None:
        """Drop the clip: close the writer and delete the temporary file."""
        if self._open:
            self._writer.release()
            self._open = False
        self.tmp_path.unlink(missing_ok=True)


def _segment_arrays(segment: Segment, clip_t: np.ndarray, meta: dict) -> dict[str, np.ndarray]:
    return {
        "format": np.array(SEGMENT_FORMAT),
        "body": np.asarray(segment.body, np.float32),
        "hands": np.asarray(segment.hands, np.float32),
        "face": np.asarray(segment.face, np.float32),
        "frames_t": np.asarray(segment.frames_t, np.float64),
        "clip_t": np.asarray(clip_t, np.float64),
        "meta": np.array(json.dumps(meta, sort_keys=True)),
    }


def _check_segment(segment: Segment) -> None:
    """Shape checks at the store boundary, so a bad segment never reaches the disk."""
    name = segment.segment_id
    body, hands, face, ft = (np.asarray(a) for a in (segment.body, segment.hands, segment.face, segment.frames_t))
    n = ft.shape[0] if ft.ndim == 1 else -1
    if n < 1:
        raise SegmentStoreError(f"segment {name}: field frames_t must be a non-empty (T,) array, got shape {ft.shape}")
    if body.ndim != 3 or body.shape[0] != n or body.shape[2] != 3:
        raise SegmentStoreError(f"segment {name}: field body must be ({n}, Jb, 3), got {body.shape}")
    if hands.shape != (n, 42, 3):
        raise SegmentStoreError(f"segment {name}: field hands must be ({n}, 42, 3), got {hands.shape}")
    if face.shape != (n, 3):
        raise SegmentStoreError(f"segment {name}: field face must be ({n}, 3), got {face.shape}")
    if not segment.t_end >= segment.t_start:
        raise SegmentStoreError(f"segment {name}: field t_end {segment.t_end} is before t_start {segment.t_start}")
    if len(segment.u_terms) != 3:
        raise SegmentStoreError(f"segment {name}: field u_terms must have 3 terms, got {segment.u_terms!r}")


class SegmentStore:
    """Uncertain segments on disk, indexed in an embedded SQLite database."""

    def __init__(self, root_dir: str | os.PathLike, codec: str = "mp4v", create: bool = True):
        if codec not in CODECS:
            raise SegmentStoreError(f"codec {codec!r} is not supported; choose one of {sorted(CODECS)}")
        self.root = Path(root_dir)
        self.codec = codec
        self.clips_dir = self.root / "clips"
        self.skeletons_dir = self.root / "skeletons"
        self.keyframes_dir = self.root / "keyframes"
        if self.root.exists() and not self.root.is_dir():
            raise SegmentStoreError(f"{self.root}: segment store must be a folder")
        if not create and not (self.root / INDEX_NAME).is_file():
            raise SegmentStoreError(f"{self.root}: no segment store here ({INDEX_NAME} missing)")
        for d in (self.clips_dir, self.skeletons_dir, self.keyframes_dir):
            d.mkdir(parents=True, exist_ok=True)
        self.index_path = self.root / INDEX_NAME
        try:
            self._db = sqlite3.connect(self.index_path, timeout=30.0, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(_SCHEMA)
            row = self._db.execute("SELECT value FROM store_meta WHERE key='schema_version'").fetchone()
        except sqlite3.DatabaseError as e:
            raise SegmentStoreError(f"{self.index_path}: not a readable segment index ({e})") from None
        if row is None and not create:
            self._db.close()
            raise SegmentStoreError(f"{self.index_path}: field schema_version is missing (an empty or foreign file, "
                                    "not a segment index)")
        if row is None:
            with self._transaction():
                self._db.execute("INSERT OR IGNORE INTO store_meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        elif str(row[0]) != str(SCHEMA_VERSION):
            raise SegmentStoreError(f"{self.index_path}: field schema_version is {row[0]!r}, this code reads {SCHEMA_VERSION}")

    # --- lifecycle ------------------------------------------------------------------------

    def close(self) -> None:
        """Close the index connection."""
        self._db.close()

    def __enter__(self) -> "SegmentStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _transaction(self):
        return _Transaction(self._db)

    # --- writing segments -----------------------------------------------------------------

    def open_clip(self, segment_id: str, fps: float, size: tuple[int, int]) -> ClipWriter:
        """Start the RGB clip of a new segment; frames go to a temporary file until :meth:`commit`."""
        validate_segment_id(segment_id)
        if self.has(segment_id):
            raise SegmentStoreError(f"{self.index_path}: segment_id {segment_id!r} already exists")
        if not fps > 0:
            raise SegmentStoreError(f"segment {segment_id}: field clip fps must be > 0, got {fps}")
        path = self.clips_dir / f"{segment_id}{CODECS[self.codec]}"
        tmp = path.with_name(f"{segment_id}{TMP_MARK}{os.getpid()}-{uuid.uuid4().hex[:8]}{CODECS[self.codec]}")
        return ClipWriter(path, tmp, self.codec, fps, size)

    def commit(self, segment: Segment, clip: ClipWriter) -> SegmentRecord:
        """Make a segment durable: finish its clip, write its skeleton, rename both, then index it."""
        try:
            validate_segment_id(segment.segment_id)
            _check_segment(segment)
            if clip.path.name != f"{segment.segment_id}{CODECS[self.codec]}":
                raise SegmentStoreError(f"segment {segment.segment_id}: clip {clip.path.name} belongs to another segment")
            if clip.n_frames == 0:
                raise SegmentStoreError(f"segment {segment.segment_id}: field clip has no frames")
            if self.has(segment.segment_id):
                raise SegmentStoreError(f"{self.index_path}: segment_id {segment.segment_id!r} already exists")
            clip.finish()
        except BaseException:
            clip.abort()
            raise
        clip_t = np.asarray(clip.times, np.float64)
        session = str(segment.meta.get("session", ""))
        meta = dict(segment.meta)
        meta.update(
            segment_id=segment.segment_id, session=session, track_id=int(segment.track_id),
            t_start=float(segment.t_start), t_end=float(segment.t_end), model_version=segment.model_version,
            predictions=list(segment.predictions), u=float(segment.u), u_terms=[float(x) for x in segment.u_terms],
            image_size=[int(segment.image_size[0]), int(segment.image_size[1])],
        )
        skel_path = self.skeletons_dir / f"{segment.segment_id}.npz"
        skel_tmp = skel_path.with_name(f"{segment.segment_id}{TMP_MARK}{os.getpid()}-{uuid.uuid4().hex[:8]}.npz")
        renamed: list[Path] = []
        try:
            with open(skel_tmp, "wb") as f:
                np.savez_compressed(f, **_segment_arrays(segment, clip_t, meta))
                f.flush()
                _fsync(f.fileno())
            clip_bytes, clip_sha = clip.tmp_path.stat().st_size, _sha256(clip.tmp_path)
            skel_bytes, skel_sha = skel_tmp.stat().st_size, _sha256(skel_tmp)
            os.replace(clip.tmp_path, clip.path)
            renamed.append(clip.path)
            os.replace(skel_tmp, skel_path)
            renamed.append(skel_path)
            _fsync_dir(self.clips_dir)
            _fsync_dir(self.skeletons_dir)
            row = (
                segment.segment_id, session, int(segment.track_id), float(segment.t_start), float(segment.t_end),
                _utc_now(), segment.model_version, float(segment.u), *(float(x) for x in segment.u_terms),
                json.dumps(list(segment.predictions)), int(np.asarray(segment.frames_t).shape[0]),
                int(segment.image_size[0]), int(segment.image_size[1]),
                clip.path.name, clip_bytes, clip_sha, clip.n_frames, clip.fps, float(clip_t[0]), float(clip_t[-1]),
                skel_path.name, skel_bytes, skel_sha, json.dumps(segment.meta, sort_keys=True),
            )
            with self._transaction():
                self._db.execute(f"INSERT INTO segments VALUES ({','.join('?' * len(row))})", row)
        except BaseException:
            # Nothing of this segment is indexed: remove its files so no orphan remains.
            clip.abort()
            skel_tmp.unlink(missing_ok=True)
            for p in renamed:
                p.unlink(missing_ok=True)
            raise
        return self.record(segment.segment_id)

    def add(self, segment: Segment, frames: Iterable[np.ndarray], frame_times: Sequence[float], fps: float) -> SegmentRecord:
        """Store a segment whose RGB frames are all at hand (tests, imports); same atomic path as the miner."""
        frames = list(frames)
        if not frames or len(frames) != len(frame_times):
            raise SegmentStoreError(
                f"segment {segment.segment_id}: field frames needs one time per frame, got {len(frames)} frames and "
                f"{len(frame_times)} times"
            )
        h, w = frames[0].shape[:2]
        clip = self.open_clip(segment.segment_id, fps, (w, h))
        try:
            for rgb, t in zip(frames, frame_times):
                clip.write(rgb, t)
        except BaseException:
            clip.abort()
            raise
        return self.commit(segment, clip)

    # --- reading segments -----------------------------------------------------------------

    def has(self, segment_id: str) -> bool:
        """Whether the index holds this segment."""
        return self._db.execute("SELECT 1 FROM segments WHERE segment_id=?", (segment_id,)).fetchone() is not None

    def _row_to_record(self, row: sqlite3.Row | tuple, verify: bool) -> SegmentRecord:
        (sid, session, track_id, t0, t1, created, version, u, ue, ud, uc, preds, n_frames, iw, ih,
         clip_file, clip_bytes, clip_sha, clip_frames, clip_fps, ct0, ct1, skel_file, skel_bytes, skel_sha, meta) = row

        def field(name: str, value, kind):
            """A column as ``kind``, or an error naming the row and the column (a hand-edited or damaged index)."""
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) if kind is not str else isinstance(value, str)
            if not ok:
                raise SegmentStoreError(f"{self.index_path}: segment {sid!r} field {name} is {value!r}, not a {kind.__name__}")
            return kind(value)

        for name, value in (("clip_file", clip_file), ("skeleton_file", skel_file)):
            if not isinstance(value, str) or Path(value).name != value or value in ("", ".", ".."):
                raise SegmentStoreError(f"{self.index_path}: segment {sid!r} field {name} {value!r} is not a file name in the store")
        clip_path, skel_path = self.clips_dir / clip_file, self.skeletons_dir / skel_file
        status = "ok"
        if verify:
            problems = [p for p in (self._file_problem("clip", clip_path, clip_bytes, clip_sha),
                                    self._file_problem("skeleton", skel_path, skel_bytes, skel_sha)) if p]
            status = "; ".join(problems) or "ok"
        try:
            meta_d = json.loads(meta)
            preds_t = json.loads(preds)
        except (json.JSONDecodeError, TypeError, ValueError, RecursionError):
            meta_d, preds_t, status = {}, [], f"index row {sid}: unreadable JSON in field meta/predictions"
        if not isinstance(preds_t, list) or not all(isinstance(x, str) for x in preds_t):
            preds_t, status = [], f"index row {sid}: field predictions is not a list of labels"
        return SegmentRecord(
            segment_id=sid, session=session, track_id=field("track_id", track_id, int), t_start=field("t_start", t0, float),
            t_end=field("t_end", t1, float), created_utc=created, model_version=version, u=field("u", u, float),
            u_terms=(field("u_entropy", ue, float), field("u_disagreement", ud, float), field("u_confidence", uc, float)),
            predictions=tuple(preds_t), n_frames=field("n_frames", n_frames, int),
            image_size=(field("image_w", iw, int), field("image_h", ih, int)), clip_path=clip_path,
            clip_frames=field("clip_frames", clip_frames, int), clip_fps=field("clip_fps", clip_fps, float),
            clip_t0=field("clip_t0", ct0, float), clip_t1=field("clip_t1", ct1, float),
            skeleton_path=skel_path, meta=meta_d, status=status,
        )

    @staticmethod
    def _file_problem(kind: str, path: Path, size: int, sha: str) -> str | None:
        if not path.is_file():
            return f"missing {kind} file {path.name}"
        actual = path.stat().st_size
        if actual != size:
            return f"corrupt {kind} file {path.name}: {actual} bytes, index says {size}"
        if _sha256(path) != sha:
            return f"corrupt {kind} file {path.name}: sha256 differs from the index"
        return None

    def records(self, verify: bool = True, session: str | None = None) -> list[SegmentRecord]:
        """All indexed segments in time order; with ``verify`` each carries the health of its files."""
        if session is None:
            rows = self._db.execute("SELECT * FROM segments ORDER BY session, t_start, segment_id").fetchall()
        else:
            rows = self._db.execute("SELECT * FROM segments WHERE session=? ORDER BY t_start, segment_id", (session,)).fetchall()
        return [self._row_to_record(r, verify) for r in rows]

    def record(self, segment_id: str, verify: bool = True) -> SegmentRecord:
        """One segment's index row; unknown ids raise :class:`SegmentStoreError`."""
        row = self._db.execute("SELECT * FROM segments WHERE segment_id=?", (segment_id,)).fetchone()
        if row is None:
            raise SegmentStoreError(f"{self.index_path}: no segment with segment_id {segment_id!r}")
        return self._row_to_record(row, verify)

    def load(self, segment_id: str) -> Segment:
        """The segment's skeleton sequence and metadata, validated against the index."""
        rec = self.record(segment_id, verify=False)
        path = rec.skeleton_path
        try:
            z = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            raise SegmentStoreError(f"{path}: skeleton file is missing") from None
        except Exception as e:  # noqa: BLE001  (zip and format errors of every kind are the file's)
            raise SegmentStoreError(f"{path}: skeleton file is unreadable ({e})") from None
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise SegmentStoreError(f"{path}: skeleton file is unreadable (a single .npy array, not an .npz)")
        with z:
            data = {k: read_npz_member(z, k, lambda f, problem: SegmentStoreError(f"{path}: field {f} {problem}"))
                    for k in z.files}
        for key in ("format", "body", "hands", "face", "frames_t", "clip_t", "meta"):
            if key not in data:
                raise SegmentStoreError(f"{path}: field {key} is missing")
        if str(data["format"]) != SEGMENT_FORMAT:
            raise SegmentStoreError(f"{path}: field format is {str(data['format'])!r}, expected {SEGMENT_FORMAT!r}")
        seg = Segment(
            segment_id=rec.segment_id, track_id=rec.track_id, t_start=rec.t_start, t_end=rec.t_end,
            body=data["body"], hands=data["hands"], face=data["face"], frames_t=data["frames_t"],
            model_version=rec.model_version, predictions=rec.predictions, u=rec.u, u_terms=rec.u_terms,
            image_size=rec.image_size, meta=rec.meta,
        )
        try:
            _check_segment(seg)
        except SegmentStoreError as e:
            raise SegmentStoreError(f"{path}: {e}") from None
        return seg

    def read_clip(self, segment_id: str) -> tuple[np.ndarray, np.ndarray]:
        """Decode a segment's clip: frames (N, H, W, 3) RGB uint8 and their capture times (N,)."""
        rec = self.record(segment_id, verify=False)
        times = np.linspace(rec.clip_t0, rec.clip_t1, rec.clip_frames)
        if rec.skeleton_path.is_file():
            try:
                with np.load(rec.skeleton_path, allow_pickle=False) as z:
                    times = np.asarray(z["clip_t"], np.float64)
            except (OSError, ValueError, KeyError, EOFError):
                pass  # fall back to evenly spaced times; the clip itself is what was asked for
        if not rec.clip_path.is_file():
            raise SegmentStoreError(f"{rec.clip_path}: clip file is missing")
        cap = cv2.VideoCapture(str(rec.clip_path))
        frames = []
        try:
            while True:
                ok, bgr = cap.read()
                if not ok:
                    break
                frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        finally:
            cap.release()
        if not frames:
            raise SegmentStoreError(f"{rec.clip_path}: clip file holds no decodable frames")
        n = min(len(frames), len(times))
        return np.stack(frames[:n]), times[:n]

    # --- maintenance ----------------------------------------------------------------------

    def orphans(self) -> list[Path]:
        """Files no index row references: temporary files and leftovers of interrupted writes."""
        referenced = set()
        for clip_file, skel_file in self._db.execute("SELECT clip_file, skeleton_file FROM segments"):
            referenced.update((clip_file, skel_file))
        out = []
        for d in (self.clips_dir, self.skeletons_dir):
            out.extend(p for p in sorted(d.iterdir()) if p.is_file() and p.name not in referenced)
        return out

    def sweep(self) -> list[Path]:
        """Delete orphaned files (only while no process writes this store: its temporary files look orphaned); returns them."""
        removed = self.orphans()
        for p in removed:
            p.unlink(missing_ok=True)
        return removed

    def integrity_check(self) -> str:
        """SQLite's own consistency check of the index ("ok" when sound)."""
        return str(self._db.execute("PRAGMA integrity_check").fetchone()[0])

    # --- labels and review decisions ------------------------------------------------------

    def set_labels(self, segment_id: str, clips: Sequence[LabeledClip], min_clip_s: float = 3.0) -> list[LabelRecord]:
        """Replace a segment's proposed clips (and any decisions on them); clips under ``min_clip_s`` are kept out."""
        if not self.has(segment_id):
            raise SegmentStoreError(f"{self.index_path}: no segment with segment_id {segment_id!r}")
        now = _utc_now()
        with self._transaction():
            self._db.execute("DELETE FROM labels WHERE segment_id=?", (segment_id,))
            for c in clips:
                if c.segment_id != segment_id:
                    raise SegmentStoreError(f"label for segment {c.segment_id!r} passed with segment {segment_id!r}")
                short = c.t_end - c.t_start < min_clip_s
                self._db.execute(
                    "INSERT INTO labels (segment_id, t_start, t_end, label, source, kept, drop_reason, proposed_utc)"
                    " VALUES (?,?,?,?,?,?,?,?)",
                    (segment_id, float(c.t_start), float(c.t_end), c.label, c.source, int(not short),
                     f"shorter than {min_clip_s:g} s" if short else "", now),
                )
        return self.labels(segment_id=segment_id)

    def labels(self, segment_id: str | None = None, kept: bool | None = None, pending: bool | None = None) -> list[LabelRecord]:
        """Proposed clips, filtered by segment, by the 3 s rule (``kept``) and by whether a decision is pending."""
        sql = ("SELECT label_id, segment_id, t_start, t_end, label, source, kept, drop_reason, decision, final_label,"
               " reviewer, note FROM labels WHERE 1=1")
        args: list = []
        if segment_id is not None:
            sql += " AND segment_id=?"
            args.append(segment_id)
        if kept is not None:
            sql += " AND kept=?"
            args.append(int(kept))
        if pending is not None:
            sql += " AND decision IS NULL" if pending else " AND decision IS NOT NULL"
        sql += " ORDER BY segment_id, t_start, label_id"
        return [
            LabelRecord(int(r[0]), r[1], float(r[2]), float(r[3]), r[4], r[5], bool(r[6]), r[7], r[8], r[9], r[10], r[11])
            for r in self._db.execute(sql, args)
        ]

    def decide(self, label_id: int, decision: str, final_label: str | None = None, reviewer: str = "", note: str = "") -> LabelRecord:
        """Record a review decision: accept (the proposed label), reject, or relabel (to ``final_label``)."""
        if decision not in DECISIONS:
            raise SegmentStoreError(f"decision {decision!r} is not one of {DECISIONS}")
        row = self._db.execute("SELECT label, kept FROM labels WHERE label_id=?", (int(label_id),)).fetchone()
        if row is None:
            raise SegmentStoreError(f"{self.index_path}: no label with label_id {label_id}")
        if decision == "accept":
            final_label = row[0]
        elif decision == "reject":
            final_label = None
        elif not final_label:
            raise SegmentStoreError(f"label {label_id}: decision 'relabel' needs a final_label")
        with self._transaction():
            self._db.execute(
                "UPDATE labels SET decision=?, final_label=?, reviewer=?, note=?, decided_utc=? WHERE label_id=?",
                (decision, final_label, reviewer, note, _utc_now(), int(label_id)),
            )
        return self.label(label_id)

    def label(self, label_id: int) -> LabelRecord:
        """One proposed clip by id."""
        found = [r for r in self.labels(segment_id=self._label_segment(label_id)) if r.label_id == int(label_id)]
        return found[0]

    def _label_segment(self, label_id: int) -> str:
        row = self._db.execute("SELECT segment_id FROM labels WHERE label_id=?", (int(label_id),)).fetchone()
        if row is None:
            raise SegmentStoreError(f"{self.index_path}: no label with label_id {label_id}")
        return row[0]


class _Transaction:
    """BEGIN IMMEDIATE ... COMMIT, rolled back on any exception (the connection is in autocommit mode)."""

    def __init__(self, db: sqlite3.Connection):
        self._db = db

    def __enter__(self) -> None:
        self._db.execute("BEGIN IMMEDIATE")

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self._db.execute("COMMIT")
        else:
            self._db.execute("ROLLBACK")
