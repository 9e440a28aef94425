"""ChArUco boards and circle grids: spec validation, and the geometry against OpenCV's own.

No rendering here: the layout is checked against ``cv2.aruco.CharucoBoard``
(corners, marker corners, the board image OpenCV draws) and against what
``cv2.findCirclesGrid`` reports on an image drawn with OpenCV.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from scenes.spec import SpecError, load_spec, parse_spec
from scenes.target import ARUCO_DICTIONARIES, Charuco, CircleGrid, TargetError, target_from_json

CHARUCO = {"type": "charuco", "squares": [7, 5], "square": 0.03, "marker": 0.022, "dictionary": "DICT_5X5_100"}
CIRCLES = {"type": "circles", "cols": 7, "rows": 5, "spacing": 0.03, "diameter": 0.015}


def _spec(target, **poses):
    d = load_spec().to_dict()
    d["target"] = target
    d["poses"].update(poses)
    return d


# ------------------------------------------------------------------------------------------ spec


@pytest.mark.parametrize(
    "change, key",
    [
        ({"dictionary": "DICT_5X5_99"}, "target.dictionary"),
        ({"dictionary": 5}, "target.dictionary"),
        ({"marker": 0.03}, "target.marker"),
        ({"marker": 0.04}, "target.marker"),
        ({"marker": -0.01}, "target.marker"),
        ({"square": 0}, "target.square"),
        ({"squares": [7]}, "target.squares"),
        ({"squares": [1, 5]}, "target.squares"),
        ({"squares": [30, 30], "dictionary": "DICT_4X4_50"}, "target.dictionary"),
        ({"cols": 9}, "cols"),
        ({"border": -1.0}, "target.border"),
        ({"dark": 0.9}, "target.dark"),
    ],
)
def test_bad_charuco_spec_fails_with_one_line_naming_the_key(change, key):
    with pytest.raises(SpecError) as info:
        parse_spec(_spec({**CHARUCO, **change}), where="x.toml")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("x.toml: ") and key in msg, msg


@pytest.mark.parametrize(
    "change, key",
    [
        ({"diameter": 0.03}, "target.diameter"),
        ({"diameter": 0.0}, "target.diameter"),
        ({"spacing": "3cm"}, "target.spacing"),
        ({"asymmetric": "yes"}, "target.asymmetric"),
        ({"asymmetric": True, "rows": 4}, "target.rows"),
        ({"asymmetric": True, "diameter": 0.043}, "target.diameter"),
        ({"cols": 1}, "target.cols"),
        ({"square": 0.03}, "square"),
    ],
)
def test_bad_circles_spec_fails_with_one_line_naming_the_key(change, key):
    with pytest.raises(SpecError) as info:
        parse_spec(_spec({**CIRCLES, **change}), where="x.toml")
    msg = str(info.value)
    assert "\n" not in msg and key in msg, msg


def test_unknown_target_type_and_partial_views_of_a_whole_board_target():
    with pytest.raises(SpecError, match="target.type must be one of chessboard, charuco, circles"):
        parse_spec(_spec({"type": "apriltag"}))
    with pytest.raises(SpecError, match="poses.min_visible < 1 .* needs target.type = 'charuco'"):
        parse_spec(_spec(CIRCLES, min_visible=0.5))
    with pytest.raises(SpecError, match=r"poses.min_visible must be in \(0, 1\]"):
        parse_spec(_spec(CHARUCO, min_visible=0.0))


def test_asymmetric_grid_with_sqrt2_clearance_is_accepted():
    """Asymmetric neighbours are sqrt(2) spacing apart: a diameter between spacing and that is fine."""
    t = parse_spec(_spec({**CIRCLES, "asymmetric": True, "cols": 4, "rows": 11, "diameter": 0.04})).target
    assert t.asymmetric and t.diameter_m == 0.04


def test_resolved_spec_round_trips_and_chessboard_hash_is_unchanged():
    for target in (CHARUCO, {**CIRCLES, "asymmetric": True, "cols": 4, "rows": 11}):
        spec = parse_spec(_spec(target, min_visible=0.6 if target["type"] == "charuco" else 1.0))
        again = parse_spec(spec.to_dict())
        assert again == spec and again.content_hash() == spec.content_hash()
        assert target_from_json(spec.target.to_json()) == spec.target
    # the chessboard's resolved spec has exactly the keys it always had (hash stable for caches and baselines)
    d = load_spec().to_dict()
    assert set(d["target"]) == {"type", "cols", "rows", "square", "border", "dark", "light"}
    assert "min_visible" not in d["poses"]


def test_dictionary_table_matches_opencv():
    for name, (bits, n) in ARUCO_DICTIONARIES.items():
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        assert (d.markerSize, d.bytesList.shape[0]) == (bits, n), name


# -------------------------------------------------------------------------------------- ChArUco


@pytest.mark.parametrize("size", [(5, 4), (7, 5), (6, 6), (3, 8)])
def test_charuco_geometry_is_opencvs(size):
    """Corners in id order, marker corners and ids exactly as cv2.aruco.CharucoBoard (float32 there)."""
    t = Charuco(size[0], size[1], 0.04, 0.03, "DICT_5X5_100")
    b = cv2.aruco.CharucoBoard(size, 0.04, 0.03, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100))
    assert not b.getLegacyPattern()
    np.testing.assert_allclose(t.object_points(), b.getChessboardCorners(), atol=1e-8)
    np.testing.assert_allclose(t.marker_corners_m(), np.array(b.getObjPoints()), atol=1e-8)
    np.testing.assert_array_equal(np.arange(t.n_markers), np.asarray(b.getIds()).ravel())


def test_charuco_reflectance_is_the_board_opencv_draws():
    """Our reflectance sampled at pixel centres equals cv2's CharucoBoard.generateImage, bit for bit off the edges."""
    from renderer.targets import marker_cells

    t = Charuco(5, 4, 0.04, 0.03, "DICT_4X4_50", border_m=0.0)
    # squares 80 px, markers 60 px of six 10 px cells, inset 10 px: every edge on a pixel boundary
    # (OpenCV resizes each marker image to its pixel size, nearest neighbour, which is exact only then)
    px_per_m = 2000.0
    b = cv2.aruco.CharucoBoard((5, 4), 0.04, 0.03, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    w, h = round(5 * 0.04 * px_per_m), round(4 * 0.04 * px_per_m)
    img = b.generateImage((w, h), marginSize=0, borderBits=1)
    vv, uu = np.mgrid[0:h, 0:w]
    xy = np.stack([(uu.ravel() + 0.5) / px_per_m, (vv.ravel() + 0.5) / px_per_m], 1)
    ours = t.reflectance(xy, marker_cells(t)).reshape(h, w) == t.light
    assert np.array_equal(ours, img > 127)


# -------------------------------------------------------------------------------------- circles


def _draw_circles(target, px_per_m, offset_px, size):
    """An antialiased fronto-parallel image of the grid, x right and y down (R = I), drawn by OpenCV."""
    img = np.full((size[1], size[0]), 230, np.uint8)
    shift = 4
    for x, y, _ in target.object_points():
        c = (int(round((offset_px + x * px_per_m) * 2**shift)), int(round((offset_px + y * px_per_m) * 2**shift)))
        cv2.circle(img, c, int(round(target.radius_m * px_per_m * 2**shift)), 20, -1, cv2.LINE_AA, shift)
    return img


@pytest.mark.parametrize(
    "target",
    [CircleGrid(7, 5, 0.03, 0.015), CircleGrid(4, 11, 0.02, 0.02, asymmetric=True), CircleGrid(5, 3, 0.02, 0.012)],
    ids=["symmetric", "asymmetric", "symmetric_5x3"],
)
def test_circle_object_points_are_what_findcirclesgrid_reports(target):
    """On an upright image findCirclesGrid's own order is our object-point order, with the same layout."""
    from calib.detection.targets import blob_detector, order_circles

    px_per_m, off = 2000.0, 40.0
    x0, y0, x1, y1 = target.centres_outline_m()
    size = (int((x1 - x0) * px_per_m + 2 * off), int((y1 - y0) * px_per_m + 2 * off))
    img = _draw_circles(target, px_per_m, off, size)
    flags = cv2.CALIB_CB_ASYMMETRIC_GRID if target.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    found, centres = cv2.findCirclesGrid(img, (target.cols, target.rows), flags=flags, blobDetector=blob_detector(img.shape))
    assert found
    want = off + target.object_points()[:, :2] * px_per_m
    got = np.asarray(centres, float).reshape(-1, 2)
    ordered = order_circles(got, target)
    np.testing.assert_allclose(ordered, want, atol=0.1)  # antialiased drawing, 40 px circles: ~0.02 px
    if target.asymmetric:
        np.testing.assert_allclose(got, want, atol=0.1)  # OpenCV's raw order already is ours (no symmetry left)


def test_circle_order_repairs_a_half_turn_and_checks_the_layout():
    """A half-turned grid is put back; a grid seen from behind is relabelled to a front view (a symmetric
    grid looks the same from both sides); an order that is no symmetry of the layout is refused."""
    from calib.detection.detect import DetectionError
    from calib.detection.targets import _affine, grid_symmetries, order_circles

    t = CircleGrid(7, 5, 0.03, 0.015)
    uv = 100 + t.object_points()[:, :2] * 3000 + np.array([[0.3, -0.2]])
    assert len(grid_symmetries(t.object_points())) == 4  # identity, half turn, two mirrors
    np.testing.assert_allclose(order_circles(uv[::-1], t), uv)
    mirrored = uv * [-1, 1] + [1000, 0]
    fixed = order_circles(mirrored, t)
    assert np.linalg.det(_affine(t.object_points()[:, :2], fixed)) > 0
    assert np.allclose(np.sort(fixed, axis=0), np.sort(mirrored, axis=0))
    a = CircleGrid(4, 11, 0.02, 0.02, asymmetric=True)
    assert len(grid_symmetries(a.object_points())) == 2  # identity and the mirror in y: no half turn
    with pytest.raises(DetectionError, match="layout"):
        order_circles((100 + a.object_points()[:, :2] * 3000)[::-1], a)  # a half turn is not this grid
    with pytest.raises(DetectionError, match="layout"):
        order_circles(np.roll(uv, 1, axis=0), t)  # off by one circle


def test_target_errors_are_target_errors():
    with pytest.raises(TargetError, match="target.marker"):
        Charuco(5, 4, 0.04, 0.05, "DICT_5X5_100")
    with pytest.raises(TargetError, match="at least 6 circles"):
        CircleGrid(2, 2, 0.03, 0.01)


def test_study_target_factor_and_auto_detector():
    from benchmarks.study import StudyError, load_study, parse_study

    study = load_study("circle_bias")
    kinds = {study.cell_spec(c).target.type for c in study.cells()}
    assert kinds == {"chessboard", "charuco", "circles"} and study.detectors == ("auto",)
    with pytest.raises(StudyError, match="factors.target"):
        parse_study({"name": "x", "detectors": ["auto"], "factors": {"target": ["no_such_spec"]}})


def test_partial_pose_sampling_flags_what_the_image_shows():
    """With poses.min_visible < 1 views may leave the image; the truth's visible flags mark exactly the corners
    inside the image (pixel areas), and every view shows at least the requested fraction."""
    from scenes.truth import make_ground_truth

    spec = parse_spec(_spec(CHARUCO, views=12, min_visible=0.3, distance_m=[0.12, 0.2], center_fraction=1.0))
    gt = make_ground_truth(spec)
    w, h = spec.camera.image_size
    n = spec.target.n_points
    partial = 0
    for v in gt.views:
        uv = v.image_points
        inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
        assert np.all(inside[v.visible])  # a visible corner is in the image
        assert v.visible.sum() >= np.ceil(0.3 * n)
        np.testing.assert_array_equal(v.ids, np.arange(n))
        partial += int(not v.visible.all())
    assert partial >= 6
