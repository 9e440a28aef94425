"""The lens models, each defined once: one table drives the parameter layout everywhere.

A camera is ``uv = K(distort(P))``: a lens model maps a ray ``P = (X, Y, Z)``
in the camera frame (:mod:`scenes.conventions`) to distorted normalised
coordinates ``(x_d, y_d)``; ``K`` (fx, fy, cx, cy, skew) maps those to
pixels. This module holds every lens model's half (kornia's
``distort(project(X))``), and, like mrcal's lens-model metadata, one table
(:data:`LENSES`) that says, per model, the names, units and order of its
coefficients; the full intrinsic vector of a camera is
``INTRINSIC_K_NAMES + lens.coeff_names`` (:func:`param_names`).

The models (OpenCV's coefficient order)::

    brown_conrady  k1 k2 p1 p2 k3                  (OpenCV's default 5-term model)
    rational       k1 k2 p1 p2 k3 k4 k5 k6         (CALIB_RATIONAL_MODEL)
    thin_prism     k1 k2 p1 p2 k3 k4 k5 k6 s1..s4  (CALIB_RATIONAL_MODEL | CALIB_THIN_PRISM_MODEL)
    fisheye        k1 k2 k3 k4                     (Kannala-Brandt, cv2.fisheye)

The pinhole family (the first three), with ``x = X / Z``, ``y = Y / Z``,
``r2 = x^2 + y^2``::

    radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
    x_d = x radial + 2 p1 x y + p2 (r2 + 2 x^2) + s1 r2 + s2 r2^2
    y_d = y radial + p1 (r2 + 2 y^2) + 2 p2 x y + s3 r2 + s4 r2^2

The fisheye, with ``theta`` the angle of the ray from the optical axis
(``atan2(sqrt(X^2 + Y^2), Z)``, exact beyond 90 degrees; OpenCV computes
``atan(|(x, y)|)``, the same for ``Z > 0``)::

    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
    (x_d, y_d) = theta_d (X, Y) / sqrt(X^2 + Y^2)

Skew is ``K[0, 1]`` for every model (``cv2.fisheye``'s ``alpha`` is
``skew / fx``).

Each model has, in numpy: :meth:`LensModel.distort` (with the analytic
Jacobian with respect to ``(x, y)`` and to its coefficients), :meth:`project`
(rays, any angle the model covers), :meth:`undistort` / :meth:`unproject`
(the inverse, with where it is valid) and :meth:`field_radius` (how far the
model is one-to-one). The Dr.Jit twins for the renderer's sensor are the
same functions written against an array namespace (:func:`opencv_distort_xp`,
:func:`fisheye_unproject_xp`), so the kernel and numpy run one formula.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from scenes.errors import InputError

#: The names of K's entries, in the order they lead every intrinsic vector.
INTRINSIC_K_NAMES = ("fx", "fy", "cx", "cy", "skew")

#: Largest normalised radius searched for a fold-over of a pinhole-family model.
R_LIMIT = 10.0


class LensError(InputError):
    """An unknown lens model or coefficients that do not fit it; the message names the key."""


# --------------------------------------------------------------------------
# Brown-Conrady (5 terms): today's arithmetic, kept bit for bit
# --------------------------------------------------------------------------


def brown_conrady_components(x: np.ndarray, y: np.ndarray, dist, jacobian: bool = False):
    """Brown-Conrady distortion of separate coordinate arrays (see the module docstring).

    Parameters
    ----------
    x, y : ndarray, same shape
        Undistorted normalised coordinates ``X_c / Z_c`` and ``Y_c / Z_c``.
    dist : (5,) array_like
        ``(k1, k2, p1, p2, k3)``.
    jacobian : bool
        Also return the derivatives.

    Returns
    -------
    xd, yd : ndarray
        Distorted normalised coordinates.
    d_xyn : tuple of 4 ndarray
        Only with ``jacobian``: ``(dxd/dx, dxd/dy, dyd/dx, dyd/dy)`` (here
        ``dyd/dx`` is the same array as ``dxd/dy``: the model's Jacobian is symmetric).
    d_dist : tuple of 10 ndarray
        Only with ``jacobian``: ``d xd / d coeffs`` then ``d yd / d coeffs``,
        coefficients in the model's order (entries may be the same array object).
    """
    k1, k2, p1, p2, k3 = np.asarray(dist, dtype=float).ravel().tolist()  # Python floats: cheaper scalar arithmetic
    xx = x * x
    yy = y * y
    r2 = xx + yy
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    # Common subexpressions once each, in the same order of operations as the formulas
    # (doubling is exact, so e.g. 2 (x x) == (2 x) x bit for bit).
    xx2 = 2.0 * xx
    yy2 = 2.0 * yy
    r2_xx2 = r2 + xx2
    r2_yy2 = r2 + yy2
    p1x2 = 2.0 * p1 * x
    p2x2 = 2.0 * p2 * x
    xd = x * radial + p1x2 * y + p2 * r2_xx2  # x radial + 2 p1 x y + p2 (r^2 + 2 x^2)
    yd = y * radial + p1 * r2_yy2 + p2x2 * y  # y radial + p1 (r^2 + 2 y^2) + 2 p2 x y
    if not jacobian:
        return xd, yd
    xy2 = 2.0 * (x * y)
    d_radial_d_r2 = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    j00 = radial + xx2 * d_radial_d_r2 + 2.0 * p1 * y + 6.0 * p2 * x
    j01 = xy2 * d_radial_d_r2 + p1x2 + 2.0 * p2 * y
    j11 = radial + yy2 * d_radial_d_r2 + 6.0 * p1 * y + p2x2
    r4 = r2 * r2
    x_r4 = x * r4
    y_r4 = y * r4
    d_dist = (x * r2, x_r4, xy2, r2_xx2, x_r4 * r2,
              y * r2, y_r4, r2_yy2, xy2, y_r4 * r2)
    return xd, yd, (j00, j01, j01, j11), d_dist


# --------------------------------------------------------------------------
# Rational and thin prism (8 and 12 terms)
# --------------------------------------------------------------------------


def opencv_distort_xp(x, y, c):
    """The rational / thin-prism distortion for any array type with + - * / (numpy, Dr.Jit, floats).

    Parameters
    ----------
    x, y : arrays
        Undistorted normalised coordinates.
    c : sequence of 8 or 12 numbers
        ``k1 k2 p1 p2 k3 k4 k5 k6 [s1 s2 s3 s4]``.

    Returns
    -------
    xd, yd, j00, j01, j10, j11
        Distorted coordinates and ``d (xd, yd) / d (x, y)``.
    """
    k1, k2, p1, p2, k3, k4, k5, k6 = c[:8]
    s1, s2, s3, s4 = c[8:12] if len(c) > 8 else (0.0, 0.0, 0.0, 0.0)
    r2 = x * x + y * y
    num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
    inv_den = 1.0 / den
    radial = num * inv_den
    xy = x * y
    xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x) + r2 * (s1 + s2 * r2)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy + r2 * (s3 + s4 * r2)
    d_num = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    d_den = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
    d_radial = (d_num - radial * d_den) * inv_den  # d radial / d r2
    ds_x = s1 + 2.0 * s2 * r2  # d (prism x) / d r2
    ds_y = s3 + 2.0 * s4 * r2
    j00 = radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x + 2.0 * x * ds_x
    j01 = 2.0 * xy * d_radial + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * y * ds_x
    j10 = 2.0 * xy * d_radial + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * x * ds_y
    j11 = radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x + 2.0 * y * ds_y
    return xd, yd, j00, j01, j10, j11


def _opencv_components(n: int):
    """The numpy distortion (with coefficient Jacobian) of the rational (n = 8) or thin-prism (n = 12) model."""

    def components(x, y, dist, jacobian: bool = False):
        c = np.asarray(dist, dtype=float).ravel().tolist()
        if len(c) != n:
            raise ValueError(f"expected {n} coefficients, got {len(c)}")
        xd, yd, j00, j01, j10, j11 = opencv_distort_xp(x, y, c)
        if not jacobian:
            return xd, yd
        k1, k2, p1, p2, k3, k4, k5, k6 = c[:8]
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        inv_den = 1.0 / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        radial = num * inv_den
        xy2 = 2.0 * x * y
        zero = np.zeros_like(r2)
        gx, gy = x * inv_den, y * inv_den  # d xd / d (k1 r2 term) = x r2 / den, ...
        hx, hy = -x * radial * inv_den, -y * radial * inv_den  # d xd / d k4 = -x radial r2 / den
        dx = [gx * r2, gx * r4, xy2, r2 + 2.0 * x * x, gx * r6, hx * r2, hx * r4, hx * r6]
        dy = [gy * r2, gy * r4, r2 + 2.0 * y * y, xy2, gy * r6, hy * r2, hy * r4, hy * r6]
        if n == 12:
            dx += [r2, r4, zero, zero]
            dy += [zero, zero, r2, r4]
        return xd, yd, (j00, j01, j10, j11), tuple(dx + dy)

    return components


# --------------------------------------------------------------------------
# Fisheye (Kannala-Brandt, as cv2.fisheye)
# --------------------------------------------------------------------------


def fisheye_theta_d(theta, k, xp=np):
    """``theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8)`` and ``d theta_d / d theta`` (any array type)."""
    k1, k2, k3, k4 = k
    t2 = theta * theta
    poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    d_poly = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
    return theta * poly, d_poly


def fisheye_unproject_xp(xd, yd, k, steps: int, xp=np):
    """Invert the fisheye model by ``steps`` Newton steps on ``theta`` (numpy or Dr.Jit through ``xp``).

    Parameters
    ----------
    xd, yd : arrays
        Distorted normalised coordinates.
    k : sequence of 4 numbers
    steps : int
    xp : module
        ``numpy`` or ``drjit`` (needs ``sqrt``, ``sin``, ``cos``, ``maximum``).

    Returns
    -------
    X, Y, Z : arrays
        The unit ray.
    theta : array
        Its angle from the optical axis, radians.
    slope : array
        ``d theta_d / d theta`` at the solution (positive inside the one-to-one region).
    """
    rd = xp.sqrt(xd * xd + yd * yd)
    theta = rd * 1.0
    for _ in range(steps):
        f, df = fisheye_theta_d(theta, k, xp)
        theta = theta - (f - rd) / df
    _, slope = fisheye_theta_d(theta, k, xp)
    scale = xp.sin(theta) / xp.maximum(rd, 1e-300)
    return xd * scale, yd * scale, xp.cos(theta), theta, slope


def _fisheye_components(x, y, k, jacobian: bool = False):
    """Fisheye on normalised coordinates ``x = X / Z`` (rays in front, ``Z > 0``), with Jacobians."""
    k1, k2, k3, k4 = np.asarray(k, dtype=float).ravel().tolist()
    r = np.sqrt(x * x + y * y)
    theta = np.arctan(r)
    td, d_td = fisheye_theta_d(theta, (k1, k2, k3, k4))
    small = r < 1e-12
    r_safe = np.where(small, 1.0, r)
    scale = np.where(small, 1.0, td / r_safe)  # theta_d / r -> 1 at the centre
    xd = x * scale
    yd = y * scale
    if not jacobian:
        return xd, yd
    # d scale / d r = (d_td / (1 + r^2) - scale) / r ; d r / d x = x / r
    d_scale_dr_over_r = np.where(small, 0.0, (d_td / (1.0 + r * r) - scale) / (r_safe * r_safe))
    j00 = scale + x * x * d_scale_dr_over_r
    j01 = x * y * d_scale_dr_over_r
    j11 = scale + y * y * d_scale_dr_over_r
    t2 = theta * theta
    t3 = theta * t2
    inv_r = np.where(small, 0.0, 1.0 / r_safe)  # d xd / d k_i = x theta^(2i+1) / r
    ux, uy = x * inv_r, y * inv_r
    pw = [t3, t3 * t2, t3 * t2 * t2, t3 * t2 * t2 * t2]
    return xd, yd, (j00, j01, j01, j11), tuple([ux * p for p in pw] + [uy * p for p in pw])


# --------------------------------------------------------------------------
# The table
# --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class LensModel:
    """One lens model of :data:`LENSES` (see the module docstring for the formulas).

    Attributes
    ----------
    name : str
    coeff_names : tuple of str
        In OpenCV's order.
    coeff_units : tuple of str
        ``"1"`` (dimensionless; they act on normalised coordinates or radians).
    family : str
        ``"pinhole"`` (distortion of ``X / Z``) or ``"angle"`` (of the ray's angle, fisheye).
    opencv : str
        How OpenCV names it.
    components : callable
        ``(x, y, coeffs, jacobian) -> xd, yd[, (j00, j01, j10, j11), d_coeffs]``, numpy.
    radial, tangential, prism : tuple of str
        The coefficients by kind (what a calibration's ``radial`` / ``tangential`` flags select).
    """

    name: str
    coeff_names: tuple[str, ...]
    coeff_units: tuple[str, ...]
    family: str
    opencv: str
    components: Callable = dataclasses.field(repr=False, compare=False)
    radial: tuple[str, ...] = ()
    tangential: tuple[str, ...] = ()
    prism: tuple[str, ...] = ()

    @property
    def n_coeffs(self) -> int:
        return len(self.coeff_names)

    @property
    def param_names(self) -> tuple[str, ...]:
        """The full intrinsic vector: ``fx fy cx cy skew`` then the coefficients."""
        return INTRINSIC_K_NAMES + self.coeff_names

    def index(self, name: str) -> int:
        """Position of ``name`` in :attr:`param_names` (a ``LensError`` naming the model if absent)."""
        try:
            return self.param_names.index(name)
        except ValueError:
            raise LensError(f"lens model {self.name} has no parameter {name!r}; it has {list(self.param_names)}") from None

    def check_coeffs(self, coeffs, where: str = "camera.dist") -> tuple[float, ...]:
        """The coefficients as floats, or a :class:`LensError` naming ``where``, the model and its length."""
        values = list(coeffs) if isinstance(coeffs, (list, tuple, np.ndarray)) else None
        if (values is None or len(values) != self.n_coeffs
                or any(isinstance(c, bool) or not isinstance(c, (int, float, np.integer, np.floating)) for c in values)
                or not all(math.isfinite(float(c)) for c in values)):
            text = repr(list(coeffs) if isinstance(coeffs, (tuple, np.ndarray)) else coeffs)
            text = text if len(text) <= 120 else text[:117] + "..."
            raise LensError(f"{where} must be {self.n_coeffs} finite numbers {list(self.coeff_names)} for lens model "
                            f"{self.name}, got {text}")
        return tuple(float(c) for c in values)

    # -- numpy -------------------------------------------------------------------------------
    def distort(self, xy_n: np.ndarray, coeffs, jacobian: bool = False):
        """Distort normalised coordinates ``(X / Z, Y / Z)``.

        Parameters
        ----------
        xy_n : (..., 2) ndarray
        coeffs : (n_coeffs,) array_like

        Returns
        -------
        xy_d : (..., 2) ndarray
        d_xyd_d_xyn : (..., 2, 2) ndarray
            Only with ``jacobian``.
        d_xyd_d_coeffs : (..., 2, n_coeffs) ndarray
            Only with ``jacobian``.
        """
        xy_n = np.asarray(xy_n, dtype=float)
        out = self.components(xy_n[..., 0], xy_n[..., 1], coeffs, jacobian)
        xy_d = np.stack(out[:2], axis=-1)
        if not jacobian:
            return xy_d
        J = np.stack(out[2], axis=-1).reshape(xy_n.shape[:-1] + (2, 2))
        n = self.n_coeffs
        Jd = np.empty(xy_n.shape[:-1] + (2, n))
        for i, d in enumerate(out[3]):
            Jd[..., i // n, i % n] = d
        return xy_d, J, Jd

    def project(self, P_cam: np.ndarray, coeffs) -> np.ndarray:
        """Rays in the camera frame ``(..., 3)`` -> distorted normalised coordinates ``(..., 2)``.

        The pinhole family divides by ``Z`` (points behind the camera give
        meaningless numbers: callers check ``Z > 0``); the fisheye uses the
        ray's angle, exact at any angle.
        """
        P_cam = np.asarray(P_cam, dtype=float)
        if self.family == "pinhole":
            return self.distort(P_cam[..., :2] / P_cam[..., 2:3], coeffs)
        k = np.asarray(coeffs, dtype=float).ravel().tolist()
        rho = np.hypot(P_cam[..., 0], P_cam[..., 1])
        theta = np.arctan2(rho, P_cam[..., 2])
        td, _ = fisheye_theta_d(theta, k)
        small = rho < 1e-300
        scale = np.where(small, 0.0, td / np.where(small, 1.0, rho))
        return P_cam[..., :2] * scale[..., None]

    def project_jacobian(self, P_cam: np.ndarray, coeffs):
        """:meth:`project` and its analytic derivatives with respect to the ray and to the coefficients.

        The pinhole family chains :meth:`distort` through ``x = X / Z`` (``Z > 0``);
        the fisheye differentiates its angle formula in 3-D (valid at any angle off the axis).

        Returns
        -------
        xy_d : (N, 2) ndarray
        d_xyd_d_P : (N, 2, 3) ndarray
        d_xyd_d_coeffs : (N, 2, n_coeffs) ndarray
        """
        P = np.asarray(P_cam, dtype=float).reshape(-1, 3)
        if self.family == "pinhole":
            inv_z = 1.0 / P[:, 2]
            xn = P[:, :2] * inv_z[:, None]
            xy_d, Jn, Jc = self.distort(xn, coeffs, jacobian=True)
            dxn_dP = np.zeros((len(P), 2, 3))
            dxn_dP[:, 0, 0] = dxn_dP[:, 1, 1] = inv_z
            dxn_dP[:, :, 2] = -xn * inv_z[:, None]
            return xy_d, Jn @ dxn_dP, Jc
        k = np.asarray(coeffs, dtype=float).ravel().tolist()
        X, Y, Z = P.T
        rho2 = X * X + Y * Y
        rho = np.sqrt(rho2)
        n2 = rho2 + Z * Z
        theta = np.arctan2(rho, Z)
        td, d_td = fisheye_theta_d(theta, k)
        small = rho < 1e-12 * np.sqrt(n2)
        rs = np.where(small, 1.0, rho)
        ux, uy = np.where(small, 0.0, X / rs), np.where(small, 0.0, Y / rs)  # the ray's direction in the image
        xy_d = np.stack([td * ux, td * uy], axis=1)
        # d theta / d (X, Y, Z) = (Z X / rho, Z Y / rho, -rho) / |P|^2; d (X / rho) / dX = Y^2 / rho^3, ...
        dth = np.stack([Z * ux, Z * uy, -rho], axis=1) / n2[:, None]
        J = np.empty((len(P), 2, 3))
        s = np.where(small, 0.0, td / rs)  # theta_d / rho
        J[:, 0, :] = (d_td * ux)[:, None] * dth
        J[:, 1, :] = (d_td * uy)[:, None] * dth
        J[:, 0, 0] += s * uy * uy
        J[:, 0, 1] -= s * ux * uy
        J[:, 1, 0] -= s * ux * uy
        J[:, 1, 1] += s * ux * ux
        if np.any(small):  # on the axis: theta_d ~ theta ~ (X, Y) / Z
            J[small] = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]) / np.maximum(Z[small], 1e-300)[:, None, None]
        t3 = theta ** 3
        t2 = theta * theta
        powers = np.stack([t3, t3 * t2, t3 * t2 * t2, t3 * t2 * t2 * t2], axis=1)
        Jc = np.stack([ux[:, None] * powers, uy[:, None] * powers], axis=1)
        return xy_d, J, Jc

    def undistort(self, xy_d: np.ndarray, coeffs, max_iter: int = 50, tol: float = 1e-14):
        """Invert :meth:`distort`: the normalised ``(X / Z, Y / Z)`` of distorted coordinates.

        Returns
        -------
        xy_n : (..., 2) ndarray
            NaN where the inversion failed or the ray is not in front (``Z <= 0``).
        ok : (...,) bool ndarray
            True inside the one-to-one region, converged to ``1e-12``.
        """
        if self.family == "angle":
            P, ok = self.unproject(xy_d, coeffs)
            front = ok & (P[..., 2] > 1e-12)
            with np.errstate(divide="ignore", invalid="ignore"):
                xy = P[..., :2] / P[..., 2:3]
            return np.where(front[..., None], xy, np.nan), front
        return _newton_undistort(self, xy_d, coeffs, max_iter, tol)

    def unproject(self, xy_d: np.ndarray, coeffs):
        """Distorted normalised coordinates ``(..., 2)`` -> unit rays ``(..., 3)`` and where they are valid."""
        xy_d = np.asarray(xy_d, dtype=float)
        if self.family == "pinhole":
            xy, ok = self.undistort(xy_d, coeffs)
            P = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
            return P / np.linalg.norm(P, axis=-1, keepdims=True), ok
        k = np.asarray(coeffs, dtype=float).ravel().tolist()
        X, Y, Z, theta, slope = fisheye_unproject_xp(xy_d[..., 0], xy_d[..., 1], k, steps=30)
        rd = np.hypot(xy_d[..., 0], xy_d[..., 1])
        td, _ = fisheye_theta_d(theta, k)
        ok = (np.abs(td - rd) < 1e-12) & (theta >= 0) & (theta < self.field_radius(coeffs)) & (slope > 0)
        P = np.stack([X, Y, Z], axis=-1)
        return np.where(ok[..., None], P, np.nan), ok

    def field_radius(self, coeffs) -> float:
        """How far the model is one-to-one: a normalised radius (pinhole family) or an angle (fisheye, radians).

        Pinhole family: the first stationary point of ``r -> r radial(r)`` (tangential and
        prism terms are checked by the sign of the Jacobian determinant), at most
        :data:`R_LIMIT`. Fisheye: the first stationary point of ``theta_d(theta)``, at most pi.
        """
        return _field_radius(self.name, tuple(np.asarray(coeffs, dtype=float).ravel().tolist()))

    def half_fov_rad(self, coeffs) -> float:
        """The largest angle from the optical axis the model covers one-to-one, radians."""
        r = self.field_radius(coeffs)
        return r if self.family == "angle" else math.atan(r)


def _newton_undistort(lens: LensModel, xy_d, coeffs, max_iter: int, tol: float):
    """Newton's method on :meth:`LensModel.distort` (damped to steps of 0.5), for the pinhole family."""
    xy_d = np.asarray(xy_d, dtype=float)
    coeffs = np.asarray(coeffs, dtype=float)
    xy = xy_d.copy()
    for _ in range(max_iter):
        f, J, _ = lens.distort(xy, coeffs, jacobian=True)
        res = f - xy_d
        det = J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]
        det = np.where(np.abs(det) < 1e-300, 1e-300, det)
        dx = (J[..., 1, 1] * res[..., 0] - J[..., 0, 1] * res[..., 1]) / det
        dy = (-J[..., 1, 0] * res[..., 0] + J[..., 0, 0] * res[..., 1]) / det
        step = np.stack([dx, dy], axis=-1)
        # Damp steps that would jump far (keeps Newton inside the basin).
        norm = np.linalg.norm(step, axis=-1, keepdims=True)
        step = np.where(norm > 0.5, step * (0.5 / np.maximum(norm, 1e-300)), step)
        xy = xy - step
        if np.all(np.abs(step) < tol):
            break
    f, J, _ = lens.distort(xy, coeffs, jacobian=True)
    det = J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]
    r = np.linalg.norm(xy, axis=-1)
    ok = (np.linalg.norm(f - xy_d, axis=-1) < 1e-12) & (det > 0) & (r < lens.field_radius(coeffs))
    xy = np.where(ok[..., None], xy, np.nan)
    return xy, ok


