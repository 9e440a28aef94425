"""ChArUco and circle-grid rendering: textures vs the numpy layout, and rendered edges vs the projection.

No detector is involved: the renders are compared with the exact projection
of the geometry (:mod:`scenes.target`, :func:`scenes.camera.project`), as the
chessboard's edges are in ``tests/test_render_scene.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from scenes.camera import Camera, project
from tests._polygon import area_in_box
from scenes.spec import LightingSpec, RenderSpec
from scenes.target import Charuco, CircleGrid

# A lens with the default's distortion, skew, and a tilted, rotated board.
RVEC = np.array([0.14, -0.17, 0.05])


def _scene(camera, target, spp):
    from renderer.scene import BoardScene

    return BoardScene(camera, target, LightingSpec("emissive", 1.0), RenderSpec(spp=spp, sampler="stratified"))


def _tvec_centring(target, z_m):
    from scenes.rotation import rvec_to_matrix

    return np.array([0.0, 0.0, z_m]) - rvec_to_matrix(RVEC) @ target.centre_m()


@pytest.mark.parametrize(
    "target",
    [
        Charuco(5, 4, 0.04, 0.03, "DICT_5X5_100"),
        Charuco(6, 5, 0.03, 0.021, "DICT_4X4_50", border_m=0.01),
        CircleGrid(4, 5, 0.03, 0.02),
        CircleGrid(4, 11, 0.02, 0.026, asymmetric=True),
    ],
    ids=["charuco_5x4", "charuco_6x5", "circles", "acircles"],
)
def test_textures_match_the_layout(variant_llvm, rng, target):
    """The analytic textures equal the targets' numpy reflectance at random board points."""
    import drjit as dr
    from renderer.scene import target_texture
    from renderer.targets import marker_cells

    mi = variant_llvm
    tex = mi.load_dict(target_texture(target, (target.dark, target.light)))
    x0, y0, x1, y1 = target.outline_m()
    xy = np.stack([rng.uniform(x0, x1, 40000), rng.uniform(y0, y1, 40000)], axis=1)
    si = dr.zeros(mi.SurfaceInteraction3f, len(xy))
    si.uv = mi.Point2f(((xy[:, 0] - x0) / (x1 - x0)).astype(np.float32), ((xy[:, 1] - y0) / (y1 - y0)).astype(np.float32))
    got = np.array(tex.eval(si))[0]
    want = target.reflectance(xy, marker_cells(target)) if isinstance(target, Charuco) else target.reflectance(xy)
    # float32 uv: a point within ~1e-7 m of an edge may fall on either side of it; allow 1 in 2000
    assert np.mean(np.abs(got - want) > 1e-6) < 5e-4
    assert 0.1 < np.mean(want == target.dark) < 0.7  # both colours present


# ----------------------------------------------------------------------------------------------
# Circle boundaries: area and centroid of each rendered disk against the projected circle
# ----------------------------------------------------------------------------------------------

CIRCLE_CAMERA = Camera((240, 180), 300.0, 296.0, 121.3, 88.6, 0.8, (-0.25, 0.08, 6e-4, -4e-4, -0.01))
CIRCLES = CircleGrid(3, 2, 0.05, 0.04, border_m=0.012)


def _polygon_area_centroid(poly):
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    a = cross.sum() / 2
    return a, np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6 * a)


def test_rendered_circles_match_projection(variant_llvm):
    """Every rendered disk has the projected circle's area and centroid (noise-free emissive render).

    A pixel's darkness ``(light - value) / (light - dark)`` is the fraction of it
    covered by the disk, so over a window around one disk its sum is the disk's
    image area and its first moment the image's centroid (the *area centroid*,
    not the projection of the centre). The truth: the circle's rim projected at
    4000 points (chords of < 0.05 px on a > 20 px radius: area error < 1e-5).

    Noise: 16 x 16 stratified samples; a rim pixel's coverage estimate has std
    <= sqrt(2 * 16 / 4) / 256 = 0.011 of a pixel (the chessboard test's bound), and
    a disk of radius ~20 px has ~2 pi r * 1.3 ~ 170 rim pixels: area std <= 0.15
    px^2 (relative 1.2e-4), centroid std <= sqrt(170) * 0.011 * r / A ~ 0.0023 px.
    Tolerances 5e-4 relative and 0.007 px are 4 and 3 sigma of those bounds. A radius
    wrong by 0.01 px changes the area by 1e-3 (fails); the half-pixel slip or a 0.02 px
    shift of the pattern fails the centroid.
    """
    target = CIRCLES
    tvec = _tvec_centring(target, 0.3)
    image = _scene(CIRCLE_CAMERA, target, 256).render_view(RVEC, tvec, seed=5)[:, :, 0].astype(np.float64)
    dark = (target.light - image) / (target.light - target.dark)
    a = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    vv, uu = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
    checked = 0
    for c in target.object_points():
        rim = c + target.radius_m * np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)
        poly = project(rim, RVEC, tvec, CIRCLE_CAMERA)
        area, centroid = _polygon_area_centroid(poly)
        u0, v0 = np.floor(poly.min(axis=0)).astype(int) - 3
        u1, v1 = np.ceil(poly.max(axis=0)).astype(int) + 3
        assert u0 >= 0 and v0 >= 0 and u1 < image.shape[1] and v1 < image.shape[0]
        win = (slice(v0, v1 + 1), slice(u0, u1 + 1))
        m_area = dark[win].sum()
        m_centroid = np.array([(dark[win] * uu[win]).sum(), (dark[win] * vv[win]).sum()]) / m_area
        assert abs(m_area / area - 1) < 5e-4, (c, m_area, area)
        assert np.linalg.norm(m_centroid - centroid) < 0.007, (c, m_centroid, centroid)
        assert area > 900  # radius > 17 px: the noise bound above holds
        checked += 1
    assert checked == 6


