"""Exports (calib/formats/, ``zhangbench export``) read back by the real readers, and imports for ``score``.

Every exported file is read back by an independent reader (cv2.FileStorage;
mrcal on the system Python; PyYAML for ROS and Kalibr; a parser of COLMAP's
line below) and the projection of a grid of points through what was read is
compared with :func:`scenes.camera.project_points` of the calibration. The
tolerance, 1e-9 px, is what double precision leaves: the numbers are written
with 17 significant digits (exact round trip), so the only differences are
the rounding of each implementation's arithmetic (~1e-12 px at 1000 px focal
lengths); a wrong coefficient order, a missed half-pixel or a dropped term
shows up at 1e-3 px or more.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from benchmarks import score
from benchmarks.cli import main
from calib.formats import FORMATS, FormatError, export_text, read_calibration_any
from calib.result import write_calibration
from scenes.camera import Camera, pixel_rays, project_points
from scenes.spec import load_spec
from scenes.truth import make_ground_truth, write_ground_truth

TOL_PX = 1e-9


@pytest.fixture(scope="module")
def truth():
    return make_ground_truth(load_spec().with_overrides(views=4))


def _result(truth, **camera_changes):
    res = score.truth_as_calibration(truth, method="zhang")
    res.camera = dataclasses.replace(truth.camera, **camera_changes)
    res.rms = 0.123456789012345
    res.per_view_rms = np.linspace(0.1, 0.2, len(res.view_names))
    return res


def _points_cam(camera: Camera) -> np.ndarray:
    """(N, 3) points in the camera frame, metres: a 9 x 7 grid of pixels over the whole image, at 0.5 to 4 m."""
    w, h = camera.image_size
    u, v = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 7))
    xy_n, ok = pixel_rays(np.stack([u.ravel(), v.ravel()], axis=1), camera)
    assert ok.all()
    depth = np.linspace(0.5, 4.0, len(xy_n))
    return np.column_stack([xy_n, np.ones(len(xy_n))]) * depth[:, None]


def _export(tmp_path, res, fmt, *extra):
    src = tmp_path / "result.json"
    write_calibration(src, res)
    out = tmp_path / f"{fmt}{FORMATS[fmt].SUFFIX}"
    assert main(["export", str(src), "--to", fmt, "-o", str(out), *extra]) == 0
    return out


def _cv2_project(X, K, D):
    uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.asarray(K, float), np.asarray(D, float))
    return uv.reshape(-1, 2)


def _assert_same_projection(uv, camera, X):
    err = np.max(np.abs(uv - project_points(X, camera)))
    assert err < TOL_PX, f"projection differs by {err} px"


# --------------------------------------------------------------------------
# Each format, read by its real reader
# --------------------------------------------------------------------------


def test_opencv_export_reads_back_with_cv2_filestorage(tmp_path, truth):
    res = _result(truth)
    out = _export(tmp_path, res, "opencv")
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    K, D = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
    assert D.shape == (5, 1)
    assert (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real())) == truth.camera.image_size
    assert fs.getNode("avg_reprojection_error").real() == res.rms
    assert int(fs.getNode("nframes").real()) == len(res.view_names)
    ext = fs.getNode("extrinsic_parameters").mat()
    np.testing.assert_array_equal(ext[:, :3], np.asarray(res.rvecs))
    np.testing.assert_array_equal(ext[:, 3:], np.asarray(res.tvecs))
    np.testing.assert_array_equal(fs.getNode("per_view_reprojection_errors").mat().ravel(), res.per_view_rms)
    assert int(fs.getNode("flags").real()) == 0  # the default model: OpenCV's default flags
    fs.release()
    X = _points_cam(res.camera)
    _assert_same_projection(_cv2_project(X, K, D), res.camera, X)


def test_opencv_flags_follow_the_model(tmp_path, truth):
    res = _result(truth, dist=(-0.25, 0.08, 0.0, 0.0, 0.0))
    res.model = {**res.model, "radial": 2, "tangential": False, "fix_aspect": True}
    text = export_text(res, "opencv")
    fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    want = cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_ASPECT_RATIO
    assert int(fs.getNode("flags").real()) == want
    assert "CALIB_FIX_K3" in text  # the sample's comment naming the flags


def test_ros_export_reads_back_with_yaml(tmp_path, truth):
    res = _result(truth)
    out = _export(tmp_path, res, "ros", "--camera-name", "left_cam")
    info = yaml.safe_load(out.read_text())
    assert set(info) == {"image_width", "image_height", "camera_name", "camera_matrix", "distortion_model",
                         "distortion_coefficients", "rectification_matrix", "projection_matrix"}
    assert (info["image_width"], info["image_height"]) == truth.camera.image_size
    assert info["camera_name"] == "left_cam" and info["distortion_model"] == "plumb_bob"
    for key, (rows, cols) in {"camera_matrix": (3, 3), "distortion_coefficients": (1, 5),
                              "rectification_matrix": (3, 3), "projection_matrix": (3, 4)}.items():
        m = info[key]
        assert (m["rows"], m["cols"]) == (rows, cols) and len(m["data"]) == rows * cols
        assert all(isinstance(x, float) for x in m["data"]), f"{key}: a YAML reader must see floats"
    K = np.reshape(info["camera_matrix"]["data"], (3, 3))
    P = np.reshape(info["projection_matrix"]["data"], (3, 4))
    np.testing.assert_array_equal(P[:, :3], K)
    np.testing.assert_array_equal(P[:, 3], 0.0)
    np.testing.assert_array_equal(np.reshape(info["rectification_matrix"]["data"], (3, 3)), np.eye(3))
    X = _points_cam(res.camera)
    _assert_same_projection(_cv2_project(X, K, info["distortion_coefficients"]["data"]), res.camera, X)


def _system_mrcal() -> str | None:
    python = "/usr/bin/python3"
    if not os.path.exists(python):
        return None
    ok = subprocess.run([python, "-I", "-c", "import mrcal"], capture_output=True).returncode == 0
    return python if ok else None


_MRCAL_PROJECT = r"""
import json, sys
import numpy as np
import mrcal
model = mrcal.cameramodel(sys.argv[1])
X = np.array(json.loads(sys.stdin.read()), float)
lensmodel, intrinsics = model.intrinsics()
print(json.dumps({"lensmodel": lensmodel, "imagersize": model.imagersize().tolist(),
                  "extrinsics": model.extrinsics_rt_fromref().tolist(),
                  "uv": mrcal.project(X, lensmodel, intrinsics).tolist()}))
