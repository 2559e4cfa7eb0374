"""Cloud video-model labeler (Gemini-style): send a segment's RGB clip, get single-action clips back.

Needs the optional ``google-genai`` package and an API key in the environment (``GEMINI_API_KEY``
by default). Only :func:`build_request` and :func:`parse_response` run without them, which is
what the tests exercise; :meth:`CloudVideoLabeler.label` makes a real, billed request.
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from sg.adaptation.labeling.base import LabelingError, normalize_label
from sg.adaptation.segments.store import SegmentStore
from sg.core.types import ALL_CLASSES, LabeledClip, Segment

# What each class looks like, for the prompt (docs/protocols.md, "Gesture vocabulary and behaviour map").
CLASS_DESCRIPTIONS: dict[str, str] = {
    "come": "beckoning the viewer closer with a hand or arm",
    "wave": "waving a raised open hand side to side as a greeting",
    "stop": "holding an open palm out toward the viewer to halt them",
    "phone_call": "holding a phone (or a hand shaped like one) at the ear",
    "occupied": "both hands busy in front of the torso, e.g. typing on a phone at chest height, head down",
    "idle": "standing without any communicative gesture",
    "scratch_head": "scratching the head or the back of the head with one hand",
    "handshake": "extending a hand forward at waist height to offer a handshake",
    "salute": "raising a flat hand to the brow in a salute",
    "thumbs_up": "showing a raised thumb with a closed fist",
}
OTHER = "other"
MIME_TYPES = {".mp4": "video/mp4", ".avi": "video/avi", ".mov": "video/mov", ".webm": "video/webm"}


@dataclass(frozen=True)
class CloudConfig:
    """Which model to ask and how."""

    model: str = "gemini-2.5-flash"
    api_key_env: str = "GEMINI_API_KEY"
    classes: tuple[str, ...] = field(default=ALL_CLASSES)
    temperature: float = 0.0
    inline_limit_bytes: int = 18 * 1024 * 1024   # larger clips go through the File API (inline limit is 20 MB)
    upload_timeout_s: float = 300.0


@dataclass(frozen=True)
class CloudRequest:
    """Everything one generate-content call sends, independent of the client library."""

    model: str
    prompt: str
    video_path: Path
    mime_type: str
    generation_config: dict[str, Any]
    clip_t0: float        # session time of the clip's first frame
    clip_duration: float  # seconds


def response_schema(classes: Sequence[str]) -> dict[str, Any]:
    """The structured-output schema: {"clips": [{"start_s", "end_s", "label"}]}."""
    clip = {
        "type": "OBJECT",
        "properties": {
            "start_s": {"type": "NUMBER", "description": "start, seconds from the beginning of the video"},
            "end_s": {"type": "NUMBER", "description": "end, seconds from the beginning of the video"},
            "label": {"type": "STRING", "enum": [*classes, OTHER]},
        },
        "required": ["start_s", "end_s", "label"],
    }
    return {"type": "OBJECT", "properties": {"clips": {"type": "ARRAY", "items": clip}}, "required": ["clips"]}


def build_prompt(classes: Sequence[str], duration_s: float) -> str:
    """The instruction text: split into single actions, timestamp them, name each from the vocabulary."""
    lines = [f"- {c}: {CLASS_DESCRIPTIONS.get(c, c.replace('_', ' '))}" for c in classes]
    return (
        f"The video ({duration_s:.1f} s) was recorded by a greeter robot's head camera. Split it into "
        "consecutive single-action clips of the person nearest the camera. For each clip give its start "
        f"and end in seconds from the beginning of the video and one label from this list, or \"{OTHER}\" "
        "when none fits:\n" + "\n".join(lines) + "\nClips must not overlap. Answer with JSON only."
    )


def build_request(segment: Segment, store: SegmentStore, config: CloudConfig = CloudConfig()) -> CloudRequest:
    """Assemble the request for one stored segment (reads nothing but the index row)."""
    rec = store.record(segment.segment_id)
    if not rec.ok:
        raise LabelingError(f"segment {segment.segment_id}: cannot send a damaged clip ({rec.status})")
    mime = MIME_TYPES.get(rec.clip_path.suffix.lower())
    if mime is None:
        raise LabelingError(f"{rec.clip_path}: no video MIME type known for suffix {rec.clip_path.suffix!r}")
    duration = max(rec.clip_t1 - rec.clip_t0, rec.clip_frames / rec.clip_fps)
    return CloudRequest(
        model=config.model,
        prompt=build_prompt(config.classes, duration),
        video_path=rec.clip_path,
        mime_type=mime,
        generation_config={
            "temperature": config.temperature,
            "response_mime_type": "application/json",
            "response_schema": response_schema(config.classes),
        },
        clip_t0=rec.clip_t0,
        clip_duration=duration,
    )


def _seconds(value: Any, where: str) -> float:
    """A timestamp as seconds: a number, "12.5", "0:12.5" or "00:00:12.5"."""
    if isinstance(value, bool):
        raise LabelingError(f"{where}: expected seconds, got {value!r}")
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str) and re.fullmatch(r"\s*\d+(:\d+){0,2}(\.\d+)?\s*", value):
        total = 0.0
        for part in value.strip().split(":"):
            total = total * 60.0 + float(part)
        return total
    raise LabelingError(f"{where}: expected seconds, got {value!r}")


def parse_response(
    text: str,
    segment_id: str,
    clip_t0: float,
    clip_duration: float,
    classes: Sequence[str] = ALL_CLASSES,
    source: str = "cloud",
) -> list[LabeledClip]:
    """Turn the model's JSON answer into clips on the session clock; "other" and unknown labels are dropped."""
    where = f"cloud response for segment {segment_id}"
    body = text.strip()
    fence = re.fullmatch(r"```(?:json)?\s*(.*?)\s*```", body, flags=re.S)
    if fence:
        body = fence.group(1)
    try:
        data = json.loads(body)
    except json.JSONDecodeError as e:
        raise LabelingError(f"{where}: not JSON ({e.msg} at character {e.pos})") from None
    items = data.get("clips") if isinstance(data, dict) else data
    if not isinstance(items, list):
        raise LabelingError(f"{where}: field clips must be a list, got {type(items).__name__}")
    clips = []
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise LabelingError(f"{where}: clips[{i}] must be an object")
        for key in ("start_s", "end_s", "label"):
            if key not in item:
                raise LabelingError(f"{where}: field clips[{i}].{key} is missing")
        s = _seconds(item["start_s"], f"{where}: field clips[{i}].start_s")
        e = _seconds(item["end_s"], f"{where}: field clips[{i}].end_s")
        s, e = max(0.0, s), min(clip_duration, e)
        label = normalize_label(str(item["label"]), classes)
        if label is None or e <= s:
            continue  # "other", an unknown class, or a clip outside the video
        clips.append(LabeledClip(segment_id, clip_t0 + s, clip_t0 + e, label, source))
    return sorted(clips, key=lambda c: c.t_start)