# ----------------------------------------------------------------------------------------------
# Marker edges: strips of one pixel across each marker's outer edge
# ----------------------------------------------------------------------------------------------

MARKER_CAMERA = Camera((320, 240), 400.0, 396.0, 161.3, 118.6, 0.8, (-0.25, 0.08, 6e-4, -4e-4, -0.01))
CHARUCO = Charuco(3, 3, 0.06, 0.04, "DICT_4X4_50", border_m=0.01)


def test_rendered_marker_edges_match_projection(variant_llvm):
    """Each marker's outer edges (its dark border against the light square) sit where the projection says.

    Strips of one pixel cross an edge, 3 px beyond it on either side: inside,
    only the marker's one-cell border (8 px wide here) is reached, so the strip's
    dark area is its overlap with the projected marker square (exact polygon
    clipping) and ``measured - true`` is the edge's displacement along the strip.
    Noise as in the chessboard's test: std <= 0.011 px per strip at 256 spp, each
    edge averaged over >= 15 strips: std <= 0.003 px; tolerance 0.009 px per edge
    (3 sigma), and the mean over all ~16 edges within 0.003 px (~4 sigma).
    """
    target = CHARUCO
    tvec = _tvec_centring(target, 0.32)
    image = _scene(MARKER_CAMERA, target, 256).render_view(RVEC, tvec, seed=7)[:, :, 0].astype(np.float64)
    dark = (target.light - image) / (target.light - target.dark)
    h, w = dark.shape
    t = np.linspace(0, 1, 400, endpoint=False)
    per_edge = []
    for quad in target.marker_corners_m():
        sides = [quad[k] + t[:, None] * (quad[(k + 1) % 4] - quad[k]) for k in range(4)]
        poly = project(np.concatenate(sides), RVEC, tvec, MARKER_CAMERA)
        centre = poly.mean(axis=0)
        for k in range(4):
            seg = poly[k * len(t):(k + 1) * len(t)]
            along = 1 if np.ptp(seg[:, 1]) > np.ptp(seg[:, 0]) else 0  # strips along rows for near-vertical sides
            across = 1 - along
            lo, hi = seg[:, along].min() + 3, seg[:, along].max() - 3  # keep off the marker's corners
            offsets = []
            for line in range(int(np.ceil(lo)), int(np.floor(hi)) + 1):
                band = seg[np.abs(seg[:, along] - line) <= 0.5 + 1e-9]
                a0 = int(np.floor(band[:, across].min())) - 3
                a1 = int(np.ceil(band[:, across].max())) + 3
                assert a0 >= 0 and a1 < (w if across == 0 else h)
                if across == 0:
                    measured = dark[line, a0:a1 + 1].sum()
                    true = area_in_box(poly, a0 - 0.5, a1 + 0.5, line - 0.5, line + 0.5)
                else:
                    measured = dark[a0:a1 + 1, line].sum()
                    true = area_in_box(poly, line - 0.5, line + 0.5, a0 - 0.5, a1 + 0.5)
                # displacement outwards from the marker's centre
                offsets.append(measured - true)
            assert len(offsets) >= 15, len(offsets)
            per_edge.append(np.mean(offsets))
    per_edge = np.array(per_edge)
    assert len(per_edge) == 4 * target.n_markers
    assert np.all(np.abs(per_edge) < 0.009), per_edge
    assert abs(per_edge.mean()) < 0.003, per_edge.mean()
