"""An independent edge-integral Cramér-Rao bound of the sharp board, to check ``zhangbench bound``.

``zhangbench bound`` on an exact-board dataset differentiates the analytic
pixel areas of :mod:`calib.photometric.coverage` (edges cut at the pixel
lines, Green's theorem, the transport theorem on each piece, the analytic
Jacobians of :func:`calib.zhang.jacobians.project_views`). This module
computes the same derivative another way. By the transport theorem a pixel's
value ``L_p = back + (light - back) A_p(board) + (dark - light) A_p(dark)``
changes only by the motion of the edges through it::

    d L_p / d theta = sum over edges of contrast x integral over the edge inside p of (d x / d theta . n_out) ds

Every dark square's boundary and the board's outline are sampled densely in
board coordinates (pieces of at most :data:`PIECE_PX` pixels in the image),
each piece projected by :func:`benchmarks.independent_render.project` (this
module's own pinhole and distortion), ``d x / d theta`` by central differences
of that projection, ``n_out ds`` the piece's image chord turned outward, and
the piece given whole to the pixel its midpoint falls in (an error of order
``PIECE_PX`` of a pixel's share at the few pieces that straddle a pixel line).
The pixel values the noise variance needs come from the independent renderer
(:func:`benchmarks.independent_render.render_linear`); the noise model
(:func:`renderer.noise.linear_variance`, DESIGN.md's sensor) and the
elimination of the poses (:func:`calib.uncertainty.bound.crlb`) are shared:
they are the definition of the bound, not the image's derivative.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from benchmarks.independent_render import project, render_linear

#: The longest piece of an edge in the image, pixels.
PIECE_PX = 0.01
#: Central-difference step of every parameter (its own unit): the projection is smooth, so the truncation
#: (~step^2 x third derivative) and the round-off (~1e-16 x 1e3 px / step) are both below 1e-9 px per unit.
FD_STEP = 1e-6
INTRINSICS = ("fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3")
POSE = ("rvec_x", "rvec_y", "rvec_z", "tvec_x_m", "tvec_y_m", "tvec_z_m")


@dataclasses.dataclass
class EdgeJacobian:
    """One view's edge pixels as a column image: ``image`` (N, 1), ``jacobian`` (N, 1, P), ``names`` (P,)."""

    image: np.ndarray
    jacobian: np.ndarray
    names: tuple
    pixels: np.ndarray


def _rectangles_m(target) -> tuple[np.ndarray, np.ndarray]:
    """Dark squares and the outline, (x0, y0, x1, y1) metres.

    The squares are ``i = -1 .. cols - 1``, ``j = -1 .. rows - 1`` (``cols + 1`` by ``rows + 1`` squares
    around the inner corners, spanning ``[-s, cols s] x [-s, rows s]``, as
    :meth:`scenes.target.Chessboard.squares_outline_m`), dark where ``i + j`` is even.
    """
    s, b = float(target.square_m), float(target.border_m)
    dark = [(i * s, j * s, (i + 1) * s, (j + 1) * s) for j in range(-1, target.rows)
            for i in range(-1, target.cols) if (i + j) % 2 == 0]
    outline = [(-s - b, -s - b, target.cols * s + b, target.rows * s + b)]
    return np.array(dark), np.array(outline)


def _boundary_pieces(rects: np.ndarray, cam_vec, rvec, tvec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each rectangle's boundary cut into pieces of <= PIECE_PX in the image: end points A, B (M, 2) metres, owner."""
    A, B, owner = [], [], []
    for k, (x0, y0, x1, y1) in enumerate(rects):
        corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])
        for a, b in zip(corners[:-1], corners[1:]):
            probe = a + np.linspace(0, 1, 33)[:, None] * (b - a)
            uv = project(probe, rvec, tvec, cam_vec)
            n = int(np.ceil(1.5 * np.sum(np.linalg.norm(np.diff(uv, axis=0), axis=1)) / PIECE_PX))
            t = np.arange(n + 1) / n
            pts = a + t[:, None] * (b - a)
            A.append(pts[:-1])
            B.append(pts[1:])
            owner.append(np.full(n, k))
    return np.concatenate(A), np.concatenate(B), np.concatenate(owner)


