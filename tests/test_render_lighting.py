"""Lamps (point, spot) that move with the camera, and a glossy board whose glare shows where it would.

Expected values come from the radiometry, not from a render: a diffuse board of
reflectance rho lit by a lamp of radiant intensity I (W/sr) at distance r has
radiance rho / pi * I cos(theta) / r^2.
"""

from __future__ import annotations

import numpy as np
import pytest

from scenes.camera import Camera
from scenes.rotation import rvec_to_matrix
from scenes.spec import LightingSpec, RenderSpec
from scenes.target import Chessboard

CAMERA = Camera((320, 240), 300.0, 300.0, 159.5, 119.5, 0.0, (0.0, 0.0, 0.0, 0.0, 0.0))
SQUARE_M = 0.04
TARGET = Chessboard(9, 7, SQUARE_M)
RVEC = np.array([0.25, -0.1, 0.05])  # tilted: the lamp's angle and distance vary over the board
TVEC_M = np.array([-0.16, -0.13, 0.32])
LAMP_M = (0.06, -0.05, 0.0)  # camera frame


def render(lighting: LightingSpec, spp: int = 16) -> np.ndarray:
    from renderer.scene import BoardScene

    scene = BoardScene(CAMERA, TARGET, lighting, RenderSpec(spp=spp))
    return scene.render_view(RVEC, TVEC_M, 7).mean(axis=2)


def board_points_cam():
    """Per pixel centre: the board point hit (camera frame, m), its board (x, y), and the board normal (camera frame)."""
    R = rvec_to_matrix(RVEC)
    n = R @ np.array([0.0, 0.0, -1.0])  # the board's front faces -z of its frame
    w, h = CAMERA.image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    ray = np.stack([(u - CAMERA.cx) / CAMERA.fx, (v - CAMERA.cy) / CAMERA.fy, np.ones_like(u)], axis=-1)
    s = (n @ TVEC_M) / (ray @ n)  # (s ray - t) . n = 0
    X = ray * s[..., None]
    xy = ((X - TVEC_M) @ R)[..., :2]
    return X, xy, n


def diffuse_radiance(X, n, lamp, intensity):
    d = np.asarray(lamp) - X
    r = np.linalg.norm(d, axis=-1)
    cos = np.clip((d @ n) / r, 0.0, None)
    return intensity * cos / (np.pi * r * r)


def light_interior(xy, margin_px=2.5):
    """Pixels whose board point is on a light square, at least ~margin_px from any square edge."""
    q = xy / SQUARE_M
    i, j = np.floor(q[..., 0]), np.floor(q[..., 1])
    frac = np.abs(q - np.rint(q)) * SQUARE_M * CAMERA.fx / 0.35
    inside = (i >= -1) & (i <= TARGET.cols - 1) & (j >= -1) & (j <= TARGET.rows - 1)
    return inside & ((i + j) % 2 == 1) & (frac > margin_px).all(axis=-1)


def test_point_lamp_lights_the_board_as_the_inverse_square_law_says(variant_llvm):
    """A diffuse board under a point lamp beside the camera: light squares render rho I cos(theta) / (pi r^2) to
    0.2 % (a delta light is sampled exactly; the rest is float32 and the pixel's footprint, ~1e-4), and the
    brightness falls across the board by more than 20 % (the source shows)."""
    intensity = 0.5
    lighting = LightingSpec("point", 1.0, position_m=LAMP_M, intensity_w_sr=intensity)
    image = render(lighting)
    X, xy, n = board_points_cam()
    expect = TARGET.light * diffuse_radiance(X, n, LAMP_M, intensity)
    mask = light_interior(xy)
    assert mask.sum() > 5000
    ratio = image[mask] / expect[mask]
    assert np.abs(ratio - 1).max() < 2e-3, np.abs(ratio - 1).max()
    assert expect[mask].min() < 0.8 * expect[mask].max()


