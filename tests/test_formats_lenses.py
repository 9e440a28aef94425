"""Exports of the rational, thin-prism and fisheye lenses, read back by the real readers; what a format cannot hold is refused.

The same standard as tests/test_formats.py (its TOL_PX, 1e-9 px: 17 significant digits written,
so only each implementation's round-off differs): OpenCV's files through cv2.FileStorage and
cv2.projectPoints / cv2.fisheye.projectPoints, ROS's through PyYAML and the same OpenCV
projections (what image_geometry uses), mrcal's through mrcal itself on the system Python,
COLMAP's and Kalibr's through their projection formulas written here from their sources.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess

import cv2
import numpy as np
import pytest
import yaml

from benchmarks import score
from calib.formats import FORMATS, read_calibration_any
from calib.model import Model
from scenes.camera import Camera, pixel_rays_3d
from scenes.spec import load_spec
from scenes.truth import make_ground_truth
from tests.test_formats import (_MRCAL_PROJECT, _assert_same_projection, _colmap_project, _export, _system_mrcal)

LENS_CAMERAS = {
    "rational": Camera((1280, 960), 1000.0, 1002.0, 641.3, 478.9, 0.0,
                       (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004), "rational"),
    "thin_prism": Camera((1280, 960), 1000.0, 1002.0, 641.3, 478.9, 0.0,
                         (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004, 0.0015, -0.0004, -0.0011, 0.0003),
                         "thin_prism"),
    # corners at ~72 degrees: every format's projection (x / z based) covers them
    "fisheye": Camera((1280, 960), 640.0, 641.0, 639.7, 480.2, 0.0, (-0.013, -0.0054, 0.0012, -0.0005), "fisheye"),
}

#: (format, lens) -> what the format calls it; every other pair is refused.
HOLDS = {
    ("opencv", "rational"): "8", ("opencv", "thin_prism"): "12", ("opencv", "fisheye"): "fisheye_model",
    ("ros", "rational"): "rational_polynomial", ("ros", "fisheye"): "equidistant",
    ("mrcal", "rational"): "LENSMODEL_OPENCV8", ("mrcal", "thin_prism"): "LENSMODEL_OPENCV12",
    ("colmap", "rational"): "FULL_OPENCV", ("colmap", "fisheye"): "OPENCV_FISHEYE",
    ("kalibr", "fisheye"): "equidistant",
}


@pytest.fixture(scope="module")
def truth():
    return make_ground_truth(load_spec().with_overrides(views=3))


def _result(truth, lens):
    res = score.truth_as_calibration(truth, method="zhang")
    res.camera = LENS_CAMERAS[lens]
    res.model = Model(lens=lens)
    res.rms = 0.25
    return res


def _points_cam(camera):
    w, h = camera.image_size
    u, v = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 7))
    P, ok = pixel_rays_3d(np.stack([u.ravel(), v.ravel()], axis=1), camera)
    assert ok.all() and np.all(P[:, 2] > 0)
    return P * np.linspace(0.5, 4.0, len(P))[:, None]


def _opencv_project(X, K, D, fisheye):
    if fisheye:
        uv, _ = cv2.fisheye.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.asarray(K, float),
                                          np.asarray(D, float))
    else:
        uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.asarray(K, float),
                                  np.asarray(D, float))
    return uv.reshape(-1, 2)


@pytest.mark.parametrize("lens", list(LENS_CAMERAS))
def test_opencv_yaml_reads_back_with_filestorage(tmp_path, truth, lens):
    res = _result(truth, lens)
    out = _export(tmp_path, res, "opencv")
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    K, D = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
    assert D.shape == (res.camera.lens.n_coeffs, 1)
    assert int(fs.getNode("fisheye_model").real()) == (lens == "fisheye")
    flags = int(fs.getNode("flags").real())
    fs.release()
    if lens == "fisheye":
        assert flags == cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    else:
        assert flags & cv2.CALIB_RATIONAL_MODEL and bool(flags & cv2.CALIB_THIN_PRISM_MODEL) == (lens == "thin_prism")
    X = _points_cam(res.camera)
    _assert_same_projection(_opencv_project(X, K, D, lens == "fisheye"), res.camera, X)


@pytest.mark.parametrize("lens", ["rational", "fisheye"])
def test_ros_yaml_reads_back_with_yaml(tmp_path, truth, lens):
    res = _result(truth, lens)
    info = yaml.safe_load(_export(tmp_path, res, "ros").read_text())
    assert info["distortion_model"] == HOLDS[("ros", lens)]
    D = info["distortion_coefficients"]
    assert (D["rows"], D["cols"]) == (1, res.camera.lens.n_coeffs)
    K = np.reshape(info["camera_matrix"]["data"], (3, 3))
    X = _points_cam(res.camera)
    _assert_same_projection(_opencv_project(X, K, D["data"], lens == "fisheye"), res.camera, X)


@pytest.mark.parametrize("lens", ["rational", "thin_prism"])
def test_mrcal_cameramodel_reads_back_with_mrcal(tmp_path, truth, lens):
    python = _system_mrcal()
    if python is None:
        pytest.skip("mrcal is not installed for /usr/bin/python3 (Debian's package 'mrcal'; .ci/setup installs it)")
    res = _result(truth, lens)
    out = _export(tmp_path, res, "mrcal")
    X = _points_cam(res.camera)
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON") and k != "VIRTUAL_ENV"}
    proc = subprocess.run([python, "-I", "-c", _MRCAL_PROJECT, str(out)], input=json.dumps(X.tolist()),
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["lensmodel"] == HOLDS[("mrcal", lens)]
    _assert_same_projection(np.asarray(got["uv"]), res.camera, X)


def _colmap_fisheye_project(line, X):
    """COLMAP's OpenCVFisheyeCameraModel (src/colmap/sensor/models.h), in COLMAP's pixels, from its formulas."""
    f = line.split()
    fx, fy, cx, cy, k1, k2, k3, k4 = [float(x) for x in f[4:]]
    u, v = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    r = np.sqrt(u * u + v * v)
    theta = np.arctan(r)
    t2 = theta * theta
    thetad = theta * (1 + k1 * t2 + k2 * t2 ** 2 + k3 * t2 ** 3 + k4 * t2 ** 4)
    du, dv = u * thetad / r - u, v * thetad / r - v
    return f[1], np.stack([fx * (u + du) + cx, fy * (v + dv) + cy], axis=1)


@pytest.mark.parametrize("lens", ["rational", "fisheye"])
def test_colmap_cameras_txt_reads_back_with_colmaps_model(tmp_path, truth, lens):
    res = _result(truth, lens)
    lines = [s for s in _export(tmp_path, res, "colmap").read_text().splitlines() if s and not s.startswith("#")]
    X = _points_cam(res.camera)
    if lens == "fisheye":
        model, uv = _colmap_fisheye_project(lines[0], X)
    else:
        model, _, uv = _colmap_project(lines[0], X)
    assert model == HOLDS[("colmap", lens)]
    _assert_same_projection(uv - 0.5, res.camera, X)  # COLMAP's top-left pixel centre is (0.5, 0.5)


def test_kalibr_pinhole_equi_reads_back_with_yaml(tmp_path, truth):
    """Kalibr's EquidistantDistortion (aslam_cameras) on its PinholeProjection, from its formulas."""
    res = _result(truth, "fisheye")
    cam = yaml.safe_load(_export(tmp_path, res, "kalibr").read_text())["cam0"]
    assert cam["camera_model"] == "pinhole" and cam["distortion_model"] == "equidistant"
    fu, fv, pu, pv = cam["intrinsics"]
    k1, k2, k3, k4 = cam["distortion_coeffs"]
    X = _points_cam(res.camera)
    mx, my = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    r = np.sqrt(mx * mx + my * my)
    theta = np.arctan(r)
    theta_d = theta * (1 + k1 * theta ** 2 + k2 * theta ** 4 + k3 * theta ** 6 + k4 * theta ** 8)
    s = np.where(r > 1e-8, theta_d / r, 1.0)
    _assert_same_projection(np.stack([fu * mx * s + pu, fv * my * s + pv], axis=1), res.camera, X)


