"""Cloud labeler: request building and response parsing only (the real API is never called in tests)."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from sg.adaptation.labeling.base import LabelingError
from sg.adaptation.labeling.cloud import CloudConfig, CloudVideoLabeler, build_request, parse_response
from sg.adaptation.segments.store import SegmentStore
from sg.core.types import ALL_CLASSES, Segment

# A response as Gemini 2.5 Flash returns it with response_mime_type="application/json" (response.text).
RECORDED = json.dumps({"clips": [
    {"start_s": 0.0, "end_s": 3.4, "label": "idle"},
    {"start_s": 3.4, "end_s": 7.9, "label": "handshake"},
    {"start_s": 7.9, "end_s": 9.2, "label": "other"},
    {"start_s": 9.2, "end_s": 14.0, "label": "thumbs up"},
]})


def stored_segment(tmp_path) -> tuple[SegmentStore, Segment]:
    store = SegmentStore(tmp_path / "st")
    n = 11
    z = np.zeros
    seg = Segment("s1_a", 1, 100.0, 112.0, z((n, 11, 3), np.float32), z((n, 42, 3), np.float32), z((n, 3), np.float32),
                  np.linspace(100.0, 112.0, n), "v", ("idle",), 0.5, (0.5, 0.1, 0.1), meta={"session": "s1"})
    frames = [np.zeros((16, 16, 3), np.uint8)] * 13
    store.add(seg, frames, [99.5 + i for i in range(13)], 1.0)
    return store, seg


def test_request_carries_video_prompt_and_schema(tmp_path):
    store, seg = stored_segment(tmp_path)
    req = build_request(seg, store, CloudConfig())
    assert req.model == "gemini-2.5-flash" and req.mime_type == "video/mp4" and req.video_path.is_file()
    assert req.clip_t0 == pytest.approx(99.5) and req.clip_duration == pytest.approx(13.0)
    for c in ALL_CLASSES:
        assert f"- {c}:" in req.prompt
    schema = req.generation_config["response_schema"]
    assert schema["properties"]["clips"]["items"]["properties"]["label"]["enum"] == [*ALL_CLASSES, "other"]
    assert req.generation_config["response_mime_type"] == "application/json"
    assert req.generation_config["temperature"] == 0.0


def test_damaged_clip_is_not_sent(tmp_path):
    store, seg = stored_segment(tmp_path)
    store.record(seg.segment_id).clip_path.write_bytes(b"broken")
    with pytest.raises(LabelingError, match="damaged clip"):
        build_request(seg, store)


def test_recorded_response_becomes_clips_on_the_session_clock():
    clips = parse_response(RECORDED, "s1_a", clip_t0=99.5, clip_duration=13.0, source="gemini-2.5-flash")
    assert [(c.label, round(c.t_start, 3), round(c.t_end, 3)) for c in clips] == [
        ("idle", 99.5, 102.9), ("handshake", 102.9, 107.4), ("thumbs_up", 108.7, 112.5)]  # end clamped to the video
    assert all(c.source == "gemini-2.5-flash" for c in clips)


def test_fenced_json_list_and_clock_timestamps_are_understood():
    text = '```json\n[{"start_s": "0:01.5", "end_s": "00:00:05", "label": "Phone call"}]\n```'
    clips = parse_response(text, "x", 10.0, 20.0)
    assert [(c.label, c.t_start, c.t_end) for c in clips] == [("phone_call", 11.5, 15.0)]


@pytest.mark.parametrize("text, field", [
    ("not json", "not JSON"),
    ('{"clips": {"a": 1}}', "field clips must be a list"),
    ('{"clips": [{"start_s": 1, "label": "wave"}]}', r"clips\[0\].end_s is missing"),
    ('{"clips": [{"start_s": "soon", "end_s": 2, "label": "wave"}]}', r"clips\[0\].start_s"),
])
def test_malformed_responses_name_the_field(text, field):
    with pytest.raises(LabelingError, match=field):
        parse_response(text, "s1_a", 0.0, 10.0)


@pytest.mark.skipif(importlib.util.find_spec("google") is not None and importlib.util.find_spec("google.genai") is not None,
                    reason="google-genai installed: the missing-package message cannot be observed")
def test_missing_optional_package_says_how_to_install(tmp_path):
    store, seg = stored_segment(tmp_path)
    with pytest.raises(ImportError, match="pip install"):
        CloudVideoLabeler(store).label(seg)
