"""Scene builder: board texture layout, lighting presets, one kernel per dataset, rendered geometry vs truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from scenes.camera import Camera, project
from tests._polygon import area_in_box
from scenes.spec import LightingSpec, RenderSpec
from scenes.target import Chessboard

CAMERA = Camera((200, 150), 160.0, 155.0, 100.3, 74.6, 1.1, (-0.25, 0.08, 6e-4, -4e-4, -0.01))
TARGET = Chessboard(4, 3, 0.02)
# board frame -> camera: about 0.3 m away, tilted ~10 degrees, rotated in-plane
RVEC = np.array([0.12, -0.15, 0.06])
TVEC_M = np.array([-0.035, -0.025, 0.3])


def board_scene(preset="emissive", spp=16, sampler="stratified", camera=CAMERA):
    from renderer.scene import BoardScene

    return BoardScene(camera, TARGET, LightingSpec(preset, 1.0), RenderSpec(spp=spp, sampler=sampler))


def test_board_texture_matches_chessboard_layout(variant_llvm, rng):
    """The nested checkerboard texture equals Chessboard.reflectance at random board points."""
    import drjit as dr
    from renderer.scene import board_texture

    mi = variant_llvm
    for target in (TARGET, Chessboard(9, 6, 0.025), Chessboard(5, 4, 0.03, border_m=0.011)):
        tex = mi.load_dict(board_texture(target, (target.dark, target.light)))
        x0, y0, x1, y1 = target.outline_m()
        xy = np.stack([rng.uniform(x0, x1, 20000), rng.uniform(y0, y1, 20000)], axis=1)
        si = dr.zeros(mi.SurfaceInteraction3f, len(xy))
        si.uv = mi.Point2f(((xy[:, 0] - x0) / (x1 - x0)).astype(np.float32), ((xy[:, 1] - y0) / (y1 - y0)).astype(np.float32))
        got = np.array(tex.eval(si))[0]
        want = target.reflectance(xy)
        # float32 uv: points within 1e-6 m of an edge may fall either side
        s = target.square_m
        frac = np.stack([xy[:, 0] / s, xy[:, 1] / s], 1)
        near_edge = np.any(np.abs(frac - np.round(frac)) * s < 1e-6, axis=1)
        bx = np.array([x0 + target.border_m, y0 + target.border_m, x1 - target.border_m, y1 - target.border_m])
        near_edge |= np.any(np.abs(xy[:, [0, 1, 0, 1]] - bx) < 1e-6, axis=1)
        np.testing.assert_allclose(got[~near_edge], want[~near_edge], atol=1e-6)
    # the outer square diagonally beyond corner 0 is dark
    assert TARGET.reflectance(np.array([[-0.5 * TARGET.square_m, -0.5 * TARGET.square_m]]))[0] == TARGET.dark


def test_views_reuse_one_kernel(variant_llvm):
    """Moving the camera changes opaque parameters only: every view launches the same kernels."""
    import drjit as dr

    scene = board_scene(spp=4)
    poses = [(RVEC, TVEC_M), (RVEC * 0.5, TVEC_M + [0.01, 0.0, 0.02]), (-RVEC, TVEC_M - [0.0, 0.01, -0.05])]
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        hashes = []
        for rvec, tvec in poses:
            dr.kernel_history()  # clears the history
            scene.render_view(rvec, tvec, seed=3)
            jit = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
            render = max(jit, key=lambda k: k["operation_count"])
            hashes.append(render["hash"])
            if len(hashes) > 1:
                assert render["cache_hit"], "a later view compiled a new kernel"
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert len(set(hashes)) == 1


# ----------------------------------------------------------------------------------------------
# Rendered geometry against the projection, independent of any corner detector
# ----------------------------------------------------------------------------------------------


def _board_polygon_px(n_per_side=400):
    """The board's outline as projected (curved by the lens), densely sampled, pixels.

    Chords of <= 0.3 px on edges whose radius of curvature is > 500 px deviate from
    the curve by < 0.3^2 / (8 * 500) = 2e-5 px, negligible against 0.005 px.
    """
    x0, y0, x1, y1 = TARGET.outline_m()
    t = np.linspace(0.0, 1.0, n_per_side, endpoint=False)
    sides = [
        np.stack([x0 + (x1 - x0) * t, np.full_like(t, y0)], 1),
        np.stack([np.full_like(t, x1), y0 + (y1 - y0) * t], 1),
        np.stack([x1 - (x1 - x0) * t, np.full_like(t, y1)], 1),
        np.stack([np.full_like(t, x0), y1 - (y1 - y0) * t], 1),
    ]
    pts = np.concatenate(sides)
    return project(np.concatenate([pts, np.zeros((len(pts), 1))], 1), RVEC, TVEC_M, CAMERA), len(t)


def _edge_offsets(image, poly, side_pts, axis):
    """Per pixel row (axis 0: near-vertical edges) or column (axis 1), measured minus true covered area.

    In the emissive render the border is ``light`` and the background 0, so a pixel's
    covered fraction is value / light. Strips of one pixel across an edge, 3 px beyond
    its extent on each side: (measured - true area) / 1 px is the edge's displacement
    along the strip. Returns a list of (side index, displacement).
    """
    light = TARGET.light
    cover = image / light
    h, w = cover.shape
    offsets = []
    for side in range(4):
        seg = poly[side * side_pts:(side + 1) * side_pts]
        along, across = (1, 0) if axis == 0 else (0, 1)
        span = np.ptp(seg[:, along])
        if span < 3 * np.ptp(seg[:, across]):
            continue  # not this axis' kind of edge
        lo, hi = seg[:, along].min() + 4, seg[:, along].max() - 4  # keep away from the board corners
        for k in range(int(np.ceil(lo)), int(np.floor(hi)) + 1):
            band = seg[np.abs(seg[:, along] - k) <= 0.5 + 1e-9]
            a0 = int(np.floor(band[:, across].min())) - 3
            a1 = int(np.ceil(band[:, across].max())) + 3
            if a0 < 0 or a1 >= (w if axis == 0 else h) or k < 0 or k >= (h if axis == 0 else w):
                continue
            if axis == 0:
                measured = cover[k, a0:a1 + 1].sum()
                true = area_in_box(poly, a0 - 0.5, a1 + 0.5, k - 0.5, k + 0.5)
            else:
                measured = cover[a0:a1 + 1, k].sum()
                true = area_in_box(poly, k - 0.5, k + 0.5, a0 - 0.5, a1 + 0.5)
            # signed so that the value is the edge's displacement towards +u (axis 0) or +v (axis 1):
            # more coverage on the board's +side edge, or less on its -side edge, is a + shift
            centre = poly.mean(axis=0)[across]
            sign = 1.0 if band[:, across].mean() > centre else -1.0
            offsets.append((side, sign * (measured - true)))
    return offsets


def test_rendered_board_edges_match_projection(variant_llvm):
    """The board's outer edges in a noise-free emissive render sit where the projection says, within 0.005 px.

    Noise: stratified 16 x 16 samples per pixel. An edge crossing a pixel cuts at most
    ~32 strata, each off by at most 1/256 of the pixel with variance <= 1/4, so one
    strip's covered area has std <= sqrt(32 / 4) / 256 = 0.011 px (measured: 0.006 px).
    Each edge is averaged over >= 30 strips: std <= 0.002 px, so 0.005 px is > 2.5 sigma
    of the bound (~5 sigma of the measured scatter). A shift of the image (the half-pixel
    convention, a wrong cx) moves both opposite edges the same way; a wrong scale (fx)
    moves them apart: either fails (0.02 px in cx, or 0.1 px in fx = 6e-4 relative, fail).
    """
    scene = board_scene(spp=256)
    image = scene.render_view(RVEC, TVEC_M, seed=11)[:, :, 0].astype(np.float64)
    poly, n = _board_polygon_px()
    assert poly[:, 0].min() > 5 and poly[:, 0].max() < CAMERA.image_size[0] - 5
    assert poly[:, 1].min() > 5 and poly[:, 1].max() < CAMERA.image_size[1] - 5
    for axis in (0, 1):
        offsets = _edge_offsets(image, poly, n, axis)
        d = np.array([o for _, o in offsets])
        sides = {s for s, _ in offsets}
        assert len(d) >= 60 and len(sides) == 2, (axis, len(d), sides)
        for s in sides:
            ds = np.array([o for t, o in offsets if t == s])
            assert len(ds) >= 30
            assert abs(ds.mean()) < 0.005, (axis, s, ds.mean())
        assert np.sqrt(np.mean(d**2)) < 0.02  # per-strip scatter consistent with the noise bound


def test_uniform_light_gives_reflectance_times_radiance(variant_llvm):
    """A diffuse board under a constant environment of radiance 1 shows radiance = reflectance (MC mean)."""
    scene = board_scene(preset="uniform", spp=64, sampler="multijitter")
    image = scene.render_view(RVEC, TVEC_M, seed=5)[:, :, 0]
    poly, _ = _board_polygon_px()
    # pixels deep inside the light border's left strip
    x0, y0, x1, y1 = TARGET.outline_m()
    b = TARGET.border_m
    ys = np.linspace(y0 + 0.2 * (y1 - y0), y1 - 0.2 * (y1 - y0), 40)
    pts = np.stack([np.full_like(ys, x0 + b / 2), ys, np.zeros_like(ys)], 1)
    uv = np.rint(project(pts, RVEC, TVEC_M, CAMERA)).astype(int)
    values = image[uv[:, 1], uv[:, 0]]
    # 40 pixels x 64 samples; per-sample std of the MIS estimate < 1 (bounded by radiance x 2),
    # so the mean's std < 1 / sqrt(2560) = 0.02; tolerance 0.08 is 4 sigma
    assert abs(values.mean() - TARGET.light) < 0.08, values.mean()
    assert np.all(np.isfinite(image))


def test_area_light_radiance_follows_irradiance(variant_llvm):
    """Under the area light a light patch shows light x radiance x E(p) / E(centre) (Lambertian board).

    64 multijitter samples per pixel, 3 x 3 pixels per patch, 8 patches: the MC mean's
    relative std is ~1% (per-sample relative std < 1 with light sampling); tolerance 2%
    (observed: 0.2%).
    """
    from renderer.scene import AREA_LIGHT_OFFSET_M, AREA_LIGHT_SIZE_M, _irradiance_per_radiance

    scene = board_scene(preset="area", spp=64, sampler="multijitter")
    image = scene.render_view(RVEC, TVEC_M, seed=5)[:, :, 0].astype(float)
    assert np.all(np.isfinite(image)) and image.min() >= 0
    x0, y0, x1, y1 = TARGET.outline_m()
    b = TARGET.border_m
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    light = centre + AREA_LIGHT_OFFSET_M
    e_centre = _irradiance_per_radiance(light, AREA_LIGHT_SIZE_M / 2, centre)
    ys = np.linspace(y0 + 2 * b, y1 - 2 * b, 4)
    pts = np.concatenate([np.stack([np.full(4, x), ys, np.zeros(4)], 1) for x in (x0 + b / 2, x1 - b / 2)])
    uv = np.rint(project(pts, RVEC, TVEC_M, CAMERA)).astype(int)
    measured = np.array([image[v - 1:v + 2, u - 1:u + 2].mean() for u, v in uv])
    expected = np.array([TARGET.light * _irradiance_per_radiance(light, AREA_LIGHT_SIZE_M / 2, p) / e_centre for p in pts])
    np.testing.assert_allclose(measured, expected, rtol=0.02)
    dark_pt = np.array([[-0.5 * TARGET.square_m, -0.5 * TARGET.square_m, 0.0]])
    (ud, vd), = np.rint(project(dark_pt, RVEC, TVEC_M, CAMERA)).astype(int)
    assert image[vd, ud] < 0.2 * measured.min()


def test_bad_render_settings_fail_clearly(variant_llvm):
    from renderer.scene import BoardScene, SceneError

    with pytest.raises(SceneError, match="perfect square"):
        BoardScene(CAMERA, TARGET, LightingSpec("emissive", 1.0), RenderSpec(spp=10, sampler="stratified"))
    with pytest.raises(SceneError, match="behind the board"):
        board_scene(spp=4).set_pose(np.array([np.pi, 0.0, 0.0]), np.array([0.0, 0.0, 0.3]))