def _region_derivative(rects, cam_vec, rvec, tvec, shape):
    """d A_p / d theta of the union of ``rects`` (disjoint): (pixels, (n_pix, 16) derivatives) on a flat index."""
    w, h = shape
    A, B, _ = _boundary_pieces(rects, cam_vec, rvec, tvec)
    ua, ub = project(A, rvec, tvec, cam_vec), project(B, rvec, tvec, cam_vec)
    mid_m = 0.5 * (A + B)
    mid = project(mid_m, rvec, tvec, cam_vec)
    d = ub - ua
    # outward normal x ds: the chord turned by -90 deg for a polygon of positive signed area in (u, v)
    first = project(np.array([[rects[0][0], rects[0][1]], [rects[0][2], rects[0][1]], [rects[0][2], rects[0][3]],
                              [rects[0][0], rects[0][3]]]), rvec, tvec, cam_vec)
    area = 0.5 * np.sum(first[:, 0] * np.roll(first[:, 1], -1) - np.roll(first[:, 0], -1) * first[:, 1])
    nds = np.sign(area) * np.stack([d[:, 1], -d[:, 0]], axis=1)
    col, row = np.rint(mid[:, 0]).astype(np.int64), np.rint(mid[:, 1]).astype(np.int64)
    keep = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    flat = row[keep] * w + col[keep]
    cols = []
    for k in range(16):
        cp, cm = np.array(cam_vec, float), np.array(cam_vec, float)
        rp, rm = np.array(rvec, float), np.array(rvec, float)
        tp, tm = np.array(tvec, float), np.array(tvec, float)
        (cp, rp, tp)[0 if k < 10 else (1 if k < 13 else 2)][k if k < 10 else (k - 10) % 3] += FD_STEP
        (cm, rm, tm)[0 if k < 10 else (1 if k < 13 else 2)][k if k < 10 else (k - 10) % 3] -= FD_STEP
        dx = (project(mid_m, rp, tp, cp) - project(mid_m, rm, tm, cm)) / (2 * FD_STEP)
        cols.append(np.bincount(flat, weights=np.sum(dx * nds, axis=1)[keep], minlength=w * h))
    return np.stack(cols, axis=1)


def view_edge_jacobian(camera, target, rvec, tvec_m, levels, side: int = 16, seed: int = 0) -> EdgeJacobian:
    """The edge pixels of one view, their noise-free values and their edge-integral derivatives.

    Parameters
    ----------
    camera : scenes.camera.Camera (``brown_conrady``)
    target : scenes.target.Chessboard
    rvec, tvec_m : (3,) radians, metres
    levels : (dark, light, background) radiances
    side : int
        The independent render's samples per pixel side (the values only enter the noise's variance).

    Returns
    -------
    EdgeJacobian
        Pixels (N, 2) integer (u, v) where an edge passes, columns :data:`INTRINSICS` + :data:`POSE`.
    """
    dark_L, light_L, back_L = levels
    cam_vec = np.array([camera.fx, camera.fy, camera.cx, camera.cy, camera.skew, *camera.dist], float)
    w, h = camera.image_size
    dark, outline = _rectangles_m(target)
    jac = ((dark_L - light_L) * _region_derivative(dark, cam_vec, rvec, tvec_m, (w, h))
           + (light_L - back_L) * _region_derivative(outline, cam_vec, rvec, tvec_m, (w, h)))
    nz = np.flatnonzero(np.any(jac != 0, axis=1))
    image = render_linear(camera, target, rvec, tvec_m, levels, side, np.random.default_rng(seed)).ravel()[nz]
    pix = np.stack([nz % w, nz // w], axis=1)
    return EdgeJacobian(image[:, None], jac[nz][:, None, :], INTRINSICS + POSE, pix)


def edge_integral_bound(camera, target, poses, levels, sensor, model=None, side: int = 16) -> dict:
    """The sharp board's bound of ``poses`` [(rvec, tvec_m)] from edge-integral Jacobians (:func:`crlb`'s dict)."""
    from calib.uncertainty.bound import crlb  # noqa: PLC0415
    from renderer.noise import linear_variance  # noqa: PLC0415

    views = [view_edge_jacobian(camera, target, r, t, levels, side, seed=i) for i, (r, t) in enumerate(poses)]
    return crlb(views, [linear_variance(v.image, sensor) for v in views], model, camera=camera)
