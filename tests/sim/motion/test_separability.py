"""The separability measurement: camera projection, window cutting, leave-participant-out scoring."""

from __future__ import annotations

import numpy as np
import pytest

from sim.motion.gestures import perform
from sim.motion.participants import make_pool
from sim.motion.separability import (CameraConfig, SeparabilityConfig, evaluate, make_dataset, place, project, run,
                                     windows_of)


def test_projection_puts_the_optical_axis_at_the_image_centre():
    camera = CameraConfig(pitch_down_rad=0.0)
    px = project(np.array([[3.0, 0.0, camera.height_m], [3.0, 0.5, camera.height_m], [3.0, 0.0, 0.0]]), camera)
    np.testing.assert_allclose(px[0], [320.0, 240.0])
    assert px[1, 0] < 320.0          # +y (the camera's left) appears on the image left
    assert px[2, 1] > 240.0          # the floor appears below the centre


def test_placed_person_faces_the_camera_and_windows_stay_in_phase():
    rec = perform(make_pool("lab")[0], "wave", 0)
    world = place(rec, 2.2, 0.0, 0.0)
    assert world[0, 0, 0] < world[0, 3, 0]           # nose closer to the camera than the left ear
    assert world[0, 5, 1] < 0.0 < world[0, 6, 1]      # the subject's left shoulder is on the camera's right
    cut = windows_of(rec, project(world, CameraConfig()), 16, 8)
    start, end = rec.phases[0]
    assert cut.shape[1:] == (16, 53, 2)
    assert len(cut) == len(range(int(np.ceil(start * rec.fps)), int(np.floor(end * rec.fps)) - 16 + 2, 8))


def test_small_run_scores_every_participant_and_is_deterministic():
    config = SeparabilityConfig(takes=1, classes=("wave", "stop"))
    data = make_dataset(config)
    assert set(data.subject.tolist()) == {p.participant_id for p in make_pool("lab")}
    result = evaluate(data)
    for acc in result.accuracy.values():
        assert acc.shape == (10,) and np.all((0.0 <= acc) & (acc <= 1.0))
    assert result.confusion["ridge_linear"].sum() == len(data.label)
    np.testing.assert_array_equal(data.windows, make_dataset(config).windows)


@pytest.mark.slow
def test_ten_classes_are_learnable_but_not_trivial():
    """The motion is tuned so simple baselines land well below a good recognizer's ~95 %, above chance."""
    result = run(SeparabilityConfig(takes=2))
    nn = result.accuracy["nearest_neighbour"].mean()
    linear = result.accuracy["ridge_linear"].mean()
    assert 0.6 < nn < 0.99 and 0.6 < linear < 0.99
    assert result.accuracy["wrist_only_nn"].mean() < 0.92
