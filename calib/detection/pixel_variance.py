"""Per-pixel variance of the observed linear intensities: the weights of the photometric fit.

Two sources:

:class:`SensorVariance`
    A known sensor (a dataset's ``[sensor]`` spec, :mod:`renderer.noise`): with
    ``y`` the expected linear value as a fraction of the full well ``F``
    (electrons) and read noise ``sigma_r`` (electrons),

        var(y) = (F y + sigma_r^2) / F^2  +  var_quantisation(y)

    (Poisson shot noise in electrons, Gaussian read noise, then the rounding
    of the sRGB codes, :meth:`calib.detection.linear_images.LinearImage.quantisation_variance`).
:class:`AffineVariance`
    No spec (a folder of a user's images): ``var(y) = a + b y + var_quantisation(y)``,
    the same form, with ``a`` (read noise) and ``b`` (gain) fitted to the
    residuals of a first fit (:func:`fit_affine_variance`), or given.

Quantisation is evaluated at the observed codes (where the rounding happened).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calib.errors import PhotometricError


@dataclasses.dataclass(frozen=True)
class AffineVariance:
    """``var(y) = read_var + gain * max(y, 0)`` (linear units^2), plus quantisation added by the caller.

    Attributes
    ----------
    read_var : float
        Signal-independent variance, linear units^2.
    gain : float
        Variance per unit of signal (shot noise: ``1 / full_well_e``), linear units.
    source : str
        Where the numbers came from (``"sensor spec"``, ``"fitted to residuals"``, ``"given"``).
    """

    read_var: float
    gain: float
    source: str = "given"

    def __call__(self, y: np.ndarray) -> np.ndarray:
        return self.read_var + self.gain * np.maximum(np.asarray(y, float), 0.0)


def sensor_variance(sensor) -> AffineVariance:
    """:class:`AffineVariance` of a :class:`scenes.spec.SensorSpec` (zero noise: a tiny floor, see below).

    With ``sensor.noise = false`` the images are exact up to quantisation; the
    floor ``1e-12`` keeps the weights finite for float images.
    """
    if not sensor.noise:
        return AffineVariance(1e-12, 0.0, "sensor spec (noise off)")
    fw = float(sensor.full_well_e)
    return AffineVariance(float(sensor.read_noise_e) ** 2 / fw**2, 1.0 / fw, "sensor spec")


def fit_affine_variance(model_y: np.ndarray, residual: np.ndarray, quant_var: np.ndarray, flat: np.ndarray) -> AffineVariance:
    """Fit ``a + b y`` to the squared residuals of flat pixels (inside squares, away from edges).

    Parameters
    ----------
    model_y, residual, quant_var : (N,) ndarray
        Predicted value, observed minus predicted, and quantisation variance per pixel (linear units).
    flat : (N,) bool ndarray
        Pixels where the model is flat (no edge nearby), so that a residual is noise and not a misfit of an edge.

    Returns
    -------
    AffineVariance
        Least squares of ``r^2 - q = a + b y`` over the flat pixels, with ``a, b >= 0``
        (a negative estimate is set to 0 and the other refitted).

    Raises
    ------
    PhotometricError
        Too few flat pixels to fit from.
    """
    y = np.asarray(model_y, float)[flat]
    r2 = np.asarray(residual, float)[flat] ** 2 - np.broadcast_to(quant_var, np.shape(flat))[flat]
    if len(y) < 50:
        raise PhotometricError(f"only {len(y)} pixels away from the squares' edges: too few to fit a noise model")
    A = np.stack([np.ones_like(y), y], axis=1)
    a, b = np.linalg.lstsq(A, r2, rcond=None)[0]
    if b < 0:
        a, b = max(float(np.mean(r2)), 0.0), 0.0
    elif a < 0:
        a, b = 0.0, max(float(np.sum(y * r2) / np.sum(y * y)), 0.0)
    floor = 1e-12
    return AffineVariance(max(float(a), floor), float(b), "fitted to residuals")
