"""Rotations: Rodrigues vectors <-> matrices, and angles between rotations, in numpy.

A Rodrigues vector ``rvec`` is the rotation axis times the angle in radians, as
in ``cv2.Rodrigues``.
"""

from __future__ import annotations

import numpy as np


def rvec_to_matrix(rvec: np.ndarray) -> np.ndarray:
    """Rodrigues vector(s) to rotation matrix(es).

    Parameters
    ----------
    rvec : (3,) or (N, 3) ndarray, radians

    Returns
    -------
    R : (3, 3) or (N, 3, 3) ndarray
    """
    rvec = np.asarray(rvec, dtype=float)
    r = rvec.reshape(-1, 3)
    theta = np.linalg.norm(r, axis=1)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    k = r / safe[:, None]
    Kx = np.zeros((len(r), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2] = -k[:, 2], k[:, 1]
    Kx[:, 1, 0], Kx[:, 1, 2] = k[:, 2], -k[:, 0]
    Kx[:, 2, 0], Kx[:, 2, 1] = -k[:, 1], k[:, 0]
    s = np.sin(theta)[:, None, None]
    c = np.cos(theta)[:, None, None]
    R = np.eye(3) + s * Kx + (1.0 - c) * (Kx @ Kx)
    # Near zero, use the series I + [r]x + [r]x^2 / 2 on the unnormalised vector.
    if np.any(small):
        rx = np.zeros((len(r), 3, 3))
        rx[:, 0, 1], rx[:, 0, 2] = -r[:, 2], r[:, 1]
        rx[:, 1, 0], rx[:, 1, 2] = r[:, 2], -r[:, 0]
        rx[:, 2, 0], rx[:, 2, 1] = -r[:, 1], r[:, 0]
        R[small] = np.eye(3) + rx[small] + 0.5 * (rx[small] @ rx[small])
    return R.reshape(rvec.shape[:-1] + (3, 3)) if rvec.ndim > 1 else R[0]


def matrix_to_rvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to Rodrigues vector, stable at 0 and near pi.

    Parameters
    ----------
    R : (3, 3) ndarray
        A rotation matrix (orthonormal, det +1).

    Returns
    -------
    rvec : (3,) ndarray, radians, with angle in [0, pi].
    """
    R = np.asarray(R, dtype=float)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # 2 sin(theta) k
    cos_theta = (np.trace(R) - 1.0) / 2.0
    sin_theta = np.linalg.norm(w) / 2.0
    theta = float(np.arctan2(sin_theta, cos_theta))  # accurate at every angle, unlike arccos
    if theta < 1e-6:
        return 0.5 * w
    if np.pi - theta > 1e-3:
        return theta / (2.0 * sin_theta) * w
    # Near pi sin(theta) ~ 0: take the axis from the symmetric part,
    # (R + R^T) / 2 = cos(theta) I + (1 - cos(theta)) k k^T, the sign from w.
    kkT = ((R + R.T) / 2.0 - cos_theta * np.eye(3)) / (1.0 - cos_theta)
    i = int(np.argmax(np.diag(kkT)))
    k = kkT[:, i] / np.sqrt(kkT[i, i])
    k /= np.linalg.norm(k)
    if np.dot(k, w) < 0:
        k = -k
    return theta * k


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle of ``R_a @ R_b.T`` in degrees: how far apart two rotations are (the project's one such function).

    From the chord ``|R_a - R_b|_F = 2 sqrt(2) sin(theta / 2)``: exactly zero
    for equal matrices, accurate to rounding (~1e-16 rad) for small angles,
    where ``arccos((trace - 1) / 2)`` loses half the digits; near 180 degrees
    it loses half the digits instead (~1e-8 rad), far below any pose error.
    """
    chord = float(np.linalg.norm(np.asarray(R_a, float) - np.asarray(R_b, float)))
    return float(np.degrees(2.0 * np.arcsin(min(1.0, chord / (2.0 * np.sqrt(2.0))))))
