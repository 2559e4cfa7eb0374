"""Online mining of uncertain segments (paper Eq. 3, u > 0.3) into a :class:`SegmentStore`.

Call :meth:`SegmentMiner.add_frame` with every camera frame and :meth:`SegmentMiner.observe`
with every classified window (confident ones too). Uncertain windows of one track merge while
they overlap; the merged segment's RGB clip (from ``pre_roll_s`` before its first window to
``post_roll_s`` after its last) is streamed to a temporary video file as frames arrive, so
memory holds only a short ring buffer. Its skeleton sequence covers the same span as the clip,
built from every window of the track observed inside it, so a labeller's clip boundaries cut
skeleton frames as well as video. ``Segment.t_start``/``t_end`` are the uncertain span; the
clip span is in ``meta["clip_t0"]``/``meta["clip_t1"]``. A segment closes, and is committed
atomically, once no later window of that track can overlap it any more, when it reaches
``max_segment_s``, or on :meth:`flush`.
Mining never stops the robot: a failed write (e.g. a full disk) is logged and counted.
"""

from __future__ import annotations

import collections
import datetime as _dt
import logging
from dataclasses import dataclass, field

import numpy as np

from sg.adaptation.segments.store import ClipWriter, SegmentRecord, SegmentStore
from sg.core.types import Frame, Prediction, Segment, Window

log = logging.getLogger(__name__)


@dataclass
class _OpenSegment:
    track_id: int
    t_start: float
    t_end: float
    clip: ClipWriter
    last_written_t: float
    windows: list[Window] = field(default_factory=list)       # the uncertain windows merged into the segment
    predictions: list[Prediction] = field(default_factory=list)
    context: list[Window] = field(default_factory=list)       # other windows of the track inside the clip
    window_span: float = 0.0


@dataclass(frozen=True)
class MinerStats:
    """Counts since the miner was created."""

    windows_seen: int
    windows_mined: int
    segments_written: int
    write_failures: int