"""


@pytest.mark.parametrize("k3", [-0.01, 0.0], ids=["OPENCV5", "OPENCV4"])
def test_mrcal_export_reads_back_with_mrcal(tmp_path, truth, k3):
    python = _system_mrcal()
    if python is None:
        pytest.skip("mrcal is not installed for /usr/bin/python3 (Debian's package 'mrcal'; .ci/setup installs it)")
    d = truth.camera.dist
    res = _result(truth, dist=(d[0], d[1], d[2], d[3], k3))
    out = _export(tmp_path, res, "mrcal")
    X = _points_cam(res.camera)
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON") and k != "VIRTUAL_ENV"}
    proc = subprocess.run([python, "-I", "-c", _MRCAL_PROJECT, str(out)], input=json.dumps(X.tolist()),
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["lensmodel"] == ("LENSMODEL_OPENCV5" if k3 else "LENSMODEL_OPENCV4")
    assert tuple(got["imagersize"]) == truth.camera.image_size
    assert np.all(np.asarray(got["extrinsics"]) == 0)
    _assert_same_projection(np.asarray(got["uv"]), res.camera, X)


def _colmap_project(line: str, X: np.ndarray) -> tuple[str, tuple[int, int], np.ndarray]:
    """COLMAP's OPENCV / FULL_OPENCV projection (src/colmap/sensor/models.h), in COLMAP's pixels.

    Written here from COLMAP's formulas, independently of calib.formats.colmap.
    """
    f = line.split()
    model, w, h, p = f[1], int(f[2]), int(f[3]), [float(x) for x in f[4:]]
    fx, fy, cx, cy, k1, k2, p1, p2 = p[:8]
    k3, k4, k5, k6 = p[8:12] if model == "FULL_OPENCV" else (0.0, 0.0, 0.0, 0.0)
    u, v = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    u2, uv, v2 = u * u, u * v, v * v
    r2 = u2 + v2
    if model == "OPENCV":
        radial = k1 * r2 + k2 * r2 * r2
        du = u * radial + 2 * p1 * uv + p2 * (r2 + 2 * u2)
        dv = v * radial + 2 * p2 * uv + p1 * (r2 + 2 * v2)
    else:
        r4, r6 = r2 * r2, r2 * r2 * r2
        radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
        du = u * radial + 2 * p1 * uv + p2 * (r2 + 2 * u2) - u
        dv = v * radial + 2 * p2 * uv + p1 * (r2 + 2 * v2) - v
    return model, (w, h), np.stack([fx * (u + du) + cx, fy * (v + dv) + cy], axis=1)


@pytest.mark.parametrize("k3", [-0.01, 0.0], ids=["FULL_OPENCV", "OPENCV"])
def test_colmap_export_reads_back_with_colmaps_model(tmp_path, truth, k3):
    d = truth.camera.dist
    res = _result(truth, dist=(d[0], d[1], d[2], d[3], k3))
    out = _export(tmp_path, res, "colmap")
    lines = [s for s in out.read_text().splitlines() if s and not s.startswith("#")]
    assert len(lines) == 1
    X = _points_cam(res.camera)
    model, size, uv_colmap = _colmap_project(lines[0], X)
    assert model == ("FULL_OPENCV" if k3 else "OPENCV") and size == truth.camera.image_size
    # COLMAP: the centre of the top-left pixel is (0.5, 0.5); ours (0, 0).
    _assert_same_projection(uv_colmap - 0.5, res.camera, X)


def _kalibr_radtan_project(cam: dict, X: np.ndarray) -> np.ndarray:
    """Kalibr's PinholeProjection<RadialTangentialDistortion> (aslam_cameras), from its formulas."""
    fu, fv, pu, pv = cam["intrinsics"]
    k1, k2, r1, r2 = cam["distortion_coeffs"]
    mx, my = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    mx2, my2, mxy = mx * mx, my * my, mx * my
    rho2 = mx2 + my2
    rad = k1 * rho2 + k2 * rho2 * rho2
    mx_d = mx + mx * rad + 2.0 * r1 * mxy + r2 * (rho2 + 2.0 * mx2)
    my_d = my + my * rad + 2.0 * r2 * mxy + r1 * (rho2 + 2.0 * my2)
    return np.stack([fu * mx_d + pu, fv * my_d + pv], axis=1)


