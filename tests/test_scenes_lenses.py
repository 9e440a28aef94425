"""The lens-model table (scenes/lenses.py): every model against OpenCV, its inverse, its Jacobians, its field of view."""

import math

import cv2
import numpy as np
import pytest

from scenes import lenses
from scenes.camera import Camera, CameraError, pixel_rays, pixel_rays_3d, project, project_points

#: Realistic coefficients per model (a wide lens for the rational / thin-prism ones, a fisheye).
COEFFS = {
    "brown_conrady": (-0.25, 0.08, 0.0012, -0.0009, -0.01),
    "rational": (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004),
    "thin_prism": (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004, 0.0015, -0.0004, -0.0011, 0.0003),
    "fisheye": (0.05, -0.012, 0.004, -0.0008),
}


@pytest.fixture
def rng():
    return np.random.default_rng(2718)


def random_camera(rng, model, skew=0.0):
    base = np.array(COEFFS[model])
    dist = base * rng.uniform(0.6, 1.4, base.size)
    f = rng.uniform(500, 1100)
    return Camera((1280, 960), f, f * rng.uniform(0.97, 1.03), rng.uniform(600, 680), rng.uniform(440, 520), skew,
                  tuple(dist), model)


def camera_points(rng, n, half_fov_rad):
    """(n, 3) points in the camera frame within ``half_fov_rad`` of the optical axis, metres."""
    theta = rng.uniform(0, half_fov_rad, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    depth = rng.uniform(0.3, 2.0, n)
    return np.c_[np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)] * depth[:, None]


def random_view(rng, n=60, half_fov_rad=0.7):
    """Points in front of the camera within ``half_fov_rad`` of the axis, and a random pose that puts them there."""
    P_cam = camera_points(rng, n, half_fov_rad)
    rvec = rng.normal(size=3) * 0.5
    tvec = rng.normal(size=3) * 0.1
    R = cv2.Rodrigues(rvec)[0]
    X_world = (P_cam - tvec) @ R  # X_c = R X_w + t
    return X_world, rvec, tvec


def opencv_project(X_world, rvec, tvec, cam):
    if cam.model == "fisheye":
        alpha = cam.skew / cam.fx  # cv2.fisheye: u = fx (x_d + alpha y_d) + cx
        ref, _ = cv2.fisheye.projectPoints(X_world.reshape(-1, 1, 3), rvec, tvec, cam.K, cam.dist_array, alpha=alpha)
    else:
        ref, _ = cv2.projectPoints(X_world, rvec, tvec, cam.K, cam.dist_array)
    return ref.reshape(-1, 2)


@pytest.mark.parametrize("model", list(lenses.LENSES))
def test_truth_matches_opencv_to_a_micro_pixel(rng, model):
    for _ in range(15):
        # OpenCV's projectPoints ignores K[0, 1]; cv2.fisheye takes skew as alpha, so it is tested with skew.
        skew = rng.uniform(-3, 3) if model == "fisheye" else 0.0
        cam = random_camera(rng, model, skew)
        half = 1.35 if model == "fisheye" else 0.75  # radians: a fisheye to 77 degrees, a wide lens to 43
        X, rvec, tvec = random_view(rng, half_fov_rad=half)
        # 1e-6 px: both are double-precision evaluations of the same formula (round-off ~1e-10 px).
        np.testing.assert_allclose(project(X, rvec, tvec, cam), opencv_project(X, rvec, tvec, cam), atol=1e-6, rtol=0)


@pytest.mark.parametrize("model", list(lenses.LENSES))
def test_unproject_round_trip(rng, model):
    cam = random_camera(rng, model, skew=1.5)
    lens = cam.lens
    half = min(lens.half_fov_rad(cam.dist), 1.5 if model == "fisheye" else 0.8) * 0.95
    P = camera_points(rng, 400, half)
    uv = project_points(P, cam)
    rays, ok = pixel_rays_3d(uv, cam)
    assert ok.all()
    # 1e-9: the inverse is converged to 1e-12 in normalised units (Newton), so the ray agrees to round-off.
    np.testing.assert_allclose(rays, P / np.linalg.norm(P, axis=1, keepdims=True), atol=1e-9)
    front = P[:, 2] > 0.05
    xy, ok2 = pixel_rays(uv[front], cam)
    assert ok2.all()
    np.testing.assert_allclose(xy, P[front, :2] / P[front, 2:], atol=1e-9)


