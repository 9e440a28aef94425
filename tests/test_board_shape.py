"""The board as built (``[target] warp``, ``scale``): truth against independent code, the render, bad input."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from benchmarks.cli import main
from scenes.board_shape import BoardShape, grid_centre_m
from scenes.spec import load_spec, parse_spec
from scenes.truth import make_ground_truth, read_ground_truth

SYSTEM_PYTHON = "/usr/bin/python3"


def spec_dict(**target):
    d = load_spec().to_dict()
    d["target"].update(target)
    return d


def _mrcal_board(cols: int, rows: int, square_m: float, warp_m) -> np.ndarray | None:
    """mrcal's own warped board (``mrcal.ref_calibration_object``), (rows * cols, 3), or None without mrcal."""
    if shutil.which(SYSTEM_PYTHON) is None:
        return None
    code = ("import json, sys, numpy as np, mrcal\n"
            f"p = mrcal.ref_calibration_object({cols}, {rows}, {square_m!r}, calobject_warp=np.array({list(warp_m)!r}))\n"
            "print(json.dumps(p.reshape(-1, 3).tolist()))\n")
    run = subprocess.run([SYSTEM_PYTHON, "-c", code], capture_output=True, text=True)
    if run.returncode != 0:
        return None
    return np.array(json.loads(run.stdout))


def _cv2_project(points_m, view, camera):
    """cv2.projectPoints (other code than scenes.camera.project; the default camera has no skew)."""
    import cv2

    uv, _ = cv2.projectPoints(np.asarray(points_m, float), view.rvec, view.tvec, camera.K, np.asarray(camera.dist, float))
    return uv.reshape(-1, 2)


def test_mrcal_warp_truth_is_mrcals_board_projected_by_opencv():
    warp = (0.001, 0.0005)
    spec = parse_spec(spec_dict(warp={"model": "mrcal", "x_m": warp[0], "y_m": warp[1]}))
    tgt = spec.target
    ref = _mrcal_board(tgt.cols, tgt.rows, tgt.square_m, warp)
    if ref is None:
        pytest.skip("mrcal is not importable by the system Python (/usr/bin/python3): Debian's mrcal package is needed")
    gt = make_ground_truth(spec)
    for view in gt.views:
        # mrcal's board frame is ours (origin at corner 0, x along a row, z = +warp): the same points
        np.testing.assert_allclose(view.board_points_m, ref, atol=1e-15)
        np.testing.assert_array_equal(view.object_points, tgt.object_points())  # the design stays
        np.testing.assert_allclose(view.image_points, _cv2_project(ref, view, spec.camera), atol=1e-6)
    # the bow is visible: the design's projection is off by about a pixel at the centre
    flat = _cv2_project(tgt.object_points(), gt.views[0], spec.camera)
    assert np.max(np.linalg.norm(flat - gt.views[0].image_points, axis=1)) > 0.2


def test_scale_and_grid_warp_truth_against_direct_formulas():
    """scale: c + s (p - c); a grid of heights on a plane: that plane, exactly (Catmull-Rom reproduces planes)."""
    base = load_spec()
    tgt = base.target
    x0, y0, x1, y1 = tgt.outline_m()
    nx, ny = 5, 4
    X, Y = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny))
    a, b, c = 0.002, 0.01, -0.02  # a tilted plane (a few degrees), metres
    heights = (a + b * X + c * Y).tolist()
    spec = parse_spec(spec_dict(scale=[1.01, 0.995], warp={"model": "grid", "heights_m": heights}))
    gt = make_ground_truth(spec)
    obj = tgt.object_points()
    centre = 0.5 * (obj[:, :2].min(0) + obj[:, :2].max(0))
    expected = np.column_stack([centre + [1.01, 0.995] * (obj[:, :2] - centre), a + b * obj[:, 0] + c * obj[:, 1]])
    for view in gt.views:
        np.testing.assert_allclose(view.board_points_m, expected, atol=1e-15)
        np.testing.assert_allclose(view.image_points, _cv2_project(expected, view, spec.camera), atol=1e-6)
    # the interpolant passes through its nodes, whatever they are
    rng = np.random.default_rng(3)
    H = rng.normal(0, 1e-3, (4, 6))
    shape = BoardShape("grid", heights_m=tuple(map(tuple, H)))
    Xn, Yn = np.meshgrid(np.linspace(x0, x1, 6), np.linspace(y0, y1, 4))
    np.testing.assert_allclose(shape.height_m(tgt, np.column_stack([Xn.ravel(), Yn.ravel()])), H.ravel(), atol=1e-15)


def test_keys_off_by_default_leave_the_spec_and_truth_unchanged():
    plain = load_spec()
    same = parse_spec(spec_dict(scale=[1.0, 1.0]))
    assert same.content_hash() == plain.content_hash()
    assert "warp" not in plain.to_dict()["target"] and "scale" not in plain.to_dict()["target"]
    assert "board_points_m" not in make_ground_truth(plain).to_json()["views"][0]
    warped = parse_spec(spec_dict(warp={"model": "mrcal", "x_m": 0.001, "y_m": 0.0}))
    assert warped.content_hash() != plain.content_hash()
    assert parse_spec(warped.to_dict()).content_hash() == warped.content_hash()  # round trip


