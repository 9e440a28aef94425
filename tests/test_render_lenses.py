"""The sensor reads the lens table: every pixel centre's ray of a rational, thin-prism and fisheye camera."""

from __future__ import annotations

import numpy as np
import pytest

from scenes.camera import Camera, pixel_rays_3d, project_points
from tests.test_render_sensor import R_CAM_BOARD, make_sensor, pixel_centre_rays

CAMERAS = {
    "rational": Camera((160, 120), 120.0, 121.0, 80.2, 59.1, 0.7,
                       (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004), "rational"),
    "thin_prism": Camera((160, 120), 120.0, 121.0, 80.2, 59.1, 0.7,
                         (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004, 0.0015, -0.0004, -0.0011, 0.0003),
                         "thin_prism"),
    # 160 x 128, 180 degrees across the diagonal (its corners see rays at 90 degrees), some skew
    "fisheye": Camera((160, 128), 69.79, 69.5, 79.5, 63.5, 0.4, (-0.013, -0.0054, 0.0012, -0.0005), "fisheye"),
    # wider still: the corners see rays beyond 90 degrees, behind the image plane
    "fisheye_wide": Camera((160, 128), 66.0, 66.0, 79.5, 63.5, 0.0, (-0.013, -0.0054, 0.0012, -0.0005), "fisheye"),
}


@pytest.mark.parametrize("name", list(CAMERAS))
def test_every_pixel_centre_ray_projects_back(variant_llvm, name):
    """Projected back with the numpy truth, each ray lands within 1e-3 px of its pixel centre.

    Float32 in the kernel: direction round-off ~6e-8 relative (~1e-5 px here); 1e-3 px is the
    sensor's bound for the default lens (tests/test_render_sensor.py), two orders above it.
    """
    cam = CAMERAS[name]
    sensor = make_sensor(variant_llvm, cam)
    back = sensor.camera()  # float32 parameters
    assert back.model == cam.model
    np.testing.assert_allclose(back.to_vector(), cam.to_vector(), rtol=1e-6, atol=1e-9)
    uv, o, d, weight = pixel_centre_rays(variant_llvm, sensor, cam)
    P_true, ok_np = pixel_rays_3d(uv, cam)
    assert ok_np.all(), "test camera must be one-to-one over the whole image"
    assert np.all(weight == 1.0)
    P = d @ R_CAM_BOARD.T  # world (board) -> OpenCV camera frame (directions)
    if name == "fisheye_wide":
        assert (P[:, 2] < 0).any(), "the wide fisheye must see behind its image plane"
    err = np.linalg.norm(project_points(P, cam) - uv, axis=1)
    assert err.max() < 1e-3, err.max()
    np.testing.assert_allclose(P, P_true, atol=2e-5)  # the same rays as numpy's inverse (float32)


def test_fisheye_beyond_its_field_gets_zero_weight(variant_llvm):
    """A fisheye whose theta_d folds inside the image: pixels beyond the fold see nothing."""
    cam = Camera((160, 128), 40.0, 40.0, 79.5, 63.5, 0.0, (-0.1, 0.0, 0.0, 0.0), "fisheye")
    sensor = make_sensor(variant_llvm, cam)
    uv, _, d, weight = pixel_centre_rays(variant_llvm, sensor, cam)
    _, ok_np = pixel_rays_3d(uv, cam)
    assert 0.1 < 1 - ok_np.mean() < 0.9, "the test lens must fold inside the image"
    valid = weight > 0
    assert not np.any(valid & ~ok_np), "a pixel beyond the fold got a ray"
    assert (ok_np & ~valid).sum() <= 0.01 * ok_np.sum()
    err = np.linalg.norm(project_points(d[valid] @ R_CAM_BOARD.T, cam) - uv[valid], axis=1)
    assert err.max() < 1e-3


def test_fisheye_render_shows_the_corners_where_the_truth_puts_them(variant_llvm, tmp_path):
    """Render the fisheye library spec small, detect with findChessboardCornersSB, compare with the truth.

    Tolerance 0.4 px RMS per view: SB itself is off by ~0.14 px RMS on exact pinhole renders
    (DESIGN.md), and a fisheye's curved squares bias it further (measured 0.13-0.25 px here),
    while any disagreement of sensor and truth about the lens moves corners by pixels (a change
    of k1 by its own value, 0.013, moves a corner at 60 degrees by ~4 px at this size).
    """
    from calib.detection.detect import detect_dataset
    from renderer.dataset import render_dataset
    from scenes.spec import LIBRARY, load_spec
    from scenes.truth import read_ground_truth

    spec = load_spec(LIBRARY / "fisheye.toml").with_overrides(size=(640, 512), views=3, spp=16)
    render_dataset(spec, tmp_path / "ds", progress=False, exr=False)
    obs = detect_dataset(tmp_path / "ds")
    gt = read_ground_truth(tmp_path / "ds" / "ground_truth.json")
    assert len(obs.views) == 3
    for v in obs.views:
        d = v.image_points - gt.view(v.name).image_points
        assert np.sqrt(np.mean(np.sum(d * d, axis=1))) < 0.4, v.name
