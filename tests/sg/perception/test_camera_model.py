import math

import numpy as np
import pytest

from sg.perception.camera_model import D435_COLOR, PinholeCamera


def test_d435_colour_at_640x480_has_the_4_3_crop_field_of_view():
    assert math.degrees(D435_COLOR.fovy_rad) == pytest.approx(42.5)
    assert math.degrees(D435_COLOR.hfov_rad) == pytest.approx(54.8, abs=0.1)
    assert D435_COLOR.focal_px == pytest.approx(240 / math.tan(math.radians(42.5) / 2))


def test_from_hfov_inverts_hfov():
    cam = PinholeCamera.from_hfov(640, 480, math.radians(60))
    assert cam.hfov_rad == pytest.approx(math.radians(60))
    assert cam.focal_px == pytest.approx(320 / math.tan(math.radians(30)))


def test_bearing_is_zero_at_the_centre_and_positive_to_the_left():
    cam = D435_COLOR
    assert cam.bearing(320) == pytest.approx(0.0)
    assert cam.bearing(0) == pytest.approx(0.5 * cam.hfov_rad)
    assert cam.bearing(640) == pytest.approx(-0.5 * cam.hfov_rad)


def test_distance_from_box_follows_the_pinhole_model_and_refuses_cut_boxes():
    cam = D435_COLOR
    near = cam.distance_from_box(np.array([0, 20, 10, 420]))
    far = cam.distance_from_box(np.array([0, 20, 10, 220]))
    assert far == pytest.approx(2 * near)
    assert near == pytest.approx(cam.focal_px * 1.7 / 400)
    assert np.isnan(cam.distance_from_box(np.array([0, 0, 10, 300])))      # touches the top edge
    assert np.isnan(cam.distance_from_box(np.array([0, 100, 10, 479.5])))  # touches the bottom edge
    assert np.isnan(cam.distance_from_box(np.array([0, 100, 10, 100])))


def test_resizing_keeps_the_vertical_field_of_view():
    big = D435_COLOR.resized(1280, 960)
    assert big.fovy_rad == D435_COLOR.fovy_rad and big.focal_px == pytest.approx(2 * D435_COLOR.focal_px)


@pytest.mark.parametrize("kwargs", [dict(width=0, height=480, fovy_rad=0.7), dict(width=640, height=480, fovy_rad=3.2)])
def test_a_bad_camera_is_refused_naming_the_field(kwargs):
    with pytest.raises(ValueError, match="PinholeCamera"):
        PinholeCamera(**kwargs)
