"""The projection of every board point of every view, and its analytic Jacobians.

The model (:mod:`scenes.conventions`; Zhang's eq. (1) with distortion)::

    X_c  = R(rvec) [X, Y, 0]^T + t                  board -> camera
    x_n  = (X_c / Z_c, Y_c / Z_c)                    pinhole
    x_d  = distort(x_n; coefficients)                the lens model, :mod:`scenes.lenses`
    u    = fx x_d + skew y_d + cx,   v = fy y_d + cy

The Jacobian is the chain rule through those four steps, for all points of
all views in a few batched array operations. The distortion and its
derivatives come from the lens model's one numpy implementation
(:attr:`scenes.lenses.LensModel.components`); the derivative of the
Rodrigues formula from :func:`rodrigues_jacobian`.

The intrinsic parameters are, in this order, the lens model's
:attr:`~scenes.lenses.LensModel.param_names` (:data:`INTRINSIC_NAMES` for
the default brown_conrady): ``fx fy cx cy skew`` then its coefficients.
"""

from __future__ import annotations

import numpy as np

from scenes import lenses
from scenes.conventions import PARAM_NAMES
from scenes.rotation import rvec_to_matrix

#: Order of the default (brown_conrady) intrinsic vector: :data:`scenes.conventions.PARAM_NAMES`.
INTRINSIC_NAMES = PARAM_NAMES

#: Positions of K's entries in every lens model's intrinsic vector (:data:`scenes.lenses.INTRINSIC_K_NAMES`).
FX, FY, CX, CY, SKEW = (lenses.INTRINSIC_K_NAMES.index(n) for n in ("fx", "fy", "cx", "cy", "skew"))
#: Position of the first lens coefficient.
COEFF0 = len(lenses.INTRINSIC_K_NAMES)


#: ``[e_i]_x`` for the three unit vectors, flattened: ``[v]_x = (v @ _SKEW_BASIS).reshape(3, 3)``.
_SKEW_BASIS = np.array([
    [0, 0, 0, 0, 0, -1, 0, 1, 0],
    [0, 0, 1, 0, 0, 0, -1, 0, 0],
    [0, -1, 0, 1, 0, 0, 0, 0, 0],
], dtype=float)


