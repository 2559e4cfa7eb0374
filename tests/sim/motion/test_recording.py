"""sg-recording/1: round trip, reproducible bytes, and the validator's rejections."""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile

import numpy as np
import pytest

from sim.motion.gestures import perform
from sim.motion.participants import make_pool
from sim.motion.recording import (FORMAT, Recording, RecordingError, appearance, load_recording, save_recording,
                                  validate_recording)


@pytest.fixture(scope="module")
def rec() -> Recording:
    return perform(make_pool("lab")[0], "wave", 0)


def _write_npz(path, arrays: dict) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    path.write_bytes(buffer.getvalue())


def _arrays(rec: Recording) -> dict:
    return {
        "format": np.array(FORMAT), "joints": rec.joints, "fps": np.array(rec.fps), "label": np.array(rec.label),
        "participant": np.array(rec.participant), "phases": rec.phases, "meta": np.array(json.dumps(rec.meta)),
    }


def test_round_trip_keeps_every_field(tmp_path, rec):
    path = save_recording(tmp_path / "a.npz", rec)
    back = load_recording(path)
    np.testing.assert_array_equal(back.joints, rec.joints)
    assert (back.fps, back.label, back.participant) == (rec.fps, rec.label, rec.participant)
    np.testing.assert_array_equal(back.phases, rec.phases)
    assert back.meta == json.loads(json.dumps(rec.meta))
    assert back.duration == pytest.approx(rec.num_frames / rec.fps)
    assert back.times[1] == pytest.approx(1.0 / rec.fps)


def test_same_recording_gives_same_bytes(tmp_path, rec):
    a = save_recording(tmp_path / "a.npz", rec).read_bytes()
    b = save_recording(tmp_path / "b.npz", perform(make_pool("lab")[0], "wave", 0)).read_bytes()
    assert a == b


def test_save_is_atomic_and_leaves_no_temp_files(tmp_path, rec):
    save_recording(tmp_path / "x.npz", rec)
    bad = dataclasses.replace(rec, label="dance")
    with pytest.raises(RecordingError):
        save_recording(tmp_path / "y.npz", bad)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.npz"]


def test_foreign_writer_files_load(tmp_path, rec):
    """A file written by plain numpy (another source) loads as long as it follows the schema."""
    _write_npz(tmp_path / "foreign.npz", _arrays(rec))
    assert load_recording(tmp_path / "foreign.npz").label == "wave"


@pytest.mark.parametrize("key", ["format", "joints", "fps", "label", "participant", "phases", "meta"])
def test_missing_key_is_named(tmp_path, rec, key):
    arrays = _arrays(rec)
    del arrays[key]
    _write_npz(tmp_path / "bad.npz", arrays)
    with pytest.raises(RecordingError, match=rf"bad\.npz.*'{key}'.*missing"):
        load_recording(tmp_path / "bad.npz")


@pytest.mark.parametrize("change, field, message", [
    (lambda a: a.update(joints=a["joints"][:, :120]), "joints", "shape"),
    (lambda a: a.update(joints=a["joints"].astype(np.float64)), "joints", "dtype"),
    (lambda a: a["joints"].__setitem__((3, 10, 1), np.nan), "joints", "non-finite"),
    (lambda a: a["joints"].__setitem__((3, 10, 1), np.inf), "joints", "non-finite"),
    (lambda a: a.update(fps=np.array(5.0)), "fps", r"\[10, 240\]"),
    (lambda a: a.update(fps=np.array(1000.0)), "fps", r"\[10, 240\]"),
    (lambda a: a.update(fps=np.array("thirty")), "fps", "number"),
    (lambda a: a.update(label=np.array("dance")), "label", "unknown label"),
    (lambda a: a.update(format=np.array("sg-recording/0")), "format", "expected"),
    (lambda a: a.update(meta=np.array("{not json")), "meta", "JSON"),
    (lambda a: a.update(meta=np.array("[1, 2]")), "meta", "object"),
    (lambda a: a.update(phases=np.array([[2.0, 1.0]], np.float32)), "phases", "start < end"),
    (lambda a: a.update(phases=np.zeros((2, 3), np.float32)), "phases", "shape"),
    (lambda a: a.update(participant=np.array("")), "participant", "non-empty"),
    (lambda a: a.update(meta=np.array(json.dumps({"appearance": {"skin": [2, 0, 0]}}))), "meta.appearance", ""),
])
def test_bad_field_is_rejected_with_file_and_field(tmp_path, rec, change, field, message):
    arrays = {k: v.copy() for k, v in _arrays(rec).items()}
    change(arrays)
    _write_npz(tmp_path / "bad.npz", arrays)
    with pytest.raises(RecordingError, match=rf"bad\.npz: field '{field}.*{message}"):
        load_recording(tmp_path / "bad.npz")


def test_bone_length_jump_is_rejected(tmp_path, rec):
    """A swapped elbow in one frame (a broken conversion) changes the upper-arm length abruptly."""
    arrays = {k: v.copy() for k, v in _arrays(rec).items()}
    arrays["joints"][20, 8] = arrays["joints"][20, 7]
    _write_npz(tmp_path / "jump.npz", arrays)
    with pytest.raises(RecordingError, match=r"jump\.npz: field 'joints'.*bone right_shoulder-right_elbow jumps"):
        load_recording(tmp_path / "jump.npz")


def test_small_bone_noise_is_accepted(rec):
    """Lifted or motion-capture sources jitter a little; that is not a broken file."""
    noisy = rec.joints + np.random.default_rng(0).normal(0, 0.003, rec.joints.shape).astype(np.float32)
    validate_recording(dataclasses.replace(rec, joints=noisy), "noisy")


@pytest.mark.parametrize("content", [b"", b"not a zip at all", b"PK\x03\x04broken"])
def test_unreadable_file_gives_recording_error(tmp_path, content):
    (tmp_path / "junk.npz").write_bytes(content)
    with pytest.raises(RecordingError, match=r"junk\.npz"):
        load_recording(tmp_path / "junk.npz")


def test_missing_file_and_pickled_object_arrays(tmp_path, rec):
    with pytest.raises(RecordingError, match="no such file"):
        load_recording(tmp_path / "absent.npz")
    arrays = _arrays(rec)
    arrays["meta"] = np.array([{"a": 1}], dtype=object)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    (tmp_path / "pickle.npz").write_bytes(buffer.getvalue())
    with pytest.raises(RecordingError, match=r"pickle\.npz"):
        load_recording(tmp_path / "pickle.npz")


def test_file_is_a_plain_zip_of_npy_members(tmp_path, rec):
    path = save_recording(tmp_path / "a.npz", rec)
    with zipfile.ZipFile(path) as archive:
        assert sorted(archive.namelist()) == sorted(f"{k}.npy" for k in _arrays(rec))


def test_appearance_defaults_for_sources_without_colours(rec):
    bare = dataclasses.replace(rec, meta={})
    colours = appearance(bare)
    assert set(colours) == {"skin", "shirt", "trousers", "hair"}
    assert appearance(rec)["shirt"] == tuple(rec.meta["appearance"]["shirt"])
