"""A moving board (spec ``[motion]``, :mod:`scenes.motion`): spec keys, seeded draws, the rolling-shutter
truth against an independent solve, the renderer's moving rays, rendered corners and motion blur, bad input."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import scipy.linalg
import tomli_w

from benchmarks.cli import main
from scenes.camera import project
from scenes.motion import MotionError, ViewMotion, pose_at, rolling_shutter_points
from scenes.spec import SpecError, load_spec, parse_spec
from scenes.truth import GroundTruth, make_ground_truth
from tests._fake_dataset import snapshot

MOVING = {"velocity_mps": [[-0.2, 0.2], 0.1, 0.0], "angular_velocity_radps": [0.3, [-0.5, 0.5], 0.0],
          "exposure_s": 0.004, "rolling_shutter_s": 0.03}


def small_spec(motion=None, views=3, **changes):
    """640 x 480, the default lens, noise-free: the default spec scaled down, with ``[motion]``."""
    d = load_spec().with_overrides(size=(640, 480), views=views, spp=16).to_dict()
    d["sensor"]["noise"] = False
    for dotted, value in changes.items():
        section, key = dotted.split(".")
        d[section][key] = value
    if motion is not None:
        d["motion"] = motion
    return parse_spec(d)


# ------------------------------------------------------------------------------------------------- spec
def test_specs_without_motion_keep_their_resolved_spec_and_hash():
    spec = load_spec()
    assert "motion" not in spec.to_dict()
    still = dict(spec.to_dict(), motion={"exposure_s": 0.0, "rolling_shutter_s": 0.0, "velocity_mps": [0, 0, 0]})
    assert parse_spec(still).content_hash() == spec.content_hash()


def test_motion_round_trips_and_changes_the_hash(tmp_path):
    spec = small_spec(MOVING)
    p = tmp_path / "spec.toml"
    p.write_text(spec.to_toml())
    again = load_spec(p)
    assert again == spec and again.content_hash() == spec.content_hash()
    assert spec.content_hash() != small_spec().content_hash()
    assert spec.motion.velocity_mps == ((-0.2, 0.2), (0.1, 0.1), (0.0, 0.0))


def test_motion_leaves_the_poses_and_draws_each_view_its_own_velocities():
    still, moving = make_ground_truth(small_spec(views=6)), make_ground_truth(small_spec(MOVING, views=6))
    for a, b in zip(still.views, moving.views):
        np.testing.assert_array_equal(a.rvec, b.rvec)
        np.testing.assert_array_equal(a.tvec, b.tvec)
    vel = np.array([v.motion.velocity_mps for v in moving.views])
    omega = np.array([v.motion.angular_velocity_radps for v in moving.views])
    assert np.all(vel[:, 1] == 0.1) and np.all(vel[:, 2] == 0.0) and np.all(omega[:, 0] == 0.3)
    assert np.all(np.abs(vel[:, 0]) <= 0.2) and np.all(np.abs(omega[:, 1]) <= 0.5)
    assert len(set(vel[:, 0])) == 6 and len(set(omega[:, 1])) == 6  # a draw per view
    # a range on one component does not shift the others' draws
    other = make_ground_truth(small_spec(dict(MOVING, velocity_mps=[[-0.2, 0.2], 0.1, [0.0, 0.01]]), views=6))
    np.testing.assert_array_equal(vel[:, 0], [v.motion.velocity_mps[0] for v in other.views])
    assert make_ground_truth(small_spec(MOVING, views=6)).to_json() == moving.to_json()  # seeded


def test_truth_file_records_the_motion_and_reads_back(tmp_path):
    gt = make_ground_truth(small_spec(MOVING))
    obj = gt.to_json()
    assert obj["motion"] == {"exposure_s": 0.004, "rolling_shutter_s": 0.03}
    assert {"velocity_mps", "angular_velocity_radps", "times_s"} <= set(obj["views"][0])
    back = GroundTruth.from_json(obj)
    assert back.to_json() == obj
    assert "motion" not in make_ground_truth(small_spec()).to_json()


# ----------------------------------------------------------------------------------------------- truth
def independent_rolling_shutter(X_board, rvec, tvec, vel, omega, rs, camera):
    """Other code: cv2.projectPoints and scipy's expm, a scan over every row for the sign change of
    ``proj_v(pose(t(v))) - v``, then bisection to 1e-11 px."""
    w, h = camera.image_size
    K = np.array([[camera.fx, camera.skew, camera.cx], [0, camera.fy, camera.cy], [0, 0, 1.0]])
    R0 = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))[0]
    W = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])

    def image(X, v):
        """(N, 2) images of the points X (N, 3) with the pose of row v's time."""
        t = rs * v / (h - 1)
        r = cv2.Rodrigues(scipy.linalg.expm(W * t) @ R0)[0]
        uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), r, np.asarray(tvec, float) + vel * t, K, np.array(camera.dist))
        return uv.reshape(-1, 2)

    X_board = np.asarray(X_board, float)
    grid = np.arange(-60.0, h + 60.0, 1.0)
    f = np.array([image(X_board, v)[:, 1] - v for v in grid])  # (grid, N)
    out = []
    for n, X in enumerate(X_board):
        roots = np.flatnonzero(np.sign(f[:-1, n]) != np.sign(f[1:, n]))
        assert len(roots) == 1, roots  # one row sees the point
        lo, hi = grid[roots[0]], grid[roots[0] + 1]
        f_lo = f[roots[0], n]
        while hi - lo > 1e-11:
            mid = 0.5 * (lo + hi)
            f_mid = image(X, mid)[0, 1] - mid
            if np.sign(f_mid) == np.sign(f_lo):
                lo, f_lo = mid, f_mid
            else:
                hi = mid
        out.append(image(X, 0.5 * (lo + hi))[0])
    return np.array(out)


