"""Rendered sensors: occlusion from rays, prop occlusion, detector boxes, noise, ground-truth mode."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sg.core import skeleton as sk
from sg.core.types import Track
from sim.scene import PropSpec
from sim.sensors import SensorError, SegmentationDetector
from sim.world import PersonSpec, World, WorldConfig

RIGHT_HAND = slice(sk.RIGHT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET + 21)


@pytest.fixture(scope="module")
def world():
    # the hand-set (modelled) noise these tests describe; the fitted default is tested in test_calibrate.py
    w = World(WorldConfig(props=(PropSpec("screen", -30.0, 0.0),), noise_model="modelled"), seed=1)
    yield w
    w.close()


def _hold(recording_factory, n, target):
    return recording_factory(n=n, right_wrist=np.tile(target, (n, 1)))


def _pose(world, person=0):
    frame = world.camera.read()
    det = world.detector.detect(frame)
    assert len(det), "person not detected"
    return world.pose_estimator.estimate(frame, [Track(7, det.xyxy[0], float(det.score[0]))])[0]


def test_hand_behind_the_torso_is_occluded_with_low_confidence(world, recording_factory):
    rec = _hold(recording_factory, 10, [-0.22, -0.06, -0.35])
    world.reset([PersonSpec(rec, 2.0, 0.0)])
    world.move_prop(0, -30.0, 0.0)
    world.step()
    ob = world.observation(0)
    assert ob.in_frame[RIGHT_HAND].all()
    assert not ob.visible[RIGHT_HAND].any()
    pose = _pose(world)
    assert pose.keypoints[RIGHT_HAND, 2].max() <= 0.31
    assert pose.keypoints[sk.LEFT_SHOULDER, 2] > 0.6  # the rest of the body is still seen


def test_hand_in_front_of_the_torso_is_visible(world, recording_factory):
    rec = _hold(recording_factory, 10, [0.35, -0.08, -0.15])
    world.reset([PersonSpec(rec, 2.0, 0.0)])
    world.move_prop(0, -30.0, 0.0)
    world.step()
    ob = world.observation(0)
    assert ob.visible[sk.RIGHT_WRIST]
    assert ob.visible[RIGHT_HAND].mean() > 0.6
    pose = _pose(world)
    assert np.median(pose.keypoints[RIGHT_HAND, 2][ob.visible[RIGHT_HAND]]) > 0.5


def test_a_prop_between_camera_and_hand_occludes_it(world, recording_factory):
    rec = _hold(recording_factory, 10, [0.35, -0.08, -0.15])
    world.reset([PersonSpec(rec, 2.5, 0.0)])
    world.move_prop(0, -30.0, 0.0)
    world.step()
    hand = world.keypoints_3d(0)[RIGHT_HAND].mean(0)
    assert world.observation(0).visible[RIGHT_HAND].mean() > 0.6
    cam, _ = world.camera.pose()
    x, y = cam[:2] + 0.5 * (hand[:2] - cam[:2])
    world.move_prop(0, float(x), float(y), yaw=0.0)  # a 1 m wide, 1.6 m high screen halfway
    ob = world.observation(0)
    assert not ob.visible[RIGHT_HAND].any()
    assert ob.in_frame[RIGHT_HAND].all()


def test_detector_boxes_contain_the_visible_pixels(world, recording_factory, wave_targets):
    rec = recording_factory(n=30, right_wrist=wave_targets(30))
    world.reset([PersonSpec(rec, 2.5, -0.25), PersonSpec(rec, 3.2, 0.3)])
    world.move_prop(0, -30.0, 0.0)
    r = mujoco.Renderer(world.model, height=480, width=640)
    r.enable_segmentation_rendering()
    for _ in range(3):
        for _ in range(5):
            world.step()
        frame = world.camera.read()
        det = world.detector.detect(frame)
        r.update_scene(world.data, camera=world.camera.cam_id)
        seg = r.render()[..., 0]
        owner = world.geom_owner[np.clip(seg, 0, None)]
        owner[seg < 0] = -1
        assert sorted(world.person_for_box(box) for box in det.xyxy) == [0, 1]
        for box in det.xyxy:
            i = world.person_for_box(box)
            rows, cols = np.nonzero(owner == i)
            x1, y1, x2, y2 = box
            inside = (cols + 0.5 >= x1) & (cols + 0.5 <= x2) & (rows + 0.5 >= y1) & (rows + 0.5 <= y2)
            assert inside.mean() > 0.995, (i, inside.mean())
            assert (x2 - x1) * (y2 - y1) < 2.0 * (np.ptp(cols) + 1) * (np.ptp(rows) + 1)  # and are not loose
    r.close()


def test_a_person_hidden_behind_a_screen_is_missed(world, standing_recording):
    world.reset([PersonSpec(standing_recording, 3.0, 0.0)])
    world.move_prop(0, 1.2, 0.0, yaw=0.0)
    world.step()
    assert len(world.detector.detect(world.camera.read())) == 0


def test_keypoint_noise_is_a_few_pixels_on_the_body_and_larger_on_the_hands(world, recording_factory):
    rec = _hold(recording_factory, 40, [0.35, -0.08, -0.15])
    world.reset([PersonSpec(rec, 2.0, 0.0)], seed=2)
    world.move_prop(0, -30.0, 0.0)
    body_err, hand_err = [], []
    for _ in range(30):
        world.step()
        ob = world.observation(0)
        pose = world.pose_estimator.pose_of(0)
        err = np.linalg.norm(pose.keypoints[:, :2] - ob.uv, axis=1)
        body_err.append(err[:11][ob.visible[:11]])
        hand_err.append(err[RIGHT_HAND][ob.visible[RIGHT_HAND]])
    body, hand = np.median(np.concatenate(body_err)), np.median(np.concatenate(hand_err))
    assert 1.5 < body < 10.0
    assert hand > 1.8 * body


def test_ground_truth_mode_is_exact_with_full_confidence(recording_factory, wave_targets):
    rec = recording_factory(n=10, right_wrist=wave_targets(10))
    with World(WorldConfig(sensing="ground-truth"), seed=0) as w:
        w.reset([PersonSpec(rec, 2.0, 0.0)])
        w.step()
        ob = w.observation(0)
        pose = _pose(w)
        np.testing.assert_allclose(pose.keypoints[:, :2], ob.uv, atol=1e-3)
        assert np.all(pose.keypoints[ob.in_frame, 2] == 1.0)
        assert pose.distance == pytest.approx(2.0, abs=0.1)


def test_depth_is_measured_from_the_head_camera_ahead_of_the_pelvis(recording_factory):
    """The robot's distance reading is camera-to-mid-hip: ~5 cm less than the scorer's pelvis-to-mid-hip."""
    with World(WorldConfig(sensing="ground-truth", width=320, height=240), seed=0) as w:
        w.reset([PersonSpec(recording_factory(n=10), 1.3, 0.0)])
        w.step()
        pose = _pose(w)
        cam, _ = w.camera.pose()
        assert cam[0] - w.base_xy()[0] == pytest.approx(0.054, abs=0.005)
        assert w.person_distance(0) - pose.distance == pytest.approx(0.054, abs=0.005)


def test_each_track_gets_the_pose_of_the_person_it_covers(world, standing_recording):
    world.move_prop(0, -30.0, 0.0)
    world.reset([PersonSpec(standing_recording, 2.5, -0.3), PersonSpec(standing_recording, 3.0, 0.3)])
    world.step()
    frame = world.camera.read()
    det = world.detector.detect(frame)
    tracks = [Track(11 + k, box, 0.9) for k, box in enumerate(det.xyxy[::-1])]   # any order, any ids
    poses = world.pose_estimator.estimate(frame, tracks)
    for track, pose in zip(tracks, poses):
        i = world.person_for_box(track.xyxy)
        assert pose.track_id == track.track_id
        assert np.median(np.linalg.norm(pose.keypoints[:17, :2] - world.observation(i).uv[:17], axis=1)) < 10.0
        assert pose.distance == pytest.approx(world.observation(i).distance, rel=0.1)
    # no side channel: the world, its settings, the random stream and the estimator's own per-person draws
    assert set(vars(world.pose_estimator)) == {"_world", "noise", "mode", "rng", "_prev", "_offsets"}


def test_face_angles_follow_the_head(world, standing_recording):
    world.move_prop(0, -30.0, 0.0)
    world.reset([PersonSpec(standing_recording, 2.0, 0.0, facing=0.0)])
    world.step()
    frontal = world.pose_estimator.pose_of(0).face
    assert abs(frontal[0]) < 0.2 and frontal[2] > 0.5
    world.reset([PersonSpec(standing_recording, 2.0, 0.0, facing=0.7)])  # turned to the person's left
    world.step()
    assert world.observation(0).face[0] > 0.3
    world.reset([PersonSpec(standing_recording, 2.0, 0.0, facing=np.pi)])  # back to the robot
    world.step()
    assert world.pose_estimator.pose_of(0).face[2] < 0.2


def test_the_torsos_facing_is_measured_from_the_line_to_the_camera(world, standing_recording):
    world.move_prop(0, -30.0, 0.0)
    for bearing, facing in ((0.0, 0.0), (0.25, 0.5), (-0.25, -0.5), (0.1, 2.5)):
        world.reset([PersonSpec(standing_recording, 2.5, bearing, facing=facing)])
        world.step()
        assert abs(world.observation(0).facing) == pytest.approx(abs(facing), abs=0.05)
    world.reset([PersonSpec(standing_recording, 2.5, 0.0, facing=0.5)])
    world.step()
    turned = world.observation(0).facing
    world.reset([PersonSpec(standing_recording, 2.5, 0.0, facing=-0.5)])
    world.step()
    assert np.sign(turned) == -np.sign(world.observation(0).facing)      # signed: one way or the other


def test_unknown_sensing_mode_is_rejected(world):
    with pytest.raises(SensorError, match="mode"):
        SegmentationDetector(world, mode="magic")


def test_a_person_close_enough_to_fill_the_view_is_detected_with_few_joints_in_it():
    """At 0.75 m, side-on, fewer than a quarter of the body joints are in view, but the person fills it."""
    import math

    from sim.motion.participants import make_pool
    from sim.motion.transitions import idle

    w = World(WorldConfig(), seed=0)
    try:
        w.reset([PersonSpec(idle(make_pool("lab", 1)[0], 2.0), distance=0.75, bearing=0.0, facing=math.pi / 2,
                            hand_prop="none")])
        w.step()
        frame = w.camera.read()
        (box, pixels), = w.person_boxes().values()
        assert w.observation(0).visible[:17].mean() < w.detector.config.min_visible_keypoints
        assert pixels >= w.detector.config.large_pixels and len(w.detector.detect(frame)) == 1
    finally:
        w.close()


@pytest.mark.parametrize("sensing", ["rendered", "ground-truth"])
def test_face_yaw_and_pitch_are_the_robots_function_of_the_reported_landmarks(sensing, standing_recording):
    # the robot computes them from 2-D landmarks (sg.hardware.face); the simulated sensor reports the same quantity
    from sg.hardware.face import face_pose_from_keypoints

    w = World(WorldConfig(sensing=sensing), seed=3)
    try:
        w.reset([PersonSpec(standing_recording, 2.2, 0.1, facing=0.3)])
        for _ in range(5):
            w.step()
            pose = w.pose_estimator.pose_of(0)
            assert pose.face[:2] == pytest.approx(face_pose_from_keypoints(pose.keypoints)[:2], abs=1e-5)
    finally:
        w.close()


def test_a_hand_is_misplaced_as_a_whole_more_than_finger_by_finger(standing_recording):
    # PoseNoiseConfig.part_shared: the modelled error of a hand's points is mostly common to the hand
    w = World(WorldConfig(noise_model="modelled"), seed=4)
    try:
        w.reset([PersonSpec(standing_recording, 2.0, 0.0)])
        common, own = [], []
        for _ in range(60):
            w.step()
            ob, pose = w.observation(0), w.pose_estimator.pose_of(0)
            e = (pose.keypoints[RIGHT_HAND, :2] - ob.uv[RIGHT_HAND])[ob.visible[RIGHT_HAND]]
            if len(e) >= 10:
                common.append(e.mean(0))
                own.append(e - e.mean(0))
        share = np.var(np.array(common)) / (np.var(np.array(common)) + np.var(np.concatenate(own)))
        assert share > 0.4   # independent points (no shared part) would give about 1 / 21 here
    finally:
        w.close()