def test_fisheye_truth_exact_beyond_90_degrees():
    """Kannala-Brandt is a function of the ray's angle: at 100 degrees it projects and unprojects exactly."""
    cam = Camera((1280, 1024), 420.0, 420.0, 639.5, 511.5, 0.0, (0.0, 0.0, 0.0, 0.0), "fisheye")
    theta = np.deg2rad([0.0, 45.0, 90.0, 100.0])
    P = np.c_[np.sin(theta), np.zeros(4), np.cos(theta)]
    uv = project_points(P, cam)
    # equidistant (k = 0): the radius in pixels is f theta, exactly.
    np.testing.assert_allclose(uv[:, 0] - cam.cx, cam.fx * theta, atol=1e-9)
    rays, ok = pixel_rays_3d(uv, cam)
    assert ok.all()
    np.testing.assert_allclose(rays, P, atol=1e-12)
    # and a normalised (x/z) ray exists only in front
    _, ok_n = pixel_rays(uv, cam)
    assert ok_n.tolist() == [True, True, False, False]


@pytest.mark.parametrize("model", list(lenses.LENSES))
def test_analytic_jacobians_match_finite_differences(rng, model):
    lens = lenses.get(model)
    c = np.array(COEFFS[model])
    xy = rng.uniform(-0.6, 0.6, (50, 2))
    _, J, Jc = lens.distort(xy, c, jacobian=True)
    h = 1e-6
    for i in range(2):
        d = np.zeros(2)
        d[i] = h
        fd = (lens.distort(xy + d, c) - lens.distort(xy - d, c)) / (2 * h)
        # central differences: error ~ h^2 f''' ~ 1e-12; 1e-8 leaves room for round-off (~1e-16 / h).
        np.testing.assert_allclose(J[:, :, i], fd, atol=1e-8)
    for i in range(lens.n_coeffs):
        d = np.zeros(lens.n_coeffs)
        d[i] = h
        fd = (lens.distort(xy, c + d) - lens.distort(xy, c - d)) / (2 * h)
        np.testing.assert_allclose(Jc[:, :, i], fd, atol=1e-8)


def test_table_gives_the_layout():
    assert lenses.param_names("brown_conrady") == ("fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3")
    assert lenses.param_names("rational")[-3:] == ("k4", "k5", "k6")
    assert lenses.param_names("thin_prism")[-4:] == ("s1", "s2", "s3", "s4")
    assert lenses.param_names("fisheye") == ("fx", "fy", "cx", "cy", "skew", "k1", "k2", "k3", "k4")
    assert {m.n_coeffs for m in lenses.LENSES.values()} == {4, 5, 8, 12}  # lengths name the model
    assert all(set(m.radial + m.tangential + m.prism) == set(m.coeff_names) for m in lenses.LENSES.values())


def test_field_of_view():
    # equidistant: one-to-one to 180 degrees from the axis (pi), a fisheye with a fold at its stationary point
    assert lenses.get("fisheye").field_radius((0, 0, 0, 0)) == pytest.approx(math.pi)
    k1 = -0.1  # d theta_d / d theta = 1 + 3 k1 theta^2 = 0 at theta = sqrt(1 / 0.3)
    assert lenses.get("fisheye").field_radius((k1, 0, 0, 0)) == pytest.approx(math.sqrt(1 / 0.3), rel=1e-12)
    # rational: r (1 + k1 r^2) / (1 + k4 r^2) with k1 = 0, k4 = 1 has its maximum at r = 1
    r = lenses.get("rational").field_radius((0, 0, 0, 0, 0, 1.0, 0, 0))
    assert r == pytest.approx(1.0, rel=1e-12)
    s = np.linspace(0.5, 1.5, 11)
    f = s / (1 + s * s)
    assert np.argmax(f) == 5  # the numbers: the map rises to r = 1 and falls after
    # a pixel beyond the fold has no ray
    cam = Camera((640, 480), 300.0, 300.0, 319.5, 239.5, 0.0, (k1, 0, 0, 0), "fisheye")
    peak = math.sqrt(1 / 0.3)
    td = peak * (1 + k1 * peak ** 2)
    _, ok = pixel_rays_3d(np.array([[cam.cx + cam.fx * td * 1.001, cam.cy], [cam.cx + cam.fx * td * 0.5, cam.cy]]), cam)
    assert ok.tolist() == [False, True]  # beyond the largest theta_d no angle maps there


