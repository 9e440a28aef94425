"""Correlated pixel noise: a 2-D autoregressive whitening filter of the weighted residuals.

A camera's pixels are not independent: demosaicing interpolates each colour
from its neighbours, denoising and sharpening filter the image, and JPEG
quantises 8 x 8 blocks of its spectrum. On OpenCV's sample webcam the
residuals of neighbouring pixels correlate by 0.72-0.78 (and by 0.5 four pixels
apart), so a fit that takes the pixels as independent weighs the same noise
many times: its estimate is not the efficient one, and its standard
deviations are several times too small.

The residual field ``e`` (each pixel divided by its noise model's sigma) is
modelled as a stationary autoregression on a non-symmetric half-plane (the
pixels before it in raster order, :data:`SUPPORT`)::

    e(y, x) = sum_k a_k e(y - dy_k, x - dx_k) + s w(y, x),   w white, unit variance

so that ``r = (e - sum_k a_k e_k) / s`` is white: generalised least squares is
ordinary least squares on ``r``, and the same filter applied to the
Jacobian's rows (it is linear: ``dr/dtheta = (de/dtheta - sum_k a_k
de_k/dtheta) / s``). A half-plane support makes the filter the prediction
error of a causal predictor, whose output is white for any stationary field
with a spectral density bounded away from 0 as the order grows. With order 2
(12 coefficients) the webcam's residuals come out within 0.05 of 0 at every
lag the result reports (``tests/test_tone.py``; ``tests/test_whiten.py``
recovers and whitens a known autoregression); lower orders were not tried.
Only pixels whose whole support lies in the view's mask are whitened and used.
The coefficients are fitted by least squares to the residuals of every view at
once (:func:`fit_whitening`). :func:`residual_correlation` measures how far a
fit's residuals are from independent, whitened or not.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

#: The non-symmetric half-plane of order 2: (dy, dx) of the earlier pixels each residual is predicted from.
SUPPORT = ((0, 1), (0, 2)) + tuple((dy, dx) for dy in (1, 2) for dx in (-2, -1, 0, 1, 2))


@dataclasses.dataclass(frozen=True)
class Whitening:
    """The fitted filter: ``r = (e - sum_k coeffs[k] e[offset_k]) / scale``.

    Attributes
    ----------
    offsets : tuple of (dy, dx)
        :data:`SUPPORT` (pixels, rows and columns before the pixel).
    coeffs : (K,) ndarray
    scale : float
        The prediction error's standard deviation in units of the residuals' (``s`` above).
    """

    offsets: tuple
    coeffs: np.ndarray
    scale: float


class ViewFilter:
    """A :class:`Whitening` on one view's masked pixels: gathers, no image.

    ``apply(x)`` takes values at the mask's pixels (N,) or (N, P), in the mask's row-major order, and
    returns the whitened values at the pixels whose support lies in the mask (``valid``, (N,) bool).
    """

    def __init__(self, mask: np.ndarray, whitening: Whitening):
        self.whitening = whitening
        index = np.full(mask.shape, -1, dtype=np.int64)
        index[mask] = np.arange(int(mask.sum()))
        H, W = mask.shape
        rows, cols = np.nonzero(mask)
        ok = np.ones(rows.size, bool)
        nbr = []
        for dy, dx in whitening.offsets:
            r, c = rows - dy, cols - dx
            inside = (r >= 0) & (c >= 0) & (c < W)
            j = np.full(rows.size, -1, dtype=np.int64)
            j[inside] = index[r[inside], c[inside]]
            ok &= j >= 0
            nbr.append(j)
        self.valid = ok
        self._self = np.flatnonzero(ok)
        self._nbr = [j[ok] for j in nbr]
        # the filter as a sparse (n_valid, N) matrix: one product instead of a gather per term
        import scipy.sparse  # noqa: PLC0415 (a dependency; loaded only when the fit whitens)

        K = len(whitening.offsets)
        n = self._self.size
        cols = np.stack([self._self] + self._nbr, axis=1)  # (n, 1 + K)
        vals = np.broadcast_to(np.r_[1.0, -np.asarray(whitening.coeffs, float)] / whitening.scale, (n, 1 + K))
        self._F = scipy.sparse.csr_matrix((vals.ravel(), cols.ravel(), np.arange(0, n * (1 + K) + 1, 1 + K)),
                                          shape=(n, rows.size))

    @property
    def n(self) -> int:
        return int(self._self.size)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """(N,) or (N, P) values at the mask's pixels -> (n, ...) whitened at the valid ones."""
        return self._F @ x


