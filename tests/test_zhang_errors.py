"""Bad input to calib.zhang: a clear CalibrationError (an InputError) naming the view and the reason."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from calib.zhang import CalibrationError, calibrate
from scenes.errors import InputError
from scenes.rotation import matrix_to_rvec, rvec_to_matrix
from synthetic import DEFAULT_CAMERA, board_points, make_views
from scenes.camera import project


def _raises(reason, *args, match=None, **kwargs):
    with pytest.raises(CalibrationError, match=match) as info:
        calibrate(*args, **kwargs)
    assert info.value.reason == reason
    assert isinstance(info.value, InputError)
    return str(info.value)


@pytest.fixture
def views():
    return make_views(5, noise_px=0.1, seed=21)


def test_too_few_points_in_a_view(views):
    obj = list(views.object_points)
    img = list(views.image_points)
    obj[2], img[2] = obj[2][:3], img[2][:3]
    msg = _raises("too_few_points", obj, img, views.image_size)
    assert "view 2" in msg and "3 points" in msg


def test_too_few_views_with_and_without_skew(views):
    msg = _raises("too_few_views", views.object_points[:2], views.image_points[:2], views.image_size, skew=True)
    assert "at least 3 views" in msg
    msg = _raises("too_few_views", views.object_points[:1], views.image_points[:1], views.image_size)
    assert "at least 2 views" in msg
    # 2 views are enough without skew, 3 with it (a minimal set: noise-free and a mild lens, so the
    # closed form from so few views is not upset by the distortion it ignores)
    mild = make_views(3, camera=dataclasses.replace(DEFAULT_CAMERA, dist=(-0.02, 0.0, 0.0, 0.0, 0.0)), seed=22)
    r2 = calibrate(mild.object_points[:2], mild.image_points[:2], mild.image_size, radial=1, tangential=False)
    r3 = calibrate(mild.object_points, mild.image_points, mild.image_size, skew=True, radial=1, tangential=False)
    assert r2.converged and r3.converged


PINHOLE = dataclasses.replace(DEFAULT_CAMERA, dist=(0.0,) * 5)
CAMERAS = pytest.mark.parametrize("camera", [DEFAULT_CAMERA, PINHOLE], ids=["distorted", "pinhole"])


def _views_with_rotations(Rs, ts, camera):
    obj = board_points(10, 7, 0.025)
    img = [project(obj, matrix_to_rvec(R), t, camera) for R, t in zip(Rs, ts)]
    return [obj] * len(Rs), img


@CAMERAS
def test_views_parallel_to_the_image_are_refused(camera):
    Rs = [rvec_to_matrix(np.array([0.0, 0.0, a])) for a in (0.0, 0.3, -0.4, 0.8)]
    ts = [np.array([-0.1 + 0.02 * i, -0.07, 0.6 + 0.05 * i]) for i in range(4)]
    obj, img = _views_with_rotations(Rs, ts, camera)
    msg = _raises("degenerate_views", obj, img, camera.image_size)
    assert "parallel to the image plane" in msg and "tilted views" in msg


@CAMERAS
def test_views_parallel_to_each_other_are_refused(camera):
    R = rvec_to_matrix(np.array([0.5, 0.2, 0.1]))
    ts = [np.array([-0.1 + 0.03 * i, -0.08 + 0.01 * i, 0.7 + 0.05 * i]) for i in range(4)]
    obj, img = _views_with_rotations([R] * 4, ts, camera)
    msg = _raises("degenerate_views", obj, img, camera.image_size)
    assert "parallel planes" in msg and "rotate the board" in msg


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_coordinates(views, bad):
    img = [p.copy() for p in views.image_points]
    img[1][7, 0] = bad
    msg = _raises("not_finite", views.object_points, img, views.image_size)
    assert "view 1" in msg and "image_points[7]" in msg
    obj = [o.copy() for o in views.object_points]
    obj[3][0, 1] = bad
    msg = _raises("not_finite", obj, views.image_points, views.image_size)
    assert "view 3" in msg and "object_points[0]" in msg


def test_mismatched_lengths(views):
    msg = _raises("mismatched_lengths", views.object_points, views.image_points[:4], views.image_size)
    assert "5 views of object_points but 4" in msg
    img = list(views.image_points)
    img[0] = img[0][:-1]
    msg = _raises("mismatched_lengths", views.object_points, img, views.image_size)
    assert "view 0" in msg and "70 object points but 69 image points" in msg
    _raises("mismatched_lengths", views.object_points, views.image_points, views.image_size, view_names=["a", "b"])


def test_collinear_points(views):
    obj = list(views.object_points)
    img = list(views.image_points)
    obj[4] = obj[4][:10]  # the first row of the board: one line
    img[4] = img[4][:10]
    msg = _raises("collinear_points", obj, img, views.image_size)
    assert "view 4" in msg and "one line" in msg


def test_non_planar_object_points(views):
    obj = [o.copy() for o in views.object_points]
    obj[0][5, 2] = 0.01
    msg = _raises("non_planar", obj, views.image_points, views.image_size)
    assert "z = 0" in msg


def test_bad_options_and_shapes(views):
    _raises("bad_option", views.object_points, views.image_points, views.image_size, radial=4)
    _raises("bad_option", views.object_points, views.image_points, views.image_size, fix_aspect=True, aspect_ratio=-1.0)
    _raises("bad_shape", views.object_points, views.image_points, (0, 480))
    _raises("bad_shape", views.object_points[0], views.image_points[0], views.image_size)
    _raises("bad_shape", [o[:, :1] for o in views.object_points], views.image_points, views.image_size)


def test_suspect_views_are_named_by_index_and_name():
    # When the closed form fails, the views most likely to blame are named: here view 1 is
    # 3 deg from fronto-parallel and views 2 and 3 are 2 deg apart (boards of known pose,
    # H = K [r1 r2 t] exactly).
    from calib.zhang.closed_form import suspect_views

    K = PINHOLE.K
    rots = [np.array([0.5, 0.0, 0.0]), np.array([np.radians(3.0), 0.0, 0.1]),
            np.array([0.0, 0.6, 0.0]), np.array([0.0, 0.6 + np.radians(2.0), 0.0])]
    H = []
    for r in rots:
        R = rvec_to_matrix(r)
        H.append(K @ np.stack([R[:, 0], R[:, 1], np.array([-0.1, -0.05, 0.8])], axis=1))
    names = ["a", "b", "c", "d"]
    text = suspect_views(np.array(H), PINHOLE.image_size, names)
    # (the angles come from plane normals with a guessed K, so they are close, not exact)
    assert re.search(r"nearly parallel to the image plane: view 1 \('b'\) at 3(\.\d)? deg", text), text
    assert re.search(r"view 2 \('c'\) and view 3 \('d'\) \(2(\.\d)? deg\)", text), text
    assert "view 0" not in text
    assert suspect_views(np.array(H[:1] + H[2:3]), PINHOLE.image_size, ["a", "c"]) == ""


@CAMERAS
def test_all_parallel_views_are_named(camera):
    R = rvec_to_matrix(np.array([0.5, 0.2, 0.1]))
    ts = [np.array([-0.1 + 0.03 * i, -0.08 + 0.01 * i, 0.7 + 0.05 * i]) for i in range(4)]
    obj, img = _views_with_rotations([R] * 4, ts, camera)
    msg = _raises("degenerate_views", obj, img, camera.image_size, view_names=["w", "x", "y", "z"])
    assert "'w', 'x', 'y', 'z'" in msg