@pytest.mark.parametrize("obj, message", [
    ({"model": "fisheye", "dist": [0.1, 0.0, 0.0, 0.0, 0.0]}, "dist must be 4 numbers"),
    ({"model": "rational", "dist": [0.1, 0.0, 0.0, 0.0, 0.0]}, "dist must be 8 numbers"),
    ({"model": "tilted", "dist": [0.0] * 5}, "camera.model must be one of"),
])
def test_bad_camera_objects_name_the_field(obj, message):
    base = {"image_size": [640, 480], "fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0}
    with pytest.raises(CameraError, match=message):
        Camera.from_json(base | obj)


def test_camera_json_round_trip_and_default_unchanged():
    cam = Camera((640, 480), 500.0, 500.0, 320.0, 240.0, 0.0, COEFFS["fisheye"], "fisheye")
    assert Camera.from_json(cam.to_json()) == cam
    bc = Camera((640, 480), 500.0, 500.0, 320.0, 240.0)
    assert "model" not in bc.to_json()  # brown_conrady files stay byte for byte as they were
    assert Camera.from_vector(cam.image_size, cam.to_vector(), "fisheye") == cam


# ----------------------------------------------------------------------------- specs and truth

from scenes.poses import in_view  # noqa: E402
from scenes.spec import LIBRARY, SpecError, load_spec, parse_spec  # noqa: E402
from scenes.truth import make_ground_truth  # noqa: E402


def test_fisheye_library_spec_is_180_degrees_across_the_diagonal():
    spec = load_spec(LIBRARY / "fisheye.toml")
    cam = spec.camera
    assert cam.model == "fisheye" and cam.image_size == (1280, 1024)
    rays, ok = pixel_rays_3d(np.array([[-0.5, -0.5], [1279.5, 1023.5]]), cam)
    assert ok.all()
    # the corner pixels' outer edges see 90 degrees from the axis (fx rounded to 0.01 px: ~1e-3 degrees)
    np.testing.assert_allclose(np.degrees(np.arccos(rays[:, 2])), 90.0, atol=2e-3)


def test_fisheye_truth_is_the_lens_projection_and_inside_its_field():
    spec = load_spec(LIBRARY / "fisheye.toml").with_overrides(views=4)
    gt = make_ground_truth(spec)
    for v in gt.views:
        np.testing.assert_allclose(v.image_points, project(v.object_points, v.rvec, v.tvec, spec.camera), atol=0)
        assert v.visible.all()
        ref = opencv_project(v.object_points, v.rvec, v.tvec, spec.camera)
        np.testing.assert_allclose(v.image_points, ref, atol=1e-6)  # the same 1e-6 px as above


def test_visibility_follows_the_fisheye_field_beyond_90_degrees():
    cam = load_spec(LIBRARY / "fisheye.toml").camera
    theta = np.radians([10.0, 89.0, 91.0, 120.0])  # 120 degrees is beyond its 111-degree fold
    d = np.array([640.0, 512.0]) / np.hypot(640.0, 512.0)  # towards the image corner
    X = np.c_[np.sin(theta) * d[0], np.sin(theta) * d[1], np.cos(theta)]
    seen, uv = in_view(cam, X)
    # 91 degrees lies beyond the image corner of a 180-degree-diagonal lens, so outside the image
    assert seen.tolist() == [True, True, False, False]
    wide = Camera((1280, 1024), 400.0, 400.0, 639.5, 511.5, 0.0, cam.dist, "fisheye")
    assert in_view(wide, X)[0].tolist() == [True, True, True, False]  # behind the image plane, still seen


def _fisheye_dict(**camera):
    d = load_spec(LIBRARY / "fisheye.toml").to_dict()
    d["camera"].update(camera)
    return d


@pytest.mark.parametrize("camera, needle", [
    ({"dist": [0.0, 0.0, 0.0, 0.0, 0.0]}, r"my.toml: camera\.dist must be 4 numbers \[.k1., .k2., .k3., .k4.\] for lens "
                                          r"model fisheye"),
    ({"model": "rational"}, r"camera\.dist must be 8 numbers"),
    ({"model": "wide"}, r"camera\.model must be one of"),
    # k1 = -0.3 folds at 60 degrees: the corners (90 degrees at this fx) are beyond the field of view
    ({"dist": [-0.3, 0.0, 0.0, 0.0]}, r"camera\.dist = .* corners lie beyond the fisheye's field of view"),
])
def test_bad_lens_specs_name_the_key(camera, needle):
    with pytest.raises(SpecError, match=needle):
        parse_spec(_fisheye_dict(**camera), where="my.toml")


def test_bad_lens_spec_exits_2_with_one_line(tmp_path, capsys):
    from benchmarks.cli import main

    text = (LIBRARY / "fisheye.toml").read_text()
    bad = text.replace("dist = [-0.013, -0.0054, 0.0012, -0.0005]", "dist = [0.1, 0.0, 0.0]")
    assert bad != text
    path = tmp_path / "bad.toml"
    path.write_text(bad)
    out = tmp_path / "out"
    assert main(["render", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "camera.dist must be 4 numbers" in err[0] and "fisheye" in err[0]
    assert not out.exists()


# ----------------------------------------------------------------------------- the one d(uv)/d(intrinsics)

from scenes.camera import project_jacobians  # noqa: E402


@pytest.mark.parametrize("model", list(lenses.LENSES))
def test_project_jacobians_match_finite_differences(rng, model):
    cam = random_camera(rng, model, skew=1.2)
    half = 1.7 if model == "fisheye" else 0.7  # a fisheye beyond 90 degrees (behind the image plane)
    P = camera_points(rng, 40, half)
    uv, J_P, J_i = project_jacobians(P, cam)
    np.testing.assert_allclose(uv, project_points(P, cam), atol=1e-9)
    h = 1e-6
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        fd = (project_points(P + d, cam) - project_points(P - d, cam)) / (2 * h)
        # central differences on pixels ~1e3 x the normalised values: error ~1e3 (h^2 + 1e-16 / h) ~ 1e-7
        np.testing.assert_allclose(J_P[:, :, i], fd, atol=1e-5)
    v0 = cam.to_vector()
    for i, name in enumerate(cam.param_names):
        step = h * max(1.0, abs(v0[i]))
        plus, minus = v0.copy(), v0.copy()
        plus[i] += step
        minus[i] -= step
        fd = (project_points(P, Camera.from_vector(cam.image_size, plus, model))
              - project_points(P, Camera.from_vector(cam.image_size, minus, model))) / (2 * step)
        np.testing.assert_allclose(J_i[:, :, i], fd, atol=1e-4, err_msg=name)


@pytest.mark.parametrize("model", list(lenses.LENSES))
def test_the_lm_jacobian_is_the_same_derivative(rng, model):
    """calib.zhang.jacobians (the LM's fused version) and scenes.camera.project_jacobians agree to round-off."""
    from calib.zhang.jacobians import project_views

    cam = random_camera(rng, model, skew=0.8)
    board = np.c_[rng.uniform(-0.1, 0.1, (30, 2))]
    rvec, tvec = np.array([0.2, -0.1, 0.05]), np.array([0.01, -0.02, 0.4])
    uv, J_i, J_p = project_views(board[None], cam.to_vector(), rvec[None], tvec[None], jacobian=True, lens=cam.lens)
    R = cv2.Rodrigues(rvec)[0]
    P = np.c_[board, np.zeros(30)] @ R.T + tvec
    uv2, _, J_i2 = project_jacobians(P, cam)
    np.testing.assert_allclose(uv[0].T, uv2, atol=1e-9)
    np.testing.assert_allclose(J_i[0].transpose(2, 1, 0), J_i2, atol=1e-9)
