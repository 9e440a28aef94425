"""Zhang on a built board: object points with small heights off z = 0 (calib.zhang.inputs.BUILT_TOL), taken by
the maximum-likelihood stage (calib.zhang.jacobians.fill_jacobian's ``board_z``)."""

from __future__ import annotations

import numpy as np
import pytest

from calib.zhang import CalibrationError, calibrate
from calib.zhang.jacobians import fill_jacobian, jacobian_buffer
from calib.zhang.inputs import BUILT_TOL, pack_views
from scenes.camera import project
from tests.synthetic import DEFAULT_CAMERA, make_views


def _bowed(obj, bow_m):
    """The board's points with mrcal's bow across y (``bow_m`` at the middle row, 0 at the ends)."""
    v = 2.0 * (obj[:, 1] - obj[:, 1].min()) / np.ptp(obj[:, 1]) - 1.0
    out = obj.copy()
    out[:, 2] = bow_m * (1.0 - v * v)
    return out


def test_the_heights_jacobian_is_the_derivative_of_the_projection():
    # every column of fill_jacobian with heights against central differences of project() of the 3-D points
    v = make_views(3, seed=5)
    cam = DEFAULT_CAMERA
    built = [_bowed(o, 2e-3) for o in v.object_points]
    board_T = np.stack([b[:, :2].T for b in built])
    z = np.stack([b[:, 2] for b in built])
    rows = list(range(len(cam.param_names)))
    buf = jacobian_buffer(3, board_T.shape[2], rows)
    full = cam.to_vector()
    uv = fill_jacobian(board_T, full, v.rvecs, v.tvecs, rows, buf, board_z=z)
    for i, b in enumerate(built):
        assert np.allclose(uv[i].T, project(b, v.rvecs[i], v.tvecs[i], cam), atol=1e-9)
    names = list(cam.param_names) + ["rx", "ry", "rz", "tx", "ty", "tz"]
    for k, name in enumerate(names):
        h = 1e-6 * max(1.0, abs(full[k])) if k < len(full) else 1e-7

        def ev(d):
            f, r, t = full.copy(), v.rvecs.copy(), v.tvecs.copy()
            if k < len(full):
                f[k] += d
            elif k < len(full) + 3:
                r[:, k - len(full)] += d
            else:
                t[:, k - len(full) - 3] += d
            from scenes.camera import Camera
            c = Camera.from_vector(cam.image_size, f, cam.model)
            return np.stack([project(b, r[i], t[i], c).T.reshape(-1) for i, b in enumerate(built)])

        fd = (ev(h) - ev(-h)) / (2 * h)
        got = buf[:, k]
        assert np.abs(fd - got).max() <= 1e-5 * max(1.0, np.abs(got).max()), name


def test_a_bowed_board_given_as_built_calibrates_without_its_bias():
    # 12 views of a board bowed by 1.5 mm, 0.05 px of noise. Calibrated as flat, the bow biases the camera by
    # many of its standard deviations (and the residual is far above the noise); given its heights, zhang's
    # estimate is within 4 standard deviations of the truth in fx, fy, cx, cy, k1 and its RMS is the noise's
    # (measured: as flat fx and fy are 8.9 and 7.9 standard deviations off).
    v = make_views(12, noise_px=0.0, seed=11, tilt_deg=(20.0, 50.0))
    rng = np.random.default_rng(2)
    built = [_bowed(o, 1.5e-3) for o in v.object_points]
    img = [project(b, r, t, DEFAULT_CAMERA) + rng.normal(0.0, 0.05, (len(b), 2))
           for b, r, t in zip(built, v.rvecs, v.tvecs)]
    flat = calibrate(v.object_points, img, DEFAULT_CAMERA.image_size)
    good = calibrate(built, img, DEFAULT_CAMERA.image_size)
    truth = {"fx": DEFAULT_CAMERA.fx, "fy": DEFAULT_CAMERA.fy, "cx": DEFAULT_CAMERA.cx, "cy": DEFAULT_CAMERA.cy,
             "k1": DEFAULT_CAMERA.dist[0]}

    def z(res):
        got = {"fx": res.camera.fx, "fy": res.camera.fy, "cx": res.camera.cx, "cy": res.camera.cy,
               "k1": res.camera.dist[0]}
        return {n: abs(got[n] - truth[n]) / res.stddev[n] for n in truth}

    assert max(z(good).values()) < 4.0, z(good)
    assert max(z(flat).values()) > 5.0, z(flat)  # measured: fx 8.9, fy 7.9 standard deviations off
    noise = 0.05 * np.sqrt(2.0)  # the RMS of a point's 2-D residual (measured: 0.069 as built, 0.75 as flat)
    assert good.rms < 1.05 * noise and flat.rms > 3 * noise, (good.rms, flat.rms)


def test_heights_beyond_a_built_boards_are_refused():
    v = make_views(4, seed=3)
    extent = np.ptp(v.object_points[0][:, 0])
    ok = [_bowed(o, 0.5 * BUILT_TOL * extent) for o in v.object_points]
    assert pack_views(ok, v.image_points, v.image_size).board_z is not None
    assert pack_views(v.object_points, v.image_points, v.image_size).board_z is None
    bad = [_bowed(o, 1.5 * BUILT_TOL * extent) for o in v.object_points]
    with pytest.raises(CalibrationError, match="view 0 .*z = 0.*2% of its extent"):
        pack_views(bad, v.image_points, v.image_size)


def test_opencv_refuses_a_built_boards_heights_instead_of_dropping_them():
    pytest.importorskip("cv2", reason="OpenCV (opencv-contrib-python-headless, installed by .ci/setup) is the reference")
    from calib.calibrators.opencv import calibrate as calibrate_opencv

    v = make_views(4, seed=3)
    built = [_bowed(o, 1e-3) for o in v.object_points]
    with pytest.raises(CalibrationError, match="view 0 .*built board's heights.*with zhang"):
        calibrate_opencv(built, v.image_points, v.image_size)
