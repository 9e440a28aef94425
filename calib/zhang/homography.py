"""Stage 1 (Zhang, MSR-TR-98-71, Section 2.2 and Appendix A): the homography of each view.

A board point ``M = (X, Y)`` on the plane z = 0 and its image ``m = (u, v)``
are related by a homography (Zhang's eq. (2))::

    s [u, v, 1]^T = H [X, Y, 1]^T,      H = K [r1 r2 t]

For each view we estimate ``H`` in two steps, both vectorised across views:

1. **Normalised DLT** (Hartley's normalisation). Both point sets are moved to
   their centroid and scaled to mean distance sqrt(2), the 2N x 9 system
   ``L x = 0`` of Appendix A is built (two rows per point) and ``x`` is the
   right singular vector of the smallest singular value, computed as Zhang
   does equivalently, as the eigenvector of ``L^T L`` with the smallest
   eigenvalue (one batched 9 x 9 symmetric eigensolver for all views; after
   Hartley's normalisation ``L^T L`` is well conditioned, and the smallest
   singular value is reported as ``|L x|`` so it stays exact to rounding
   even when it is zero).
2. **Refinement of the geometric error** ``sum_j |m_j - proj(H, M_j)|^2``
   (Appendix A's maximum-likelihood criterion with identity covariance) by Gauss-Newton on the eight
   entries of the normalised ``H`` with ``H[2, 2] = 1``, every view's 8 x 8
   normal equations solved in one batched call; a view's step is taken only
   if it lowers that view's error.

The homographies are the raw material of the closed-form intrinsics
(:mod:`calib.zhang.closed_form`) and of the first extrinsics
(:mod:`calib.zhang.extrinsics`).
"""

from __future__ import annotations

import numpy as np