class SegmentMiner:
    """Saves merged uncertain windows of each track as segments (RGB clip + skeleton + metadata)."""

    def __init__(
        self,
        store: SegmentStore,
        threshold: float = 0.3,
        clip_fps: float = 30.0,
        pre_roll_s: float = 0.5,
        post_roll_s: float = 0.5,
        max_segment_s: float = 60.0,
        model_version: str = "unknown",
        session: str | None = None,
        merge_gap_s: float = 0.0,
    ):
        if not clip_fps > 0 or min(pre_roll_s, post_roll_s, merge_gap_s) < 0 or not max_segment_s > 0:
            raise ValueError(
                f"SegmentMiner: clip_fps and max_segment_s must be > 0, rolls and merge gap >= 0; got "
                f"clip_fps={clip_fps}, pre_roll_s={pre_roll_s}, post_roll_s={post_roll_s}, "
                f"max_segment_s={max_segment_s}, merge_gap_s={merge_gap_s}"
            )
        self.store = store
        self.threshold = float(threshold)
        self.clip_fps = float(clip_fps)
        self.pre_roll_s = float(pre_roll_s)
        self.post_roll_s = float(post_roll_s)
        self.max_segment_s = float(max_segment_s)
        # 0 = the paper's rule (windows merge only when they overlap); > 0 also bridges short confident gaps.
        self.merge_gap_s = float(merge_gap_s)
        self.model_version = model_version
        self.session = session or _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S")
        # Ring buffer: enough frames for the pre-roll plus the longest window seen (grown on demand).
        self._buffer_s = self.pre_roll_s + 1.0
        self._frames: collections.deque[Frame] = collections.deque()
        self._open: dict[int, _OpenSegment] = {}
        self._recent: dict[int, collections.deque[Window]] = {}
        self._seq = 0
        self._seen = self._mined = self._written = self._failed = 0
        self.records: list[SegmentRecord] = []  # segments committed by this miner, in order

    # --- inputs ---------------------------------------------------------------------------

    def add_frame(self, frame: Frame) -> None:
        """Buffer one camera frame, stream it into open segments, close segments that can no longer grow."""
        if self._frames and frame.t <= self._frames[-1].t:
            if frame.t == self._frames[-1].t:
                return  # a repeated frame adds nothing to a clip
            # The clock went backwards (a new session, a reset sim): what is open belongs to the old clock.
            self.flush()
            self._frames.clear()
            self._recent.clear()
        # Own copy of the colour image only: a camera may reuse its buffer, and depth is not clipped.
        self._frames.append(Frame(rgb=np.array(frame.rgb, copy=True), t=float(frame.t), index=frame.index))
        while self._frames and self._frames[0].t < frame.t - self._buffer_s:
            self._frames.popleft()
        frame = self._frames[-1]
        for seg in list(self._open.values()):
            self._write_due(seg, frame)
            grow_limit = seg.t_end + max(self.post_roll_s, seg.window_span + self._frame_dt() + self.merge_gap_s)
            if frame.t >= grow_limit or frame.t - seg.t_start >= self.max_segment_s:
                self._close(seg)

    def observe(self, window: Window, prediction: Prediction) -> None:
        """Consider one classified window; windows with u above the threshold are mined."""
        if window.track_id != prediction.track_id:
            raise ValueError(
                f"SegmentMiner.observe: window of track {window.track_id} paired with a prediction for track "
                f"{prediction.track_id}"
            )
        self._seen += 1
        span = (window.body.shape[0] - 1) * self._frame_dt()
        w_start, w_end = window.t_end - span, window.t_end
        self._remember(window, span)
        seg = self._open.get(window.track_id)
        if not prediction.u > self.threshold:
            if seg is not None:
                seg.context.append(window)  # the skeleton covers the clip's post-roll too
            return
        self._mined += 1
        self._buffer_s = max(self._buffer_s, self.pre_roll_s + span + 0.5)
        if seg is not None and w_start > seg.t_end + self.merge_gap_s + 1e-6:
            self._close(seg)
            seg = None
        if seg is None:
            seg = self._start(window.track_id, w_start, w_end, window.image_size)
            if seg is None:
                return
        seg.t_start = min(seg.t_start, w_start)
        seg.t_end = max(seg.t_end, w_end)
        seg.window_span = max(seg.window_span, span)
        seg.windows.append(window)
        seg.predictions.append(prediction)

    def _remember(self, window: Window, span: float) -> None:
        """Keep each track's recent windows, so a new segment's skeleton covers its clip's pre-roll."""
        recent = self._recent.setdefault(window.track_id, collections.deque())
        recent.append(window)
        horizon = window.t_end - (self.pre_roll_s + span + 1e-6)
        while recent and recent[0].t_end < horizon:
            recent.popleft()

    def flush(self, now: float | None = None) -> list[SegmentRecord]:
        """Close and write every open segment (frames after ``now`` are not waited for); returns them."""
        del now  # open clips already hold every frame received; nothing later is awaited
        before = len(self.records)
        for seg in list(self._open.values()):
            self._close(seg)
        return self.records[before:]

    def close(self) -> None:
        """Flush open segments and drop the frame buffer."""
        self.flush()
        self._frames.clear()
        self._recent.clear()

    @property
    def stats(self) -> MinerStats:
        """Counts of windows seen and mined, segments written and failed writes."""
        return MinerStats(self._seen, self._mined, self._written, self._failed)

    # --- internals ------------------------------------------------------------------------

    def _frame_dt(self) -> float:
        if len(self._frames) >= 2:
            ts = np.fromiter((f.t for f in self._frames), float, len(self._frames))
            return float(np.median(np.diff(ts)))
        return 1.0 / self.clip_fps

    def _start(self, track_id: int, w_start: float, w_end: float, image_size: tuple[int, int]) -> _OpenSegment | None:
        self._seq += 1
        segment_id = f"{self.session}_k{track_id}_t{int(round(w_start * 1000)):09d}_{self._seq:04d}"
        size = self._frames[-1].size if self._frames else tuple(image_size)
        try:
            clip = self.store.open_clip(segment_id, self.clip_fps, size)
        except (OSError, ValueError) as e:
            self._failed += 1
            log.warning("segment %s not recorded: %s", segment_id, e)
            return None
        seg = _OpenSegment(track_id, w_start, w_end, clip, last_written_t=-np.inf)
        clip_from = w_start - self.pre_roll_s
        try:
            for f in self._frames:
                if f.t >= clip_from - 1e-9:
                    self._write_due(seg, f)
        except (OSError, ValueError) as e:
            clip.abort()
            self._failed += 1
            log.warning("segment %s not recorded: %s", segment_id, e)
            return None
        seg.context.extend(w for w in self._recent.get(track_id, ()) if w.t_end >= clip_from)
        self._open[track_id] = seg
        return seg

    def _write_due(self, seg: _OpenSegment, frame: Frame) -> None:
        """Write ``frame`` unless it comes too soon after the last one for the clip frame rate."""
        if frame.t - seg.last_written_t >= 0.75 / self.clip_fps:
            seg.clip.write(frame.rgb, frame.t)
            seg.last_written_t = frame.t

    def _close(self, seg: _OpenSegment) -> None:
        del self._open[seg.track_id]
        try:
            segment = self._build_segment(seg)
            record = self.store.commit(segment, seg.clip)
        except (OSError, ValueError) as e:
            seg.clip.abort()
            self._failed += 1
            log.warning("segment of track %d at %.2f s not recorded: %s", seg.track_id, seg.t_start, e)
            return
        self.records.append(record)
        self._written += 1

    def _build_segment(self, seg: _OpenSegment) -> Segment:
        """Merge the overlapping windows into one per-frame skeleton sequence."""
        dt = self._frame_dt()
        clip_t = seg.clip.times
        lo = (clip_t[0] if clip_t else seg.t_start) - 0.5 * dt
        hi = (clip_t[-1] if clip_t else seg.t_end) + 0.5 * dt
        windows = {id(w): w for w in seg.windows + seg.context}  # a window may be both, keep it once
        order = sorted(windows.values(), key=lambda w: w.t_end)
        body, hands, face, times = [], [], [], []
        for w in order:
            t = w.t_end - dt * np.arange(w.body.shape[0] - 1, -1, -1)
            new = (t >= lo) & (t <= hi)
            if times:
                new &= t > times[-1] + 0.5 * dt
            body.extend(w.body[new])
            hands.extend(w.hands[new])
            face.extend(w.face[new])
            times.extend(t[new].tolist())
        preds = seg.predictions
        worst = int(np.argmax([p.u for p in preds]))
        meta = {
            "session": self.session,
            "clip_t0": clip_t[0] if clip_t else seg.t_start,
            "clip_t1": clip_t[-1] if clip_t else seg.t_end,
            "miner": {"threshold": self.threshold, "clip_fps": self.clip_fps, "pre_roll_s": self.pre_roll_s,
                      "post_roll_s": self.post_roll_s},
            "classes": list(preds[0].classes),
            "windows": [
                {"t_end": float(p.t), "label": p.label, "confidence": p.confidence, "u": float(p.u),
                 "u_terms": [float(x) for x in p.u_terms], "fused": [float(x) for x in p.fused]}
                for p in preds
            ],
        }
        return Segment(
            segment_id=seg.clip.path.stem,
            track_id=seg.track_id,
            t_start=float(seg.t_start),
            t_end=float(seg.t_end),
            body=np.asarray(body, np.float32),
            hands=np.asarray(hands, np.float32),
            face=np.asarray(face, np.float32),
            frames_t=np.asarray(times, np.float64),
            model_version=self.model_version,
            predictions=tuple(p.label for p in preds),
            u=float(preds[worst].u),
            u_terms=tuple(float(x) for x in preds[worst].u_terms),
            image_size=tuple(seg.windows[0].image_size),
            meta=meta,
        )