def fit_whitening(masks: list, residuals: list, offsets=SUPPORT) -> Whitening:
    """The least-squares predictor of each residual from its support, over every view's valid pixels.

    Parameters
    ----------
    masks : list of (H_v, W_v) bool ndarray
    residuals : list of (N_v,) ndarray
        Each view's weighted residuals at its mask's pixels (row-major order).

    Returns
    -------
    Whitening
        ``scale`` is the RMS prediction error over the RMS residual.

    Raises
    ------
    ValueError
        Fewer valid pixels than ten times the coefficients.
    """
    ident = Whitening(tuple(offsets), np.zeros(len(offsets)), 1.0)
    A, b = [], []
    for m, e in zip(masks, residuals):
        f = ViewFilter(m, ident)
        b.append(e[f._self])
        A.append(np.stack([e[j] for j in f._nbr], axis=1))
    A, b = np.concatenate(A), np.concatenate(b)
    if len(b) < 10 * len(offsets):
        raise ValueError(f"only {len(b)} pixels have their whole support in the masks (at least {10 * len(offsets)})")
    a = np.linalg.lstsq(A, b, rcond=None)[0]
    err = b - A @ a
    return Whitening(tuple(offsets), a, float(np.sqrt(np.mean(err * err) / np.mean(b * b))))


#: Pixel offsets (rows, columns) at which the residuals' correlation is reported (:func:`residual_correlation`).
CORRELATION_LAGS = ((0, 1), (1, 0), (0, 2), (2, 0), (0, 4), (4, 0))

def residual_correlation(masks: list, residuals: list) -> dict:
    """The residuals' correlation between pixels ``lag`` apart, pooled over the views' masks (each about its mean).

    The model's standard deviations treat the pixels as independent: a demosaiced, denoised or
    JPEG-compressed image is not (OpenCV's left webcam: 0.72-0.78 at one pixel, 0.48-0.52 at four).

    Parameters
    ----------
    masks : list of (H_v, W_v) bool ndarray
    residuals : list of (N_v,) ndarray
        Each view's residuals at its mask's pixels (row-major); NaN where there is none.

    Returns
    -------
    dict
        ``"dy,dx"`` -> correlation coefficient, for each lag of :data:`CORRELATION_LAGS` (NaN without pairs).
    """
    acc = {lag: [0, 0.0, 0.0, 0.0, 0.0, 0.0] for lag in CORRELATION_LAGS}  # n, sums of a, b, ab, a^2, b^2
    for mask, values in zip(masks, residuals):
        e = np.full(mask.shape, np.nan)
        e[mask] = values - np.nanmean(values)  # about each view's own mean: a view's offset is not a correlation
        H, W = e.shape
        for dy, dx in CORRELATION_LAGS:
            a, b = e[:H - dy, :W - dx], e[dy:, dx:]
            ok = np.isfinite(a) & np.isfinite(b)
            a, b = a[ok], b[ok]
            t = acc[(dy, dx)]
            t[0] += a.size
            t[1] += a.sum()
            t[2] += b.sum()
            t[3] += float(a @ b)
            t[4] += float(a @ a)
            t[5] += float(b @ b)
    out = {}
    for (dy, dx), (n, sa, sb, sab, saa, sbb) in acc.items():
        if n < 2:
            out[f"{dy},{dx}"] = float("nan")
            continue
        cov = sab / n - sa * sb / n**2
        out[f"{dy},{dx}"] = float(cov / math.sqrt(max((saa / n - (sa / n) ** 2) * (sbb / n - (sb / n) ** 2), 1e-300)))
    return out