def test_rolling_shutter_truth_matches_an_independent_solve():
    spec = small_spec(dict(MOVING, rolling_shutter_s=0.033, velocity_mps=[[-0.3, 0.3], [-0.3, 0.3], 0.1]))
    gt = make_ground_truth(spec)
    h = spec.camera.image_size[1]
    for v in gt.views:
        other = independent_rolling_shutter(v.object_points, v.rvec, v.tvec, v.motion.velocity_mps,
                                            v.motion.angular_velocity_radps, 0.033, gt.camera)
        # the accuracy: 1e-6 px (the bisection stops at 1e-11 px; cv2 and ours agree to ~1e-12 px)
        assert np.max(np.abs(v.image_points - other)) < 1e-6
        # the motion matters: the still projection is pixels away, so the comparison can fail
        assert np.max(np.abs(v.image_points - project(v.object_points, v.rvec, v.tvec, gt.camera))) > 1.0
        np.testing.assert_allclose(v.times_s, 0.033 * v.image_points[:, 1] / (h - 1), rtol=0, atol=1e-12)


def test_a_global_shutter_images_the_pose_at_time_zero():
    gt = make_ground_truth(small_spec(dict(MOVING, rolling_shutter_s=0.0, exposure_s=0.02)))
    for v in gt.views:
        # exp(0) R0 is R0 to rounding
        np.testing.assert_allclose(v.image_points, project(v.object_points, v.rvec, v.tvec, gt.camera), rtol=0, atol=1e-9)
        assert np.all(v.times_s == 0.0)


def test_a_shutter_too_slow_for_the_motion_is_refused_with_the_reason():
    spec = small_spec(views=1)
    gt = make_ground_truth(spec)
    v = gt.views[0]
    # the board falls down the image faster than the shutter scans the rows (g' >= 1)
    motion = ViewMotion(np.array([0.0, 30.0, 0.0]), np.zeros(3), 0.0, 0.033)
    with pytest.raises(MotionError, match="times as fast as motion.rolling_shutter_s scans them"):
        rolling_shutter_points(v.object_points, v.rvec, v.tvec, motion, gt.camera)


def test_pose_at_is_the_stated_motion():
    rvec, tvec = np.array([0.1, -0.2, 0.3]), np.array([0.01, 0.02, 0.5])
    m = ViewMotion(np.array([0.1, 0.2, -0.3]), np.array([0.5, -1.0, 2.0]))
    R, T = pose_at(rvec, tvec, m, 0.02)
    W = np.array([[0, -2.0, -1.0], [2.0, 0, -0.5], [1.0, 0.5, 0]])
    np.testing.assert_allclose(R, scipy.linalg.expm(W * 0.02) @ cv2.Rodrigues(rvec)[0], atol=1e-14)
    np.testing.assert_allclose(T, tvec + 0.02 * m.velocity_mps, atol=1e-15)


# ---------------------------------------------------------------------------------------------- bad input
def motion_spec_file(tmp, motion, **changes):
    d = load_spec().to_dict()
    d["motion"] = motion
    for dotted, value in changes.items():
        section, key = dotted.split(".")
        d[section][key] = value
    p = tmp / "spec.toml"
    p.write_text(tomli_w.dumps(d))
    return p