def _normalise(pts: np.ndarray, weights: np.ndarray):
    """Hartley's normalisation of each view's points: centroid to 0, mean distance to sqrt(2).

    Parameters
    ----------
    pts : (V, N, 2) ndarray
    weights : (V, N) ndarray
        ``mask / count``: the mean of a view is a weighted sum (padding has weight 0).

    Returns
    -------
    T : (V, 3, 3) ndarray
        The similarity ``[[s, 0, -s cx], [0, s, -s cy], [0, 0, 1]]`` of each view.
    normalised : (V, N, 2) ndarray
        ``T`` applied to the points.
    """
    centroid = (weights[:, None, :] @ pts)[:, 0]  # (V, 2)
    d = pts - centroid[:, None, :]
    mean_d = np.einsum("vn,vn->v", np.sqrt(np.einsum("vnk,vnk->vn", d, d)), weights)
    s = np.sqrt(2.0) / mean_d
    T = np.zeros((len(pts), 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = s
    T[:, :2, 2] = -s[:, None] * centroid
    T[:, 2, 2] = 1.0
    return T, d * s[:, None, None]


def _apply(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply (V, 3, 3) similarities (no projective part) to (V, N, 2) points."""
    return pts @ T[:, :2, :2].transpose(0, 2, 1) + T[:, None, :2, 2]


def _project(Hn: np.ndarray, xy: np.ndarray):
    """(V, N, 2) points through (V, 3, 3) homographies; also returns the homogeneous w."""
    q = xy @ Hn[:, :, :2].transpose(0, 2, 1) + Hn[:, None, :, 2]
    w = q[..., 2]
    return q[..., :2] / w[..., None], w


def dlt(board_xy: np.ndarray, uv_px: np.ndarray, mask: np.ndarray):
    """Normalised DLT homographies of all views at once.

    Parameters
    ----------
    board_xy : (V, N, 2) ndarray
        Board points (plane z = 0), any length unit.
    uv_px : (V, N, 2) ndarray, pixels
    mask : (V, N) ndarray
        1 for real points, 0 for padding.

    Returns
    -------
    Hn : (V, 3, 3) ndarray
        Homographies between the *normalised* point sets, scaled so ``Hn[2, 2] = 1``.
    T_board, T_image : (V, 3, 3) ndarray
        The normalising similarities; ``H = T_image^-1 Hn T_board``.
    singular_values : (V, 9) ndarray
        Of each view's normalised DLT matrix (descending): a second-smallest
        near zero means the homography is not determined.
    """
    weights = mask / mask.sum(axis=1, keepdims=True)
    T_board, X = _normalise(board_xy, weights)
    T_image, x = _normalise(uv_px, weights)
    V, N = mask.shape
    m = mask[..., None]
    Xm = X * m
    L = np.zeros((V, N, 2, 9))
    # Appendix A: [M^T 1 0 0 0 -u M^T -u ; 0 0 0 M^T 1 -v M^T -v] x = 0
    L[:, :, 0, 0:2] = Xm
    L[:, :, 0, 2] = mask
    L[:, :, 0, 6:8] = -x[..., 0:1] * Xm
    L[:, :, 0, 8] = -x[..., 0] * mask
    L[:, :, 1, 3:5] = Xm
    L[:, :, 1, 5] = mask
    L[:, :, 1, 6:8] = -x[..., 1:2] * Xm
    L[:, :, 1, 8] = -x[..., 1] * mask
    L = L.reshape(V, 2 * N, 9)
    # The right singular vectors of L are the eigenvectors of L^T L (eigenvalues: squared
    # singular values, ascending); the last singular value is |L x| itself, exact near zero.
    ev, Q = np.linalg.eigh(L.transpose(0, 2, 1) @ L)
    h = Q[:, :, 0]
    s = np.sqrt(np.maximum(ev[:, ::-1], 0.0))
    Lh = (L @ h[..., None])[..., 0]
    s[:, -1] = np.sqrt(np.einsum("vk,vk->v", Lh, Lh))
    Hn = h.reshape(V, 3, 3)
    Hn = Hn / Hn[:, 2:3, 2:3]
    return Hn, T_board, T_image, s


def refine(Hn: np.ndarray, X: np.ndarray, x: np.ndarray, mask: np.ndarray, max_iter: int = 1, tol: float = 1e-10):
    """Gauss-Newton on the geometric error of normalised homographies, all views at once.

    Minimises ``sum_j mask_j |x_j - proj(Hn, X_j)|^2`` over the eight free
    entries of each ``Hn`` (``Hn[2, 2] = 1``). The normalised image is an
    isotropic scaling of the pixels, so this is the pixel error up to a per-view
    constant. A view takes its Gauss-Newton step only if the step lowers its
    error. Stops when every view's step satisfies ``|dh_i| <= tol (1 + |h_i|)``
    (or was refused), or after ``max_iter`` iterations: from the DLT, Gauss-Newton
    converges in two or three, and the homographies only start the later stages
    (one by default: more change the final result not at all, nor the number of LM iterations).

    Parameters
    ----------
    Hn : (V, 3, 3) ndarray
        Starting homographies with ``Hn[2, 2] = 1``.
    X, x : (V, N, 2) ndarray
        Normalised board and image points.
    mask : (V, N) ndarray

    Returns
    -------
    Hn : (V, 3, 3) ndarray
    cost : (V,) ndarray
        Final sum of squared errors per view, normalised units.
    """
    V = len(Hn)
    h = Hn.reshape(V, 9)[:, :8].copy()

    def residuals(h):
        H = np.concatenate([h, np.ones((V, 1))], axis=1).reshape(V, 3, 3)
        p, w = _project(H, X)
        e = (p - x) * mask[..., None]
        return e, p, w

    e, p, w = residuals(h)
    cost = np.einsum("vnk,vnk->v", e, e)
    for it in range(max_iter):
        inv_w = mask / w
        J = np.zeros(X.shape[:2] + (2, 8))
        J[:, :, 0, 0:2] = X * inv_w[..., None]
        J[:, :, 0, 2] = inv_w
        J[:, :, 1, 3:5] = X * inv_w[..., None]
        J[:, :, 1, 5] = inv_w
        J[:, :, 0, 6:8] = -(p[..., 0] * inv_w)[..., None] * X
        J[:, :, 1, 6:8] = -(p[..., 1] * inv_w)[..., None] * X
        J = J.reshape(V, -1, 8)
        JtJ = J.transpose(0, 2, 1) @ J
        Jte = np.einsum("vpk,vp->vk", J, e.reshape(V, -1))
        try:
            dh = np.linalg.solve(JtJ, Jte[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        h_try = h - dh
        e_try, p_try, w_try = residuals(h_try)
        cost_try = np.einsum("vnk,vnk->v", e_try, e_try)
        ok = cost_try <= cost  # a view keeps its old H if the step does not lower its error
        if ok.all():
            h, e, p, w, cost = h_try, e_try, p_try, w_try, cost_try
        else:
            h = np.where(ok[:, None], h_try, h)
            e = np.where(ok[:, None, None], e_try, e)
            p = np.where(ok[:, None, None], p_try, p)
            w = np.where(ok[:, None], w_try, w)
            cost = np.where(ok, cost_try, cost)
        if it == max_iter - 1 or np.all(~ok[:, None] | (np.abs(dh) <= tol * (1.0 + np.abs(h)))):
            break
    return np.concatenate([h, np.ones((V, 1))], axis=1).reshape(V, 3, 3), cost


def estimate_homographies(board_xy: np.ndarray, uv_px: np.ndarray, mask: np.ndarray, refine_iter: int = 1,
                          *, with_dlt: bool = False):
    """Homography of every view: normalised DLT, then geometric refinement.

    Parameters
    ----------
    board_xy : (V, N, 2) ndarray
        Board points on z = 0, unit of the object points.
    uv_px : (V, N, 2) ndarray, pixels
    mask : (V, N) ndarray
    refine_iter : int
        Gauss-Newton iterations of :func:`refine` (0 keeps the DLT).

    Returns
    -------
    H : (V, 3, 3) ndarray
        Board -> pixels, scaled to ``H[2, 2] = 1`` where possible.
    dlt_singular_values : (V, 9) ndarray
    dlt : (H_dlt, T_board, T_image), each (V, 3, 3)
        Only ``with_dlt``: the normalised DLT's homography before the
        refinement (board -> pixels, unscaled) and the normalising transforms
        of the board and the image (:func:`dlt`).
    """
    Hn_dlt, T_board, T_image, s = dlt(board_xy, uv_px, mask)
    Hn = Hn_dlt
    if refine_iter > 0:
        Hn, _ = refine(Hn, _apply(T_board, board_xy), _apply(T_image, uv_px), mask, max_iter=refine_iter)
    T_image_inv = np.linalg.inv(T_image)
    H = T_image_inv @ Hn @ T_board
    scale = np.where(np.abs(H[:, 2, 2]) > 1e-12 * np.abs(H).max(axis=(1, 2)), H[:, 2, 2], 1.0)
    if with_dlt:
        return H / scale[:, None, None], s, (T_image_inv @ Hn_dlt @ T_board, T_board, T_image)
    return H / scale[:, None, None], s
