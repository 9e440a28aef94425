"""Stages 1-4 for a fisheye lens: an equidistant initialisation, then Zhang's homographies on the straightened points.

Zhang's closed form assumes a pinhole, so it does not apply to the raw points
of a fisheye (a board at 60 degrees from the axis lands at half the radius a
pinhole would put it). Every fisheye is close to the equidistant lens
``r_px = f theta`` (Kannala-Brandt with ``k = 0``). With the principal point
at the image centre (or the fixed one), a trial focal length ``f`` maps each
observed pixel to the pinhole point of its ray::

    theta = |uv - c| / f,      q = tan(theta) (uv - c) / |uv - c|      (normalised)

and at the right ``f`` the points of a view are a plane's perspective image
again: a homography fits them exactly. So ``f`` is the one whose homographies
fit best (:func:`equidistant_focal`, a 1-D search: a grid over the angle
of the farthest point, then golden-section), the poses come from those
homographies with ``K = I`` (Zhang's Section 3.1 on normalised points), and
the radial terms from the linear fit of ``theta_d - theta = sum_i k_i theta^(2i+1)``
to the observed ``theta_d = |uv - c| / f`` (the analogue of Zhang's
Section 3.3 for an angle model). Levenberg-Marquardt refines everything.
"""

from __future__ import annotations

import math

import numpy as np

from calib.model import Model
from calib.errors import CalibrationError
from calib.zhang.extrinsics import poses_from_homographies
from calib.zhang.homography import estimate_homographies
from calib.zhang.inputs import PackedViews

#: Straightened points beyond this angle from the axis are left out of the homographies (tan grows without bound).
MAX_THETA_RAD = math.radians(85.0)

#: Angles of the farthest observed point tried for the focal length, degrees.
GRID_DEG = np.linspace(15.0, 120.0, 22)

#: What ``explain`` says about this initialisation.
DESCRIPTION = ("equidistant initialisation: focal length by a 1-D search for the equidistant lens (r = f theta, centre "
               "at the image centre) whose straightened points fit one homography per view best; poses from those "
               "homographies; k1..k4 by linear least squares on theta_d - theta")


def straighten(views: PackedViews, c_px: np.ndarray, f_px: float):
    """The pinhole (normalised) point of each observed pixel under the equidistant lens ``(f, c)``.

    Returns
    -------
    q : (V, N, 2) ndarray
        Normalised pinhole coordinates.
    mask : (V, N) ndarray
        ``views.mask`` with the points beyond :data:`MAX_THETA_RAD` removed.
    """
    d = views.uv_px - c_px
    r = np.linalg.norm(d, axis=-1)
    theta = r / f_px
    ok = theta < MAX_THETA_RAD
    scale = np.where(r > 0, np.tan(np.minimum(theta, MAX_THETA_RAD)) / np.maximum(r, 1e-300), 1.0 / f_px)
    return d * scale[..., None], views.mask * ok


def homography_misfit_px(views: PackedViews, c_px: np.ndarray, f_px: float) -> float:
    """RMS misfit of one homography per view to the straightened points, as pixels on the equidistant image.

    A normalised misfit ``e`` at a point ``q`` is ``e / (1 + |q|^2)`` radians
    (the derivative of ``atan``), so ``f`` times that is the pixel misfit of
    the fisheye image: comparable between trial focal lengths.
    """
    q, mask = straighten(views, c_px, f_px)
    if np.any(mask.sum(axis=1) < 4):
        return math.inf
    H, _ = estimate_homographies(views.board_xy, q, mask)
    X = np.concatenate([views.board_xy, np.ones(views.board_xy.shape[:2] + (1,))], axis=-1)
    p = X @ H.transpose(0, 2, 1)
    p = p[..., :2] / p[..., 2:]
    e = np.linalg.norm(p - q, axis=-1) / (1.0 + np.einsum("vni,vni->vn", q, q))
    return float(f_px * np.sqrt(np.sum(mask * e * e) / mask.sum()))