_I3 = np.eye(3)


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices ``[v]_x`` (``[v]_x w = v x w``)."""
    return (v @ _SKEW_BASIS).reshape(v.shape[:-1] + (3, 3))


def rodrigues_jacobian(rvecs: np.ndarray):
    """Rotation matrices and their derivatives with respect to the Rodrigues vector.

    Uses Gallego & Yezzi (2015), "A compact formula for the derivative of a
    3-D rotation in exponential coordinates"::

        dR/dv_i = (v_i [v]_x + [v x ((I - R) e_i)]_x) R / |v|^2

    and, for ``|v| < 1e-8``, its limit ``[e_i]_x + ([e_i]_x [v]_x + [v]_x [e_i]_x) / 2``.

    Parameters
    ----------
    rvecs : (V, 3) ndarray, radians

    Returns
    -------
    R : (V, 3, 3) ndarray
    dR : (V, 3, 3, 3) ndarray
        ``dR[v, i] = d R_v / d rvec_v[i]``, a (3, 3) matrix.
    """
    rvecs = np.asarray(rvecs, float).reshape(-1, 3)
    theta2 = np.einsum("vi,vi->v", rvecs, rvecs)
    small = theta2 < 1e-16
    any_small = bool(small.any())
    vx = skew(rvecs)  # (V, 3, 3)
    # R itself by the Rodrigues formula R = I + sin(t)/t [v]_x + (1 - cos(t))/t^2 [v]_x^2
    # (the same matrix as scenes.rotation.rvec_to_matrix, computed here with the quantities
    # the derivative needs; series coefficients near t = 0).
    theta = np.sqrt(theta2)
    if any_small:
        safe = np.where(small, 1.0, theta)
        a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
        b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    else:
        safe = theta
        a = np.sin(theta) / theta
        b = (1.0 - np.cos(theta)) / (theta * theta)
    R = _I3 + a[:, None, None] * vx
    R += b[:, None, None] * (vx @ vx)
    cross = vx @ (_I3 - R)  # column i is v x ((I - R) e_i)
    inner = rvecs[:, :, None, None] * vx[:, None] + skew(cross.transpose(0, 2, 1))  # (V, i, 3, 3)
    dR = inner @ R[:, None]
    dR /= (safe * safe)[:, None, None, None]
    if any_small:
        E = skew(_I3)  # E[i] = [e_i]_x
        lim = E[None] + 0.5 * (E[None] @ vx[:, None] + vx[:, None] @ E[None])
        dR[small] = lim[small]
    return R, dR


def jacobian_buffer(n_views: int, n_points: int, rows, extra_rows: int = 0) -> np.ndarray:
    """A Jacobian buffer for :func:`fill_jacobian`: (V, len(rows) + 6 + extra_rows, 2 N), constants in place.

    Row ``r`` holds the derivative with respect to parameter ``r`` (the
    intrinsics ``rows``, then ``rvec``, ``tvec``); its first ``N`` entries are
    the ``u`` components of the points, the last ``N`` the ``v``. The entries
    that are the same at every point of the parameter space (``d u / d cx = 1``,
    ``d v / d fx = 0``, ...) are written here once; :func:`fill_jacobian`
    writes all the others, so a buffer can be filled again and again. The
    ``extra_rows`` at the end are the caller's (e.g. the residuals, so one
    product of the buffer with itself gives ``J^T J``, ``J^T e`` and ``e^T e``).
    """
    rows = list(rows)
    buf = np.zeros((n_views, len(rows) + 6 + extra_rows, 2 * n_points))
    for r, k in enumerate(rows):
        if k == CX:
            buf[:, r, :n_points] = 1.0  # d u / d cx
        elif k == CY:
            buf[:, r, n_points:] = 1.0  # d v / d cy
    return buf


def fill_jacobian(board_T: np.ndarray, intrinsics: np.ndarray, rvecs: np.ndarray, tvecs: np.ndarray, rows,
                  buf: np.ndarray, lens: lenses.LensModel = lenses.LENSES[lenses.DEFAULT],
                  board_z: np.ndarray | None = None) -> np.ndarray:
    """Project the board points of all views and write the Jacobian into ``buf``.

    Parameters
    ----------
    board_T : (V, 2, N) ndarray
        Board points on z = 0, board units, component-major (all ``X``, then all ``Y``).
    intrinsics : (5 + n,) ndarray
        In the order of ``lens.param_names``.
    rvecs, tvecs : (V, 3) ndarray
    rows : sequence of int
        The intrinsic parameters of the Jacobian (indices into ``lens.param_names``), in this order.
    buf : (V, len(rows) + 6 + extra, 2 N) ndarray
        From :func:`jacobian_buffer` with the same ``rows``; rows ``0 .. len(rows) + 5`` are written.
    lens : LensModel
        The lens model (default brown_conrady).
    board_z : (V, N) ndarray, optional
        The points' heights off the plane (a built board's, :class:`calib.zhang.inputs.PackedViews`),
        board units along the board's +z: ``X_c = X r_1 + Y r_2 + Z r_3 + t``. None: 0.

    Returns
    -------
    uv_px : (V, 2, N) ndarray, pixels
    """
    fx, fy, cx, cy, s = np.asarray(intrinsics[:COEFF0], float)[[FX, FY, CX, CY, SKEW]].tolist()
    V, _, N = board_T.shape
    nr = len(rows)
    R, dR = rodrigues_jacobian(rvecs)
    # X_c = X r1 + Y r2 + t, component-major (V, 3, N)
    Xc = R[:, :, :2] @ board_T
    if board_z is not None:
        Xc += R[:, :, 2:3] * board_z[:, None, :]
    Xc += tvecs[:, :, None]
    inv_z = 1.0 / Xc[:, 2]
    x = Xc[:, 0] * inv_z  # (V, N), contiguous: every later operation on them runs as one loop
    y = Xc[:, 1] * inv_z
    xd, yd, (j00, j01, j10, j11), d_dist = lens.components(x, y, intrinsics[COEFF0:], jacobian=True)
    n_c = lens.n_coeffs
    uv = np.empty((V, 2, N))
    u, v = uv[:, 0], uv[:, 1]
    np.multiply(xd, fx, out=u)
    u += cx
    if s != 0.0:
        u += s * yd
    np.multiply(yd, fy, out=v)
    v += cy
    # d uv / d x_n = A J_xn with A = [[fx, skew], [0, fy]], entry by entry, pre-divided by z:
    # d uv / d X_c = (d uv / d x_n) [[1/z, 0, -x/z], [0, 1/z, -y/z]]; those are the d / dt rows.
    Dt = buf[:, nr + 3:nr + 6].reshape(V, 3, 2, N)  # a view: rows d/dtx, d/dty, d/dtz
    fz = fx * inv_z
    fyz = fy * inv_z
    np.multiply(j00, fz, out=Dt[:, 0, 0])  # a00 = d u / d X_c
    np.multiply(j01, fz, out=Dt[:, 1, 0])  # a01 = d u / d Y_c
    if s != 0.0:
        sz = s * inv_z
        Dt[:, 0, 0] += j01 * sz
        Dt[:, 1, 0] += j11 * sz
    np.multiply(j10, fyz, out=Dt[:, 0, 1])  # a10 = d v / d X_c
    np.multiply(j11, fyz, out=Dt[:, 1, 1])  # a11 = d v / d Y_c
    tz = Dt[:, 2]  # d / d Z_c = -(x d/dX_c + y d/dY_c), u and v at once
    np.multiply(Dt[:, 0], x[:, None], out=tz)
    tz += Dt[:, 1] * y[:, None]
    np.negative(tz, out=tz)
    # d X_c[j] / d rvec[i] = dR_i[j, 0] X + dR_i[j, 1] Y (+ dR_i[j, 2] Z), so
    # d uv / d rvec_i = sum_(k, j) dR_i[j, k] (d uv / d X_c[j]) P_k with P = (X, Y) (or (X, Y, Z)):
    # one (V, 3, 3 n_P) @ (V, 3 n_P, 2 N) product.
    n_p = 2 if board_z is None else 3
    E = np.empty((V, n_p, 3, 2, N))  # E[v, k, j, c, n] = (d uv_c / d X_c[j]) P_k
    np.multiply(Dt, board_T[:, 0, None, None, :], out=E[:, 0])
    np.multiply(Dt, board_T[:, 1, None, None, :], out=E[:, 1])
    if board_z is not None:
        np.multiply(Dt, board_z[:, None, None, :], out=E[:, 2])
    M = dR[:, :, :, :n_p].transpose(0, 1, 3, 2).reshape(V, 3, 3 * n_p)  # M[v, i, 3 k + j] = dR_i[j, k]
    np.matmul(M, E.reshape(V, 3 * n_p, 2 * N), out=buf[:, nr:nr + 3])
    for r, k in enumerate(rows):
        if k == FX:
            buf[:, r, :N] = xd
        elif k == FY:
            buf[:, r, N:] = yd
        elif k == SKEW:
            buf[:, r, :N] = yd
        elif k >= COEFF0:  # a lens coefficient: u = fx d(x_d) + skew d(y_d), v = fy d(y_d)
            ddx, ddy = d_dist[k - COEFF0], d_dist[k - COEFF0 + n_c]
            np.multiply(ddx, fx, out=buf[:, r, :N])
            if s != 0.0:
                buf[:, r, :N] += s * ddy
            np.multiply(ddy, fy, out=buf[:, r, N:])
    return uv


def project_views(board_xy: np.ndarray, intrinsics: np.ndarray, rvecs: np.ndarray, tvecs: np.ndarray,
                  jacobian: bool = False, rows=None, combined: bool = False,
                  lens: lenses.LensModel = lenses.LENSES[lenses.DEFAULT], board_z: np.ndarray | None = None):
    """Project the board points of all views.

    The outputs are *component-major*: ``uv[v, 0, j]`` is the ``u`` pixel
    coordinate of point ``j`` of view ``v`` and ``uv[v, 1, j]`` its ``v``; a
    Jacobian ``J[v, k, c, j]`` is the derivative of component ``c`` of point
    ``j`` with respect to parameter ``k``. Every derivative is then one
    contiguous row over the points, which makes the products of
    :mod:`calib.zhang.lm` plain matrix products.

    Parameters
    ----------
    board_xy : (V, N, 2) ndarray
        Board points on z = 0, board units.
    intrinsics : (5 + n,) ndarray
        ``fx, fy, cx, cy, skew`` (pixels) and the lens coefficients (``lens.param_names``).
    rvecs : (V, 3) ndarray, radians
    tvecs : (V, 3) ndarray, board units
    jacobian : bool
    rows : sequence of int, optional
        Only these intrinsic parameters (indices into ``lens.param_names``)
        in ``J_intrinsics``, in this order; default all of them.
    combined : bool
        With ``jacobian``, return ``(uv_px, J)`` with ``J = [J_intrinsics, J_pose]``
        stacked along the parameter axis, (V, len(rows) + 6, 2, N), in one array
        (what :mod:`calib.zhang.lm` multiplies by itself).
    lens : LensModel
        The lens model (default brown_conrady).
    board_z : (V, N) ndarray, optional
        The points' heights off the plane (a built board), as :func:`fill_jacobian`'s.

    Returns
    -------
    uv_px : (V, 2, N) ndarray, pixels
    J_intrinsics : (V, len(rows), 2, N) ndarray
        Only with ``jacobian``: ``d uv / d intrinsics``.
    J_pose : (V, 6, 2, N) ndarray
        Only with ``jacobian``: ``d uv / d (rvec, tvec)`` of the point's own view.
    """
    board_T = np.ascontiguousarray(np.asarray(board_xy, float).transpose(0, 2, 1))
    rvecs = np.asarray(rvecs, float).reshape(-1, 3)
    tvecs = np.asarray(tvecs, float).reshape(-1, 3)
    intrinsics = np.asarray(intrinsics, float)
    V, _, N = board_T.shape
    z = None if board_z is None else np.ascontiguousarray(np.asarray(board_z, float).reshape(V, N))
    if jacobian:
        rows = list(range(len(lens.param_names))) if rows is None else list(rows)
        nr = len(rows)
        buf = jacobian_buffer(V, N, rows)
        uv = fill_jacobian(board_T, intrinsics, rvecs, tvecs, rows, buf, lens, z)
        J_all = buf.reshape(V, nr + 6, 2, N)
        if combined:
            return uv, J_all
        return uv, J_all[:, :nr], J_all[:, nr:]
    fx, fy, cx, cy, s = intrinsics[[FX, FY, CX, CY, SKEW]]
    R = rvec_to_matrix(rvecs).reshape(-1, 3, 3)
    Xc = R[:, :, :2] @ board_T + tvecs[:, :, None]
    if z is not None:
        Xc += R[:, :, 2:3] * z[:, None, :]
    inv_z = 1.0 / Xc[:, 2]
    xd, yd = lens.components(Xc[:, 0] * inv_z, Xc[:, 1] * inv_z, intrinsics[COEFF0:])
    uv = np.empty((V, 2, N))
    uv[:, 0] = fx * xd + s * yd + cx
    uv[:, 1] = fy * yd + cy
    return uv