def test_spot_lamp_is_the_point_lamp_inside_its_beam_and_dark_outside(variant_llvm):
    """A spot aimed along the optical axis from LAMP_M: full intensity within beam_width_deg of its axis, nothing
    beyond cutoff_deg (Mitsuba's spot)."""
    intensity = 0.5
    target = (LAMP_M[0], LAMP_M[1], 1.0)
    lighting = LightingSpec("spot", 1.0, position_m=LAMP_M, intensity_w_sr=intensity, target_m=target,
                            cutoff_deg=14.0, beam_width_deg=10.0)
    image = render(lighting)
    X, xy, n = board_points_cam()
    d = X - np.asarray(LAMP_M)
    axis = np.asarray(target) - np.asarray(LAMP_M)
    angle = np.degrees(np.arccos((d @ axis) / (np.linalg.norm(d, axis=-1) * np.linalg.norm(axis))))
    mask = light_interior(xy)
    beam, outside = mask & (angle < 9.5), mask & (angle > 14.5)
    assert beam.sum() > 500 and outside.sum() > 500
    expect = TARGET.light * diffuse_radiance(X, n, LAMP_M, intensity)
    assert np.abs(image[beam] / expect[beam] - 1).max() < 2e-3
    assert image[outside].max() == 0.0


def test_glossy_board_glare_is_at_the_mirror_point(variant_llvm):
    """roughness 0.05 (roughplastic): the board is brighter than the diffuse law by over 1.5 x at its peak,
    and the peak is within 4 px of where the lamp's mirror image is seen (the camera centre, the board plane and
    the lamp's reflection in it on one line); a diffuse board has no such peak (ratio to the law below 1.01)."""
    lamp = np.asarray(LAMP_M)
    glossy = render(LightingSpec("point", 1.0, position_m=LAMP_M, intensity_w_sr=0.5, roughness=0.05), spp=64)
    X, xy, n = board_points_cam()
    expect = TARGET.light * diffuse_radiance(X, n, LAMP_M, 0.5)
    mask = light_interior(xy)
    ratio = np.where(mask, glossy / np.maximum(expect, 1e-9), 0.0)
    peak = np.unravel_index(np.argmax(ratio), ratio.shape)
    # mirror: the lamp reflected in the board plane n . X = n . t
    c = n @ TVEC_M
    mirror = lamp - 2 * (lamp @ n - c) * n
    s = c / (mirror @ n)
    spot = mirror * s
    uv = np.array([CAMERA.fx * spot[0] / spot[2] + CAMERA.cx, CAMERA.fy * spot[1] / spot[2] + CAMERA.cy])
    assert ratio.max() > 1.5
    assert np.hypot(peak[1] - uv[0], peak[0] - uv[1]) < 4.0, (peak, uv)
    diffuse = render(LightingSpec("point", 1.0, position_m=LAMP_M, intensity_w_sr=0.5))
    assert (diffuse[mask] / expect[mask]).max() < 1.01


@pytest.mark.parametrize("preset", ["point", "spot"])
def test_the_lamp_moves_with_the_camera(variant_llvm, preset):
    """A lamp is fixed in the camera frame: set_pose moves it, so the same view rendered after another pose is
    the same image, and a pose's image does not depend on the poses before it."""
    from renderer.scene import BoardScene

    lighting = LightingSpec(preset, 1.0, position_m=LAMP_M, intensity_w_sr=0.5)
    scene = BoardScene(CAMERA, TARGET, lighting, RenderSpec(spp=4))
    a = scene.render_view(RVEC, TVEC_M, 1)
    scene.render_view(RVEC * 0.5, TVEC_M + np.array([0.02, 0.0, 0.05]), 1)
    b = scene.render_view(RVEC, TVEC_M, 1)
    assert np.array_equal(a, b)
    fresh = BoardScene(CAMERA, TARGET, lighting, RenderSpec(spp=4)).render_view(RVEC, TVEC_M, 1)
    assert np.array_equal(a, fresh)
