"""Stage 3 (Zhang, MSR-TR-98-71, Section 3.1 and Appendix C): each view's pose from K and H.

From ``H = lambda K [r1 r2 t]`` (Zhang's eq. (2))::

    r1 = lambda K^-1 h1,  r2 = lambda K^-1 h2,  r3 = r1 x r2,  t = lambda K^-1 h3,
    lambda = 1 / |K^-1 h1|

With noise ``[r1 r2 r3]`` is not a rotation; Appendix C takes the nearest
rotation in the Frobenius norm, ``R = U W^T`` from the SVD ``Q = U S W^T``
(with the sign of the last singular vector flipped if ``det < 0``). The sign
of ``lambda`` is the one that puts the board in front of the camera
(``t_z > 0``; the board origin is at depth ``t_z``). All views at once.
"""

from __future__ import annotations

import numpy as np

from calib.zhang.closed_form import LEVI_CIVITA
from scenes.rotation import matrix_to_rvec


def nearest_rotation(Q: np.ndarray) -> np.ndarray:
    """(V, 3, 3) -> (V, 3, 3): the rotation nearest to each matrix in the Frobenius norm (Appendix C)."""
    U, _, Wt = np.linalg.svd(Q)
    U[:, :, 2] *= np.sign(np.linalg.det(U @ Wt))[:, None]
    return U @ Wt


def poses_from_homographies(K: np.ndarray, H: np.ndarray, *, return_unorthonormal: bool = False):
    """Board-to-camera pose of every view from the intrinsics and its homography.

    Parameters
    ----------
    K : (3, 3) ndarray, pixels
    H : (V, 3, 3) ndarray
        Board -> pixel homographies.
    return_unorthonormal : bool
        Also return ``Q = [r1 r2 r1 x r2]`` of each view, before the nearest
        rotation (for teaching: how far from a rotation the noise left it).

    Returns
    -------
    R_cam_board : (V, 3, 3) ndarray
    rvecs : (V, 3) ndarray, radians
    t_cam_board : (V, 3) ndarray
        In the unit of the board points.
    Q : (V, 3, 3) ndarray
        Only with ``return_unorthonormal``.
    """
    A = np.linalg.solve(K, H)  # K^-1 H, (V, 3, 3)
    lam = 1.0 / np.linalg.norm(A[:, :, 0], axis=1)
    lam = lam * np.sign(A[:, 2, 2] + (A[:, 2, 2] == 0))  # t_z = lambda (K^-1 h3)_z > 0
    r1 = lam[:, None] * A[:, :, 0]
    r2 = lam[:, None] * A[:, :, 1]
    t = lam[:, None] * A[:, :, 2]
    Q = np.empty((len(H), 3, 3))
    Q[:, :, 0] = r1
    Q[:, :, 1] = r2
    Q[:, :, 2] = np.einsum("ijk,vj,vk->vi", LEVI_CIVITA, r1, r2)  # r1 x r2
    R = nearest_rotation(Q)
    if return_unorthonormal:
        return R, rotation_vectors(R), t, Q
    return R, rotation_vectors(R), t


def rotation_vectors(R: np.ndarray) -> np.ndarray:
    """(V, 3, 3) rotations -> (V, 3) Rodrigues vectors, radians.

    ``theta = arccos((tr R - 1) / 2)``, ``rvec = theta / (2 sin theta) (R32 - R23, R13 - R31, R21 - R12)``
    for all views at once; the few with an angle within 1e-4 rad of 0 or pi, where
    that formula loses precision, go through :func:`scenes.rotation.matrix_to_rvec`.
    """
    cos_t = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos_t)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    special = (theta < 1e-4) | (np.pi - theta < 1e-4)
    rvecs = (theta / (2.0 * np.sin(np.where(special, 1.0, theta))))[:, None] * w
    for i in np.flatnonzero(special):
        rvecs[i] = matrix_to_rvec(R[i])
    return rvecs
