"""COCO-WholeBody JSON import: axes, gaps (interpolated, trimmed, refused, template-filled), mirroring, smoothing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sg.core import skeleton as sk
from sim.motion.gestures import perform
from sim.motion.importers import MotionImportError
from sim.motion.importers.assemble import make_recording
from sim.motion.importers.frame import UP_ROTATIONS, to_participant_frame
from sim.motion.importers.keypoints import import_keypoints_json
from sim.motion.participants import make_pool
from sim.motion.recording import bone_lengths, validate_recording


@pytest.fixture(scope="module")
def truth() -> np.ndarray:
    """A generated wave (30 fps) in the participant frame, as the normaliser itself would place it."""
    rec = perform(make_pool("lab")[1], "wave", 0)
    return to_participant_frame(rec.joints.astype(np.float64)[:75], "<truth>")[0]


def camera_style(joints: np.ndarray, yaw: float = 2.0, shift=(0.4, -1.1, 3.0)) -> np.ndarray:
    """The person turned by ``yaw`` about the vertical, moved, and written y-down (up = -y)."""
    c, s = np.cos(yaw), np.sin(yaw)
    turned = joints @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + np.array(shift)
    return turned @ UP_ROTATIONS["-y"]          # inverse of the -y -> z rotation: back to y-down


def write_json(path, joints, fps=30.0, scores=None, flat=False, **header) -> str:
    frames = []
    for t, frame in enumerate(joints):
        points = [None if not np.all(np.isfinite(p)) else [float(v) for v in p] for p in frame]
        if flat:
            points = [v for p in frame for v in (p if np.all(np.isfinite(p)) else [None] * 3)]
            points = [None if v is None or not np.isfinite(v) else float(v) for v in points]
        entry = {"keypoints": points}
        if scores is not None:
            entry["scores"] = [float(x) for x in scores[t]]
        frames.append(entry)
    path.write_text(json.dumps({"fps": fps, "frames": frames, **header}))
    return str(path)


def test_a_camera_style_sequence_comes_back_in_the_participant_frame(tmp_path, truth):
    path = write_json(tmp_path / "cam.json", camera_style(truth), up="-y")
    joints, info = import_keypoints_json(path)
    assert np.abs(joints - truth).max() < 1e-5
    assert info["frames_dropped"] == [] and info["frames_interpolated"] == {} and info["filled_parts"] == {}
    assert info["mirrored_source"] is False and info["hands"] == "measured"
    flat, _ = import_keypoints_json(write_json(tmp_path / "flat.json", camera_style(truth), flat=True, up="-y"))
    np.testing.assert_allclose(flat, joints)
    cm, _ = import_keypoints_json(write_json(tmp_path / "cm.json", camera_style(truth) * 100, up="-y", units="cm"))
    assert np.abs(cm - joints).max() < 1e-5


def test_short_gaps_are_interpolated_and_listed_and_score_zero_counts_as_missing(tmp_path, truth):
    points = truth.copy()
    points[20:23, sk.LEFT_WRIST] = np.nan
    scores = np.ones(points.shape[:2])
    scores[40:42, sk.RIGHT_ELBOW] = 0.0
    joints, info = import_keypoints_json(write_json(tmp_path / "gaps.json", points, scores=scores))
    assert info["frames_interpolated"] == {"left_wrist": [[20, 22]], "right_elbow": [[40, 41]]}
    expected = truth[19, sk.LEFT_WRIST] + 0.5 * (truth[23, sk.LEFT_WRIST] - truth[19, sk.LEFT_WRIST])
    np.testing.assert_allclose(joints[21, sk.LEFT_WRIST], expected, atol=1e-9)
    assert np.abs(joints[40:42, sk.RIGHT_ELBOW] - truth[40:42, sk.RIGHT_ELBOW]).max() < 0.05
    assert np.all(np.isfinite(joints))


def test_missing_frames_at_the_ends_are_dropped_and_long_body_gaps_refused(tmp_path, truth):
    points = truth.copy()
    points[:4] = np.nan
    points[70:, 13] = np.nan                       # left knee
    joints, info = import_keypoints_json(write_json(tmp_path / "ends.json", points))
    assert info["frames_dropped"] == [[0, 3], [70, 74]] and joints.shape[0] == 66
    points = truth.copy()
    points[30:45, sk.RIGHT_WRIST] = np.nan
    with pytest.raises(MotionImportError, match=r"long\.json: field 'frames\[30\]\.keypoints\[10\]': keypoint "
                                                r"right_wrist is missing for frames 30\.\.44 \(0\.50 s > --max-gap 0\.25 s\)"):
        import_keypoints_json(write_json(tmp_path / "long.json", points))
    joints, info = import_keypoints_json(tmp_path / "long.json", max_gap_s=1.0)
    assert info["frames_interpolated"] == {"right_wrist": [[30, 44]]}


def test_a_part_never_seen_is_a_rigid_template_and_the_recording_validates(tmp_path, truth):
    points = truth.copy()
    points[:, sk.LEFT_HAND] = np.nan
    points[:, sk.FACE] = np.nan
    points[10:40, 17:20] = np.nan                       # the left foot lost for a second
    joints, info = import_keypoints_json(write_json(tmp_path / "parts.json", points))
    assert set(info["filled_parts"]) == {"face", "left_hand", "left_foot"}
    assert info["hands"] == {"left": "posed-from-wrist", "right": "measured"}
    np.testing.assert_allclose(joints[:, sk.RIGHT_HAND], truth[:, sk.RIGHT_HAND], atol=1e-9)   # measured kept
    hand = tuple((sk.LEFT_HAND_OFFSET + p, sk.LEFT_HAND_OFFSET + j) for j, p in enumerate(sk.HAND21_PARENTS) if p >= 0)
    assert np.ptp(bone_lengths(joints, hand), axis=0).max() < 1e-9
    span = np.linalg.norm(joints[:, 23] - joints[:, 39], axis=1)
    assert np.ptp(span) < 1e-9 and 0.1 < span[0] < 0.2
    # The fitted face sits on the head: its nose tip near the measured nose.
    assert np.linalg.norm(joints[:, sk.FACE_NOSE_TIP] - joints[:, 0], axis=1).max() < 0.02
    assert joints[:, [17, 18], 0].mean() > joints[:, 15, 0].mean()               # toes forward of the ankle
    rec = make_recording(joints, 30.0, "wave", "p01", {"source": "parts.json"}, None, "parts.json")
    validate_recording(rec)


def test_a_mirrored_sequence_is_reflected_so_left_stays_left(tmp_path, truth):
    mirrored = truth * np.array([-1.0, 1.0, 1.0])        # a left-handed source: the nose points backwards
    joints, info = import_keypoints_json(write_json(tmp_path / "mirror.json", mirrored))
    assert info["mirrored_source"] is True
    assert np.abs(joints - truth).max() < 1e-6


@pytest.mark.parametrize("method", ["savgol", "oneeuro"])
def test_smoothing_reduces_estimator_noise(tmp_path, truth, method):
    rng = np.random.default_rng(0)
    noisy = truth + rng.normal(0.0, 0.01, truth.shape)
    path = write_json(tmp_path / "noisy.json", noisy)
    raw, _ = import_keypoints_json(path, smoothing="none")
    smoothed, info = import_keypoints_json(path, smoothing=method)
    assert info["smoothing"] == method and info["smoothing_params"]
    # Compare after removing the frame-0 placement (noise moves the origin a little).
    err = lambda j: np.sqrt(np.mean((j - j[:, 5:13].mean(1, keepdims=True) - (truth - truth[:, 5:13].mean(1, keepdims=True))) ** 2))  # noqa: E731
    assert err(smoothed) < 0.8 * err(raw)


def test_bad_files_name_the_file_and_the_field(tmp_path, truth):
    bad = tmp_path / "bad.json"
    bad.write_text('{"fps": 30,\n "frames": [}')
    with pytest.raises(MotionImportError, match=r"bad\.json: line 2: not valid JSON"):
        import_keypoints_json(bad)
    path = write_json(tmp_path / "short.json", truth[:3, :130])
    with pytest.raises(MotionImportError, match=r"short\.json: field 'frames\[0\]\.keypoints': .*got shape \(130, 3\)"):
        import_keypoints_json(path)
    path = write_json(tmp_path / "nofps.json", truth[:3], fps="fast")
    with pytest.raises(MotionImportError, match=r"nofps\.json: field 'fps'"):
        import_keypoints_json(path)
    path = write_json(tmp_path / "up.json", truth[:3], up="x")
    with pytest.raises(MotionImportError, match=r"up\.json: field 'up'"):
        import_keypoints_json(path)
    holistic = tmp_path / "mp.json"
    holistic.write_text(json.dumps({"fps": 30, "frames": [{"pose_world_landmarks": [[0, 0, 0, 1]] * 30}]}))
    with pytest.raises(MotionImportError, match=r"mp\.json: field 'frames\[0\]\.pose_world_landmarks': must be 33"):
        import_keypoints_json(holistic)


def test_a_mediapipe_holistic_world_sequence_gives_the_body_and_templated_hands_and_face(tmp_path, truth):
    from sg.perception.mediapipe_wholebody import BODY_FROM_POSE

    camera = camera_style(truth)                           # MediaPipe world axes: y down
    frames = []
    for t, frame in enumerate(camera):
        pose = np.tile(frame[0], (33, 1))
        pose[list(BODY_FROM_POSE)] = frame[:17]
        pose[[31, 29, 32, 30]] = frame[[17, 19, 20, 22]]
        rows = np.hstack([pose, np.full((33, 1), 0.9)])
        frames.append({"pose_world_landmarks": rows.tolist(), "left_hand_landmarks": None} if t != 5 else
                      {"pose_world_landmarks": None})
    path = tmp_path / "holistic.json"
    path.write_text(json.dumps({"fps": 30, "frames": frames}))
    joints, info = import_keypoints_json(path)
    assert info["source_format"] == "mediapipe-holistic-world/1" and info["up"] == "-y"
    assert set(info["filled_parts"]) == {"face", "left_hand", "right_hand"}
    assert info["frames_interpolated"]["nose"] == [[5, 5]]
    body = [k for k in range(17)]
    keep = [t for t in range(len(truth)) if t != 5]
    assert np.abs(joints[keep][:, body] - truth[keep][:, body]).max() < 1e-5
    rec = make_recording(joints, 30.0, "wave", "p01", {}, None, "holistic.json")
    validate_recording(rec)