def test_mesh_error_is_negligible_against_the_truth_tolerance():
    """The mesh's distance from the exact surface, as pixels at the nearest pose, against 1e-3 px.

    The acceptance tolerance on corners is 0.1 px; a metre at depth Z moves at most
    fx / Z px. For the default camera (fx 1000 px) and its nearest board (0.3 m),
    1e-3 px is 0.3 micrometres.
    """
    from renderer.board_mesh import mesh_arrays, mesh_error_m

    spec = load_spec()
    for warp in ({"model": "mrcal", "x_m": 0.001, "y_m": 0.0005},
                 {"model": "grid", "heights_m": [[0.0, 0.001, 0.0], [0.0005, 0.002, 0.0], [0.0, 0.0, -0.001]]}):
        shape = parse_spec(spec_dict(warp=warp)).board_shape
        err_m = mesh_error_m(spec.target, shape)
        err_px = err_m * spec.camera.fx / spec.poses.ranges.distance_m[0]
        assert 0 < err_px < 1e-3, (warp["model"], err_m, err_px)
        vertices, _, _ = mesh_arrays(spec.target, shape)
        built = shape.built_points_m(spec.target, spec.target.object_points())
        # every corner is a vertex: the truth's points are on the mesh exactly
        d = np.min(np.linalg.norm(vertices[None] - built[:, None], axis=-1), axis=1)
        assert np.max(d) < 1e-12


def test_sb_corners_follow_the_warped_render(variant_llvm, tmp_path):
    """SB corners on clean 640 x 480 renders of a 2 mm bowed board are within 0.1 px (median) of the truth.

    The flat board's projection is off by several tenths of a pixel there, so the test
    tells a render that follows the warp from one that does not (SB's own error on
    flat clean renders is about 0.05 px median, ../shared/DESIGN.md).
    """
    d = spec_dict(warp={"model": "mrcal", "x_m": 0.002, "y_m": 0.001}, scale=[1.004, 0.997])
    d["sensor"]["noise"] = False
    d["poses"]["views"] = 4
    spec = tmp_path / "warp.toml"
    spec.write_text(tomli_w.dumps(d))
    out = tmp_path / "ds"
    assert main(["render", "--quiet", str(spec), "--out", str(out), "--size", "640x480", "--spp", "16", "--no-exr"]) == 0
    assert main(["detect", str(out), "--detector", "sb", "-o", str(tmp_path / "obs.json")]) == 0
    gt = read_ground_truth(out)
    obs = json.loads((tmp_path / "obs.json").read_text())
    err, flat_err = [], []
    for v in obs["views"]:
        t = gt.view(v["name"])
        uv = np.array(v["image_points"])
        err.append(np.linalg.norm(uv - t.image_points, axis=1))
        flat = _cv2_project(t.object_points, t, gt.camera)
        flat_err.append(np.linalg.norm(flat - t.image_points, axis=1))
    assert len(err) == 4
    assert np.median(np.concatenate(err)) < 0.1
    assert np.median(np.concatenate(flat_err)) > 0.3


@pytest.mark.parametrize(
    "target, message",
    [
        ({"warp": {"model": "mrcal", "x_m": 0.5, "y_m": 0.0}}, "target.warp folds the board"),
        ({"warp": {"model": "grid", "heights_m": [[-1.0, -1.0], [-1.0, -1.0]]}}, "target.warp puts the board behind the camera"),
        # a 27-degree slope seen at 69 degrees: the camera sees that part from behind
        ({"warp": {"model": "grid", "heights_m": [[0.0, -0.15], [0.0, -0.15]]},
          "poses": {"list": [{"rvec": [0.0, 1.2, 0.0], "tvec": [-0.1, -0.06, 0.5]}]}}, "target.warp folds the board in view"),
        ({"scale": [0.0, 1.0]}, "target.scale must be positive"),
        ({"scale": [1.0, -1.0]}, "target.scale must be positive"),
        ({"scale": [1.0]}, "target.scale must be [sx, sy]"),
        ({"warp": {"model": "grid", "heights_m": [[0.0, 0.0], [0.0]]}}, "target.warp.heights_m rows must have equal lengths"),
        ({"warp": {"model": "grid", "heights_m": [[0.0, 0.0]]}}, "target.warp.heights_m must be a list of at least 2 rows"),
        ({"warp": {"model": "grid", "heights_m": [[0.0, "a"], [0.0, 0.0]]}}, "target.warp.heights_m[0] must hold finite"),
        ({"warp": {"model": "bent"}}, "target.warp.model must be one of"),
        ({"warp": {"model": "mrcal", "x_m": 0.001, "z_m": 1}}, "unknown key 'target.warp.z_m'"),
    ],
)
def test_bad_board_shape_one_line_exit_2_nothing_written(tmp_path, capsys, target, message):
    spec = tmp_path / "bad.toml"
    target = dict(target)
    poses = target.pop("poses", None)
    d = spec_dict(**target)
    if poses is not None:
        d["poses"] = poses
    spec.write_text(tomli_w.dumps(d))
    out = tmp_path / "out" / "ds"
    code = main(["render", "--quiet", str(spec), "--out", str(out), "--size", "320x240"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and message in err[0], err
    assert not out.exists() and not (tmp_path / "out").exists()


def test_bound_refuses_a_built_board(variant_llvm, tmp_path, capsys):
    """The Cramér–Rao bound's Jacobians model the board as designed: a built one is refused, naming the keys."""
    d = spec_dict(warp={"model": "mrcal", "x_m": 0.001, "y_m": 0.0})
    d["poses"]["views"] = 2
    spec = tmp_path / "w.toml"
    spec.write_text(tomli_w.dumps(d))
    out = tmp_path / "ds"
    assert main(["render", "--quiet", str(spec), "--out", str(out), "--size", "160x120", "--spp", "1", "--no-exr"]) == 0
    capsys.readouterr()
    assert main(["bound", str(out), "-o", str(tmp_path / "b.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "target.warp" in err[0] and "as designed" in err[0], err
    assert not (tmp_path / "b.json").exists()