def _first_stationary(poly_coeffs_high_first, limit: float) -> float:
    """Smallest positive real root of a polynomial in ``s`` (sqrt of it returned), or ``limit``."""
    c = np.trim_zeros(np.asarray(poly_coeffs_high_first, dtype=float), "f")
    roots = np.roots(c) if c.size > 1 else np.array([])
    real = [z.real for z in np.atleast_1d(roots) if abs(z.imag) < 1e-12 and z.real > 0]
    return float(min(math.sqrt(min(real)), limit)) if real else float(limit)


def _field_radius(name: str, c: tuple[float, ...]) -> float:
    if name == "brown_conrady":
        k1, k2, _, _, k3 = c
        # d/dr [r + k1 r^3 + k2 r^5 + k3 r^7] = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3, s = r^2
        if not (k1 or k2 or k3):
            return R_LIMIT
        return _first_stationary([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0], R_LIMIT)
    if name == "fisheye":
        k1, k2, k3, k4 = c
        # d theta_d / d theta = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3 + 9 k4 s^4, s = theta^2
        return _first_stationary([9.0 * k4, 7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0], math.pi)
    # rational / thin prism: d/dr [r N(s) / D(s)] = 0  <=>  D (N + 2 s N') - 2 s N D' = 0, s = r^2
    k1, k2, _, _, k3, k4, k5, k6 = c[:8]
    N = np.polynomial.Polynomial([1.0, k1, k2, k3])
    D = np.polynomial.Polynomial([1.0, k4, k5, k6])
    s = np.polynomial.Polynomial([0.0, 1.0])
    g = D * (N + 2.0 * s * N.deriv()) - 2.0 * s * N * D.deriv()
    limit = R_LIMIT
    den_roots = [z.real for z in D.roots() if abs(z.imag) < 1e-12 and z.real > 0]
    if den_roots:  # the radial factor has a pole there
        limit = min(limit, math.sqrt(min(den_roots)))
    return _first_stationary(g.coef[::-1], limit)