def test_kalibr_export_reads_back_with_yaml(tmp_path, truth):
    d = truth.camera.dist
    res = _result(truth, dist=(d[0], d[1], d[2], d[3], 0.0))
    out = _export(tmp_path, res, "kalibr")
    chain = yaml.safe_load(out.read_text())
    cam = chain["cam0"]
    assert cam["camera_model"] == "pinhole" and cam["distortion_model"] == "radtan"
    assert len(cam["intrinsics"]) == 4 and len(cam["distortion_coeffs"]) == 4
    assert tuple(cam["resolution"]) == truth.camera.image_size
    X = _points_cam(res.camera)
    _assert_same_projection(_kalibr_radtan_project(cam, X), res.camera, X)


def test_kalibr_refuses_k3(tmp_path, truth, capsys):
    src = tmp_path / "result.json"
    write_calibration(src, _result(truth))  # the default lens has k3 = -0.01
    assert main(["export", str(src), "--to", "kalibr", "-o", str(tmp_path / "k.yaml")]) == 2
    err = capsys.readouterr().err
    assert "result.json: k3 = -0.01" in err and "--radial 2" in err
    assert not (tmp_path / "k.yaml").exists()


# --------------------------------------------------------------------------
# Skew
# --------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_skew_is_refused_unless_dropped(tmp_path, truth, capsys, fmt):
    d = truth.camera.dist
    res = _result(truth, skew=0.75, dist=(d[0], d[1], d[2], d[3], 0.0))
    src = tmp_path / "skewed.json"
    write_calibration(src, res)
    out = tmp_path / "out.txt"
    assert main(["export", str(src), "--to", fmt, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "skewed.json: camera.skew = 0.75 px is not zero" in err and "--drop-skew" in err
    assert not out.exists()
    assert main(["export", str(src), "--to", fmt, "-o", str(out), "--drop-skew"]) == 0
    back = read_calibration_any(out)
    skew_free = dataclasses.replace(res.camera, skew=0.0)
    X = _points_cam(skew_free)
    _assert_same_projection(project_points(X, back.camera), skew_free, X)


# --------------------------------------------------------------------------
# Imports: every format back to a calibration, and ``score`` on it
# --------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_every_export_imports_back_to_the_same_camera(tmp_path, truth, fmt):
    d = truth.camera.dist
    res = _result(truth, dist=(d[0], d[1], d[2], d[3], 0.0 if fmt == "kalibr" else d[4]))
    out = _export(tmp_path, res, fmt)
    back = read_calibration_any(out)
    assert back.camera.image_size == res.camera.image_size
    X = _points_cam(res.camera)
    _assert_same_projection(project_points(X, back.camera), res.camera, X)
    if fmt == "opencv":  # the only format with poses and RMS: they come back too, views named
        assert back.camera == res.camera and back.rms == res.rms and back.view_names == res.view_names
        np.testing.assert_array_equal(np.asarray(back.tvecs), np.asarray(res.tvecs))


# What OpenCV's calibration sample writes (samples/cpp/calibration.cpp, saveCameraParams), old header style.
_SAMPLE = """%YAML:1.0
---
calibration_time: "Mon 14 Dec 2026 10:00:00 UTC"
nframes: 2
image_width: {w}
image_height: {h}
board_width: 9
board_height: 6
square_size: 2.5000000000000001e-02
flags: 0
fisheye_model: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ {fx}, 0., {cx}, 0., {fy}, {cy}, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ {k1}, {k2}, {p1}, {p2}, {k3} ]
avg_reprojection_error: 2.5e-01
per_view_reprojection_errors: !!opencv-matrix
   rows: 2
   cols: 1
   dt: f
   data: [ 2.4e-01, 2.6e-01 ]
# a set of 6-tuples (rotation vector + translation vector) for each view
extrinsic_parameters: !!opencv-matrix
   rows: 2
   cols: 6
   dt: d
   data: [ {r0}, {r1} ]
"""


def test_score_reads_an_opencv_sample_file(tmp_path, truth, capsys):
    cam = truth.camera
    k1, k2, p1, p2, k3 = cam.dist
    poses = [", ".join(repr(float(x)) for x in (*v.rvec, *v.tvec)) for v in truth.views[:2]]
    text = _SAMPLE.format(w=cam.image_size[0], h=cam.image_size[1], fx=cam.fx + 1.5, fy=cam.fy, cx=cam.cx, cy=cam.cy,
                          k1=k1, k2=k2, p1=p1, p2=p2, k3=k3, r0=poses[0], r1=poses[1])
    path = tmp_path / "out_camera_data.yml"
    path.write_text(text)
    ds = tmp_path / "ds"
    write_ground_truth(ds / "ground_truth.json", truth)
    out_json = tmp_path / "scores.json"
    assert main(["score", str(ds), str(path), "--json", str(out_json)]) == 0
    assert "out_camera_data" in capsys.readouterr().out
    s = json.loads(out_json.read_text())["scores"]["out_camera_data"]
    assert s["fx_err"] == pytest.approx(1.5, abs=1e-9) and s["cx_err"] == 0.0 and s["k1_err"] == 0.0
    assert s["rms_reported_px"] == 0.25
    # The sample's extrinsics have no view names: the imported views are "0", "1" and match nothing.
    assert s["views_matched"] == 0


def test_score_reads_every_exported_format(tmp_path, truth, capsys):
    d = truth.camera.dist
    res = _result(truth, dist=(d[0], d[1], d[2], d[3], 0.0))
    ds = tmp_path / "ds"
    write_ground_truth(ds / "ground_truth.json", dataclasses.replace(truth, camera=res.camera))
    files = []
    for fmt in sorted(FORMATS):
        sub = tmp_path / fmt
        sub.mkdir()
        files.append(str(_export(sub, res, fmt)))
    out_json = tmp_path / "scores.json"
    assert main(["score", str(ds), *files, "--json", str(out_json)]) == 0
    scores = json.loads(out_json.read_text())["scores"]
    assert len(scores) == len(FORMATS)
    for name, s in scores.items():
        assert s["proj_rms_px"] < TOL_PX, name  # the same camera, whatever the file


# --------------------------------------------------------------------------
# Output handling and bad input
# --------------------------------------------------------------------------


def test_export_to_stdout_by_default_and_with_dash(tmp_path, truth, capsys):
    src = tmp_path / "result.json"
    write_calibration(src, _result(truth))
    assert main(["export", str(src), "--to", "colmap"]) == 0
    first = capsys.readouterr().out
    assert main(["export", str(src), "--to", "colmap", "-o", "-"]) == 0
    assert capsys.readouterr().out == first and " FULL_OPENCV 1280 960 " in first


def test_export_refuses_a_fifo_before_reading_the_result(tmp_path, truth):
    """Issue 21 item 4: a FIFO without a reader blocked export forever; it is refused like every writer's.

    Run as a subprocess with a time limit, so a regression fails instead of hanging the suite.
    """
    src = tmp_path / "result.json"
    write_calibration(src, _result(truth))
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    proc = subprocess.run([sys.executable, "-m", "benchmarks.cli", "export", str(src), "--to", "mrcal", "-o", str(fifo)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert proc.returncode == 2, proc.stderr
    assert "pipe is not a regular file" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert fifo.is_fifo()


def test_bad_imports_name_the_file(tmp_path, capsys):
    bad = tmp_path / "weird.yaml"
    bad.write_text("just: [a, list]\n")
    with pytest.raises(FormatError, match="weird.yaml: not a calibration zhangbench reads"):
        read_calibration_any(bad)
    ros = tmp_path / "fov.yaml"
    ros.write_text("image_width: 4\nimage_height: 4\ncamera_matrix: {rows: 3, cols: 3, data: [1,0,1,0,1,1,0,0,1]}\n"
                   "distortion_model: fov\n")
    with pytest.raises(FormatError, match="fov.yaml: distortion_model 'fov' is not supported"):
        read_calibration_any(ros)
    col = tmp_path / "cameras.txt"
    col.write_text("1 OPENCV 640 480 500 500 320 240 0.1\n")
    with pytest.raises(FormatError, match="cameras.txt: COLMAP model OPENCV has 8 parameters, got 5"):
        read_calibration_any(col)
    rational = tmp_path / "rational.yaml"  # OpenCV's 8-coefficient rational model, written by cv2 itself
    fs = cv2.FileStorage(str(rational), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[-0.2], [0.05], [0], [0], [0.01], [0.5], [0], [0]]))
    fs.release()
    assert read_calibration_any(rational).camera.model == "rational"  # the 8 terms are the rational lens
    tilted = tmp_path / "tilted.yaml"  # OpenCV's 14-coefficient tilted model: not one of ours
    fs = cv2.FileStorage(str(tilted), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[-0.2], [0.05], [0], [0], [0.01]] + [[0.0]] * 7 + [[0.01], [0]]))
    fs.release()
    with pytest.raises(FormatError, match=r"tilted.yaml: OpenCV distortion has non-zero terms beyond"):
        read_calibration_any(tilted)
    broken = tmp_path / "broken.yaml"
    broken.write_text(rational.read_text().replace("rows: 8", "rows: 9"))
    with pytest.raises(FormatError, match="broken.yaml: field 'distortion_coefficients' is not a valid OpenCV matrix"):
        read_calibration_any(broken)


@pytest.mark.parametrize("x", [1e-05, -2.5e-300, 1e16, 0.0, -0.0, 123.456, 5e-324, 1.7976931348623157e308])
def test_yaml_numbers_are_floats_to_every_reader(x):
    # PyYAML (YAML 1.1) reads "1e-05" as a string; the writer's spelling must be a float, bit for bit.
    from calib.formats.common import yaml_float

    back = yaml.safe_load(f"v: {yaml_float(x)}")["v"]
    assert isinstance(back, float) and back == x and np.signbit(back) == np.signbit(x)
