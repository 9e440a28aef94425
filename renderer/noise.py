"""Sensor simulation on the linear render: exposure, shot and read noise, sRGB encoding, quantisation.

A monochrome sensor (the scene is achromatic, the render's three channels are
equal; their mean is taken). Per pixel, in electrons::

    mean_e   = exposure * full_well_e * L          (L: linear render, 1.0 = exposure of the well)
    signal_e = Poisson(mean_e) + Normal(0, read_noise_e)     (only when noise is on)
    y        = clip(signal_e / full_well_e, 0, 1)            (linear, fraction of the well)
    code     = round(cctf_encoding_sRGB(y) * (2**bits - 1))  (colour-science's sRGB curve)

The generator comes from the caller (``scenes.spec.rng_for(seed, "noise", view)``),
so the same spec gives the same images, bit for bit.
"""

from __future__ import annotations

import numpy as np

from scenes.errors import InputError

#: The largest mean numpy's Poisson generator draws from (``numpy.random._common.POISSON_LAM_MAX``:
#: int64 max - 10 sqrt(int64 max), about 9.2e18 electrons); beyond it ``rng.poisson`` raises
#: "lam value too large".
POISSON_LAM_MAX = float(np.iinfo(np.int64).max - np.sqrt(np.iinfo(np.int64).max) * 10)


def to_mono(linear: np.ndarray) -> np.ndarray:
    """(H, W) float64 linear image from an (H, W) or (H, W, C) render (mean of the channels)."""
    linear = np.asarray(linear, dtype=np.float64)
    if linear.ndim == 3:
        linear = linear.mean(axis=2)
    if linear.ndim != 2:
        raise InputError(f"a render must be (H, W) or (H, W, C), got shape {linear.shape}")
    return linear


def expose(linear: np.ndarray, sensor, rng: np.random.Generator | None) -> np.ndarray:
    """Linear signal after exposure and noise, as a fraction of the full well, clipped to [0, 1].

    Parameters
    ----------
    linear : (H, W) or (H, W, C) ndarray
        Linear render (radiance).
    sensor : scenes.spec.SensorSpec
        ``noise``, ``exposure``, ``full_well_e``, ``read_noise_e``.
    rng : numpy.random.Generator or None
        Needed when ``sensor.noise`` is true.

    Returns
    -------
    y : (H, W) float64 ndarray, in [0, 1]
    """
    mean_e = to_mono(linear) * float(sensor.exposure) * float(sensor.full_well_e)
    mean_e = np.maximum(mean_e, 0.0)
    if sensor.noise:
        if rng is None:
            raise ValueError("sensor noise needs a generator")
        peak = float(mean_e.max()) if mean_e.size else 0.0
        if not peak <= POISSON_LAM_MAX:
            raise InputError(
                f"sensor.exposure x sensor.full_well_e x the brightest pixel is {peak:.3g} electrons, more than the "
                f"shot noise model can draw ({POISSON_LAM_MAX:.3g}); lower sensor.exposure or sensor.full_well_e"
            )
        signal_e = rng.poisson(mean_e).astype(np.float64)
        if sensor.read_noise_e > 0:
            signal_e += rng.normal(0.0, float(sensor.read_noise_e), size=mean_e.shape)
    else:
        signal_e = mean_e
    return np.clip(signal_e / float(sensor.full_well_e), 0.0, 1.0)


def encode_srgb(y: np.ndarray, bits: int) -> np.ndarray:
    """sRGB-encode a linear image in [0, 1] (colour-science) and quantise it.

    Returns
    -------
    code : (H, W) uint8 (``bits = 8``) or uint16 (``bits = 16``) ndarray
    """
    import colour

    if bits not in (8, 16):
        raise InputError(f"sensor.bits must be 8 or 16, got {bits}")
    encoded = np.asarray(colour.cctf_encoding(np.clip(y, 0.0, 1.0), function="sRGB"), dtype=np.float64)
    full = (1 << bits) - 1
    code = np.rint(np.clip(encoded, 0.0, 1.0) * full)
    return code.astype(np.uint8 if bits == 8 else np.uint16)


def simulate(linear: np.ndarray, sensor, rng: np.random.Generator | None) -> np.ndarray:
    """The image a camera would store: :func:`expose` then :func:`encode_srgb` at ``sensor.bits``."""
    return encode_srgb(expose(linear, sensor, rng), int(sensor.bits))


def srgb_slope(y: np.ndarray) -> np.ndarray:
    """Derivative of the sRGB encoding (IEC 61966-2-1, colour-science's curve) at linear ``y`` in [0, 1]."""
    y = np.clip(np.asarray(y, dtype=np.float64), 0.0, 1.0)
    with np.errstate(divide="ignore"):
        power = (1.055 / 2.4) * np.power(np.maximum(y, 1e-12), 1.0 / 2.4 - 1.0)
    return np.where(y <= 0.0031308, 12.92, power)


def linear_variance(linear: np.ndarray, sensor) -> np.ndarray:
    """Variance of a stored pixel value, expressed in the units of the linear render.

    The chain (:func:`simulate`): ``y = (Poisson(g L) + Normal(0, r)) / F`` with
    ``g = exposure F`` electrons per unit radiance ``L``, full well ``F`` and read
    noise ``r`` electrons; ``code = round(q * srgb(y))``, ``q = 2**bits - 1``.
    To first order (delta method, no clipping)::

        Var(y)    = (g L + r^2) / F^2
        Var(code) = (q srgb'(y))^2 Var(y) + 1/12          (uniform quantisation)
        d code / d L = q srgb'(y) exposure

    so the variance of the stored value in radiance units, the Fisher weight
    of a pixel whose mean moves by ``dL``, is::

        Var_L = Var(code) / (q srgb'(y) exposure)^2
              = (g L + r^2) / (exposure F)^2 + 1 / (12 (q srgb'(y) exposure)^2)

    Parameters
    ----------
    linear : (H, W) or (H, W, C) ndarray
        Noise-free linear render.
    sensor : scenes.spec.SensorSpec

    Returns
    -------
    (H, W) float64 ndarray, radiance^2
        With ``sensor.noise`` false only the quantisation term remains.
    """
    L = np.maximum(to_mono(linear), 0.0)
    full = float(sensor.full_well_e)
    exposure = float(sensor.exposure)
    y = np.clip(L * exposure, 0.0, 1.0)
    slope = ((1 << int(sensor.bits)) - 1) * srgb_slope(y) * exposure
    var = 1.0 / (12.0 * slope**2)
    if sensor.noise:
        var = var + (exposure * full * L + float(sensor.read_noise_e) ** 2) / (exposure * full) ** 2
    return var


def code_variance(linear: np.ndarray, sensor) -> np.ndarray:
    """Variance of the stored codes (:func:`simulate`), code units: :func:`linear_variance` times the slope squared."""
    L = np.maximum(to_mono(linear), 0.0)
    exposure = float(sensor.exposure)
    y = np.clip(L * exposure, 0.0, 1.0)
    slope = ((1 << int(sensor.bits)) - 1) * srgb_slope(y) * exposure
    return linear_variance(linear, sensor) * slope**2