_U = "1"
_K3 = ("k1", "k2", "k3")
_K6 = ("k1", "k2", "k3", "k4", "k5", "k6")
_P = ("p1", "p2")
LENSES: dict[str, LensModel] = {
    m.name: m for m in (
        LensModel("brown_conrady", ("k1", "k2", "p1", "p2", "k3"), (_U,) * 5, "pinhole",
                  "default 5-term model", brown_conrady_components, _K3, _P),
        LensModel("rational", ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"), (_U,) * 8, "pinhole",
                  "CALIB_RATIONAL_MODEL", _opencv_components(8), _K6, _P),
        LensModel("thin_prism", ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4"), (_U,) * 12,
                  "pinhole", "CALIB_RATIONAL_MODEL | CALIB_THIN_PRISM_MODEL", _opencv_components(12), _K6, _P,
                  ("s1", "s2", "s3", "s4")),
        LensModel("fisheye", ("k1", "k2", "k3", "k4"), (_U,) * 4, "angle", "cv2.fisheye", _fisheye_components,
                  ("k1", "k2", "k3", "k4")),
    )
}

#: The default model (every camera without a ``model`` key).
DEFAULT = "brown_conrady"


def get(name: str, where: str = "camera.model") -> LensModel:
    """The lens model called ``name``, or a :class:`LensError` naming ``where`` and the known models."""
    if not isinstance(name, str) or name not in LENSES:
        raise LensError(f"{where} must be one of {sorted(LENSES)}, got {name!r}")
    return LENSES[name]


def for_length(n: int) -> LensModel:
    """The model with ``n`` coefficients (each model has its own count: 5, 8, 12, 4)."""
    for lens in LENSES.values():
        if lens.n_coeffs == n:
            return lens
    raise LensError(f"no lens model has {n} coefficients; "
                    + ", ".join(f"{m.name} has {m.n_coeffs}" for m in LENSES.values()))


def param_names(name: str = DEFAULT) -> tuple[str, ...]:
    """The full intrinsic vector of a model: ``fx fy cx cy skew`` then its coefficients."""
    return get(name).param_names