@pytest.mark.parametrize("fmt, lens", sorted(HOLDS))
def test_every_lens_export_imports_back_to_the_same_camera(tmp_path, truth, fmt, lens):
    res = _result(truth, lens)
    back = read_calibration_any(_export(tmp_path, res, fmt))
    assert back.camera.model == lens and back.model["lens"] == lens
    X = _points_cam(res.camera)
    from scenes.camera import project_points

    _assert_same_projection(project_points(X, back.camera), res.camera, X)


@pytest.mark.parametrize("fmt, lens", [(f, lens) for f in sorted(FORMATS) for lens in LENS_CAMERAS
                                       if (f, lens) not in HOLDS])
def test_a_format_that_cannot_hold_the_lens_refuses_it_with_the_reason(tmp_path, truth, capsys, fmt, lens):
    from benchmarks.cli import main
    from calib.result import write_calibration

    src = tmp_path / "result.json"
    write_calibration(src, _result(truth, lens))
    out = tmp_path / "out.txt"
    assert main(["export", str(src), "--to", fmt, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"camera.model = {lens!r} cannot be written as" in err[0] and "holds only" in err[0]
    assert "result.json" in err[0]
    assert not out.exists()


def test_brown_conrady_exports_are_unchanged(truth):
    """The default lens writes what it wrote before the lens table (OpenCV: 5 x 1, fisheye_model 0; ROS plumb_bob)."""
    from calib.formats import export_text

    res = score.truth_as_calibration(truth, method="zhang")
    text = export_text(res, "opencv")
    fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    assert fs.getNode("distortion_coefficients").mat().shape == (5, 1) and fs.getNode("fisheye_model").real() == 0
    assert "distortion_model: plumb_bob" in export_text(res, "ros")
    assert dataclasses.replace(res.camera).model == "brown_conrady"