class CloudVideoLabeler:
    """Labels stored segments with a cloud video model (Gemini API through ``google-genai``)."""

    def __init__(self, store: SegmentStore, config: CloudConfig = CloudConfig()):
        self.store = store
        self.config = config
        self._client = None

    @property
    def source(self) -> str:
        """The name recorded with each proposed clip."""
        return self.config.model

    def _get_client(self):
        if self._client is None:
            try:
                from google import genai
            except ImportError:
                raise ImportError(
                    "the cloud labeler needs the optional package google-genai: pip install 'google-genai>=1.0' "
                    "(or pip install -e '.[cloud]')"
                ) from None
            key = os.environ.get(self.config.api_key_env)
            if not key:
                raise LabelingError(f"environment variable {self.config.api_key_env} must hold a Gemini API key")
            self._client = genai.Client(api_key=key)
        return self._client

    def _video_part(self, request: CloudRequest):
        client = self._get_client()
        from google.genai import types

        if request.video_path.stat().st_size <= self.config.inline_limit_bytes:
            return types.Part.from_bytes(data=request.video_path.read_bytes(), mime_type=request.mime_type)
        uploaded = client.files.upload(file=str(request.video_path), config={"mime_type": request.mime_type})
        deadline = time.monotonic() + self.config.upload_timeout_s
        while getattr(uploaded.state, "name", str(uploaded.state)) == "PROCESSING":
            if time.monotonic() > deadline:
                raise TimeoutError(f"{request.video_path}: upload still processing after {self.config.upload_timeout_s} s")
            time.sleep(2.0)
            uploaded = client.files.get(name=uploaded.name)
        if getattr(uploaded.state, "name", str(uploaded.state)) != "ACTIVE":
            raise LabelingError(f"{request.video_path}: the File API rejected the upload (state {uploaded.state})")
        return uploaded

    def label(self, segment: Segment) -> list[LabeledClip]:
        """Send the segment's clip and parse the clips the model returns."""
        client = self._get_client()  # first, so a missing package or key fails with its own message
        from google.genai import types

        request = build_request(segment, self.store, self.config)
        response = client.models.generate_content(
            model=request.model,
            contents=[self._video_part(request), request.prompt],
            config=types.GenerateContentConfig(**request.generation_config),
        )
        if not response.text:
            raise LabelingError(f"cloud response for segment {segment.segment_id}: empty (blocked or no candidates)")
        return parse_response(response.text, segment.segment_id, request.clip_t0, request.clip_duration,
                              self.config.classes, self.source)