def equidistant_focal(views: PackedViews, c_px: np.ndarray) -> float:
    """The focal length (pixels) of the equidistant lens that best straightens the views (see the module docstring)."""
    r_max = float(np.max(np.linalg.norm(views.uv_px - c_px, axis=-1)[views.mask > 0]))
    fs = r_max / np.radians(GRID_DEG)
    costs = np.array([homography_misfit_px(views, c_px, f) for f in fs])
    if not np.isfinite(costs).any():
        raise CalibrationError("degenerate_views", "no equidistant focal length straightens the views: every trial "
                               "left fewer than 4 points of some view inside 85 degrees of the axis")
    i = int(np.nanargmin(costs))
    lo, hi = math.log(fs[min(i + 1, fs.size - 1)]), math.log(fs[max(i - 1, 0)])
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = homography_misfit_px(views, c_px, math.exp(a)), homography_misfit_px(views, c_px, math.exp(b))
    for _ in range(30):  # golden section on log f: the bracket shrinks to 0.618^30 ~ 5e-7 of itself
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = homography_misfit_px(views, c_px, math.exp(a))
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = homography_misfit_px(views, c_px, math.exp(b))
    return math.exp(0.5 * (lo + hi))


def initial_fisheye_radial(R, t, views: PackedViews, c_px, f_px, n_radial: int) -> np.ndarray:
    """Linear least squares ``theta_d - theta = sum_i k_i theta^(2 i + 1)`` over all points, ``i = 1 .. n_radial``."""
    if n_radial == 0:
        return np.zeros(0)
    Xc = views.board_xy @ R[:, :, :2].transpose(0, 2, 1) + t[:, None, :]
    theta = np.arctan2(np.hypot(Xc[..., 0], Xc[..., 1]), Xc[..., 2])
    theta_d = np.linalg.norm(views.uv_px - c_px, axis=-1) / f_px
    m = views.mask > 0
    D = np.stack([theta[m] ** (2 * i + 1) for i in range(1, n_radial + 1)], axis=1)
    k, *_ = np.linalg.lstsq(D, theta_d[m] - theta[m], rcond=None)
    return k


def fisheye_initial_estimate(views: PackedViews, model: Model, params):
    """Stages 1-4 for ``model.lens == "fisheye"``: the start that :func:`calib.zhang.pipeline.equidistant_stage` records.

    Also the fallback start of a rational or thin-prism lens whose raw points
    Zhang's closed form refuses (a wide lens distorts them too much): the same
    equidistant K and poses, its coefficients at 0 (the equidistant lens is
    between the pinhole and a wide lens's barrel, close enough for the
    refinement; measured on the model_mismatch study's wide lenses).
    """
    lens = params.lens
    w, h = views.image_size
    c = np.array(params.principal_point if params.principal_point is not None else (0.5 * (w - 1), 0.5 * (h - 1)))
    f = equidistant_focal(views, c)
    q, mask = straighten(views, c, f)
    H, dlt_sv = estimate_homographies(views.board_xy, q, mask)
    R, rvecs, t = poses_from_homographies(np.eye(3), H)
    k = initial_fisheye_radial(R, t, views, c, f, model.radial) if lens.family == "angle" else np.zeros(0)
    full = np.zeros(params.n_full)
    aspect = params.aspect_ratio or 1.0
    full[lens.index("fx")], full[lens.index("fy")] = aspect * f, f
    full[lens.index("cx")], full[lens.index("cy")] = c
    for name, value in zip(lens.radial, k):
        full[lens.index(name)] = value
    full = params.full(params.free(full))
    K = np.array([[full[lens.index("fx")], 0.0, c[0]], [0.0, full[lens.index("fy")], c[1]], [0.0, 0.0, 1.0]])
    stages = {
        "initialisation": DESCRIPTION,
        "equidistant_focal_px": f,
        "homographies": [Hi for Hi in H],  # board -> straightened normalised points
        "dlt_singular_values": dlt_sv,
        "K_initial": K,
        "dist_initial": full[len(lens.param_names) - lens.n_coeffs:].copy(),
        "rvecs_initial": rvecs.copy(),
        "tvecs_initial": t.copy(),
    }
    return full, np.concatenate([rvecs, t], axis=1), stages