BAD = {
    "shutter_longer_than_frame": ({"rolling_shutter_s": 0.05}, ["motion.rolling_shutter_s", "frame_time_s"]),
    "exposure_longer_than_frame": ({"exposure_s": 0.02, "frame_time_s": 0.01}, ["motion.exposure_s", "0.01"]),
    "negative_exposure": ({"exposure_s": -0.001}, ["motion.exposure_s"]),
    "negative_readout": ({"rolling_shutter_s": -0.001}, ["motion.rolling_shutter_s"]),
    "zero_frame_time": ({"frame_time_s": 0.0}, ["motion.frame_time_s"]),
    "not_a_vector": ({"velocity_mps": [0.1, 0.2]}, ["motion.velocity_mps"]),
    "bad_range": ({"angular_velocity_radps": [[0.2, 0.1], 0, 0]}, ["motion.angular_velocity_radps"]),
    "not_finite": ({"velocity_mps": [0, float("nan"), 0]}, ["motion.velocity_mps"]),
    "unknown_key": ({"shutter": 0.01}, ["motion.shutter"]),
    # towards the camera at 30 m/s: the board (0.3-0.6 m away) is behind it within the 30 ms
    "behind_the_camera": ({"velocity_mps": [0, 0, -30.0], "exposure_s": 0.03}, ["motion.velocity_mps", "behind"]),
    # half a turn per 10 ms about the camera's x axis: the board's back faces the camera
    "back_of_the_board": ({"angular_velocity_radps": [300.0, 0, 0], "exposure_s": 0.03},
                          ["motion.angular_velocity_radps"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_motion_is_one_line_exit_2_and_writes_nothing(case, tmp_path, monkeypatch, capsys):
    motion, needles = BAD[case]
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    spec = motion_spec_file(work, motion)
    before = snapshot(tmp_path)
    capsys.readouterr()
    code = main(["render", str(spec), "--out", str(work / "out"), "--views", "3", "--size", "320x240", "--spp", "1",
                 "--quiet"])
    cap = capsys.readouterr()
    assert code == 2, cap.err
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in cap.err, cap.err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert snapshot(tmp_path) == before


# ---------------------------------------------------------------------------------------------- renderer
def test_moving_rays_follow_the_board_pose_at_their_time(variant_llvm, rng):
    """The kernel's ray (Dr.Jit, float32) and scenes.motion.pose_at (numpy, float64) agree: a point on a
    camera ray at time t, carried to the t = 0 frame, is the board point that pose_at(t) puts on the ray."""
    mi = variant_llvm
    from renderer.sensor import rest_frame_ray, sample_time_s

    rvec, tvec = np.array([0.2, -0.1, 0.3]), np.array([-0.05, 0.03, 0.45])
    m = ViewMotion(np.array([0.3, -0.2, 0.1]), np.array([1.0, -2.0, 0.5]))
    n = 64
    o = rng.normal(0, 0.01, (n, 3))
    d = rng.normal(0, 1, (n, 3)) + [0, 0, 5]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    film_y, u = rng.uniform(0, 1, n), rng.uniform(0, 1, n)
    t = sample_time_s(mi.Float(film_y), mi.Float(u), 480.0, mi.Float(0.03), mi.Float(0.01))
    o0, d0 = rest_frame_ray([mi.Float(c) for c in o.T], [mi.Float(c) for c in d.T], t,
                            [mi.Float(c) for c in tvec], [mi.Float(c) for c in m.velocity_mps],
                            [mi.Float(c) for c in m.angular_velocity_radps])
    t_np = 0.03 * np.floor(film_y * 480) / 479 + 0.01 * (u - 0.5)  # pixel row j = floor(t H), exposed at j / (H - 1)
    np.testing.assert_allclose(np.array(t), t_np, rtol=0, atol=1e-8)
    o0, d0 = np.array([np.array(c) for c in o0]).T, np.array([np.array(c) for c in d0]).T
    R0 = cv2.Rodrigues(rvec)[0]
    R, T = pose_at(rvec, tvec, m, t_np)
    for s in (0.0, 0.4):  # two points on each ray: origin and 0.4 m along it
        X_board = np.einsum("ji,nj->ni", R0, o0 + s * d0 - tvec)  # through the t = 0 pose
        p_cam = np.einsum("nij,nj->ni", R, X_board) + T  # where pose_at(t) puts it
        # float32 kernel: ~1e-7 relative of 0.5 m
        np.testing.assert_allclose(p_cam, o + s * d, rtol=0, atol=2e-6)


def sb_corners(gray, target):
    ok, c = cv2.findChessboardCornersSB(gray, (target.cols, target.rows), flags=cv2.CALIB_CB_ACCURACY)
    return c.reshape(-1, 2) if ok else None


def render_gray(spec, view, board):
    from renderer import noise
    if view.motion is not None:
        board.set_motion(view.motion.velocity_mps, view.motion.angular_velocity_radps)
    linear = board.render_view(view.rvec, view.tvec, 7)
    return noise.simulate(linear, spec.sensor, np.random.default_rng(0))


def test_sb_corners_follow_the_rolling_shutter_truth(variant_llvm):
    """Clean renders under a rolling shutter: SB corners within 0.1 px median of the truth (the issue's
    bound; SB is off by about 0.14 px RMS on still clean renders, DESIGN.md), while the still projection
    is pixels away, so rows rendered at the wrong time would fail."""
    from renderer.scene import BoardScene

    spec = small_spec(dict(MOVING, exposure_s=0.0, rolling_shutter_s=0.03), views=3, **{"render.spp": 64})
    gt = make_ground_truth(spec)
    board = BoardScene(spec.camera, spec.target, spec.lighting, spec.render, motion=spec.motion)
    errors, shifts = [], []
    for v in gt.views:
        c = sb_corners(render_gray(spec, v, board), spec.target)
        assert c is not None, v.name
        if np.linalg.norm(c[0] - v.image_points[0]) > np.linalg.norm(c[-1] - v.image_points[0]):
            c = c[::-1]  # SB may order the corners from the other end
        errors.append(np.linalg.norm(c - v.image_points, axis=1))
        shifts.append(np.linalg.norm(v.image_points - project(v.object_points, v.rvec, v.tvec, gt.camera), axis=1))
    assert np.median(np.concatenate(errors)) < 0.1
    assert np.median(np.concatenate(shifts)) > 1.0


def edge_variances_px2(linear, corners_px, cols, rows):
    """Second central moments (px^2) of the line-spread functions of a fronto board's inner edges.

    ``axis 0``: the vertical edges through each inner-corner column, crossed by the rows half-way between
    corner rows (profile in u); ``axis 1``: the horizontal edges likewise (profile in v). The line spread is
    the absolute difference of the linear profile over +-7 px (half a 15 px square).
    """
    img = np.asarray(linear, float)[..., 0]
    grid = np.asarray(corners_px).reshape(rows, cols, 2)
    out = ([], [])
    for axis in (0, 1):
        g = grid if axis == 0 else grid.transpose(1, 0, 2)
        for j in range(g.shape[0] - 1):
            for i in range(g.shape[1]):
                edge = g[j, i, axis]  # the edge's coordinate across it
                along = int(round(0.5 * (g[j, i, 1 - axis] + g[j + 1, i, 1 - axis])))
                lo = int(round(edge)) - 7
                prof = img[along, lo:lo + 16] if axis == 0 else img[lo:lo + 16, along]
                lsf = np.abs(np.diff(prof))
                x = lo + 0.5 + np.arange(len(lsf))
                mean = np.sum(lsf * x) / lsf.sum()
                out[axis].append(np.sum(lsf * (x - mean) ** 2) / lsf.sum())
    return [np.array(o) for o in out]


def test_motion_blur_widens_edges_along_the_motion_only(variant_llvm):
    """A fronto board moving along x during a 50 ms exposure: the blur is a box of L = fx vx exposure / Z
    pixels along u, so the line-spread variance across vertical edges grows by L^2 / 12 (variances of
    convolved kernels add) and across horizontal edges stays."""
    from renderer.scene import BoardScene

    cam = {"image_size": [320, 240], "fx": 300.0, "fy": 300.0, "cx": 159.5, "cy": 119.5, "skew": 0.0,
           "dist": [0.0] * 5}
    z, vx, exposure = 0.5, 0.2, 0.05
    blur_px = cam["fx"] * vx * exposure / z  # 6 px; squares are 15 px
    d = small_spec().to_dict()
    d["camera"] = cam
    d["render"]["spp"] = 256  # 16 x 16 strata; the time sample (its own dimension) in 256 strata
    tgt = parse_spec(d).target
    cx_m, cy_m = tgt.centre_m()[:2]
    d["poses"] = {"list": [{"rvec": [0.0, 0.0, 0.0], "tvec": [-cx_m, -cy_m, z]}]}
    var = {}
    for name, motion in (("still", None), ("moving", {"velocity_mps": [vx, 0.0, 0.0], "exposure_s": exposure,
                                                     "frame_time_s": 0.1})):
        spec = parse_spec(dict(d, **({"motion": motion} if motion else {})))
        view = make_ground_truth(spec).views[0]
        board = BoardScene(spec.camera, spec.target, spec.lighting, spec.render, motion=spec.motion)
        if view.motion is not None:
            board.set_motion(view.motion.velocity_mps, view.motion.angular_velocity_radps)
        linear = board.render_view(view.rvec, view.tvec, 7)
        var[name] = edge_variances_px2(linear, view.image_points, tgt.cols, tgt.rows)
    moving_u, still_u = np.mean(var["moving"][0]), np.mean(var["still"][0])
    # Across the motion: the line spread is box_L (the blur) * box_1 (the pixel) * box_1 (the difference),
    # variance L^2/12 + 2/12. Sampled at unit spacing its second moment is exact (Poisson summation: the
    # transforms of box_L, for L a whole number of pixels, and of box_1 * box_1 vanish with the needed
    # derivatives at every nonzero integer frequency), so what is left is Monte Carlo noise: the spread
    # over the 45 edges is ~0.1 px^2, ~0.015 px^2 on their mean; 0.1 px^2 (3 % of the blur's 3 px^2) is
    # ~7 of those, while a blur 10 % too long or short is off by 0.6 px^2.
    expected = blur_px**2 / 12 + 2 / 12
    assert abs(moving_u - expected) < 0.1, (moving_u, expected)
    assert still_u <= 0.25 + 1e-6  # a sharp edge: at most the two pixels it straddles
    # Along the motion nothing changes: the horizontal edges' spread is the still render's (noise-free
    # edges along rows: every sample of a row sees the same edge at every time).
    assert abs(np.mean(var["moving"][1]) - np.mean(var["still"][1])) < 0.02


def test_a_moving_dataset_end_to_end_and_the_bound_refuses_it(variant_llvm, tmp_path, capsys):
    """`zhangbench render` writes the motion into spec.toml and ground_truth.json; the bound (a still
    board's image Jacobians) refuses the dataset instead of bounding another experiment."""
    from scenes.truth import read_ground_truth

    spec = motion_spec_file(tmp_path, MOVING)
    ds = tmp_path / "ds"
    assert main(["render", str(spec), "--out", str(ds), "--views", "2", "--size", "320x240", "--spp", "4",
                 "--quiet", "--no-exr"]) == 0
    assert load_spec(ds / "spec.toml").motion == load_spec(spec).motion
    gt = read_ground_truth(ds)
    assert all(v.motion is not None and v.motion.rolling_shutter_s == 0.03 for v in gt.views)
    capsys.readouterr()
    assert main(["bound", str(ds)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[motion]" in err[0], err


def test_a_study_sweeps_motion_keys():
    from benchmarks.study import parse_study

    s = parse_study({"name": "t", "trials": 1, "calibrators": ["zhang"], "detectors": ["oracle"],
                     "factors": {"motion.rolling_shutter_s": [0.0, 0.03]}})
    still, moving = (s.cell_spec(c) for c in s.cells())
    assert not still.motion.active and still.content_hash() == s.base_spec().content_hash()
    assert moving.motion.rolling_shutter_s == 0.03


@pytest.mark.parametrize("field,value,needle", [
    ("velocity_mps", [0.0, float("nan"), 0.0], "velocity_mps"),
    ("times_s", [0.0], "times_s"),
    ("angular_velocity_radps", [0.0, 1.0], "angular_velocity_radps.* must have 3 entries"),  # the key is named
])
def test_a_truth_file_with_bad_motion_is_refused(field, value, needle):
    from scenes.truth import GroundTruthError

    obj = make_ground_truth(small_spec(MOVING, views=1)).to_json()
    obj["views"][0][field] = value
    with pytest.raises(GroundTruthError, match=needle):
        GroundTruth.from_json(obj)
    obj = make_ground_truth(small_spec(MOVING, views=1)).to_json()
    obj["motion"]["rolling_shutter_s"] = -1.0
    with pytest.raises(GroundTruthError, match="rolling_shutter_s"):
        GroundTruth.from_json(obj)
