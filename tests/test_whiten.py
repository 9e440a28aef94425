"""The whitening filter of correlated pixel noise (calib.photometric.whiten)."""

from __future__ import annotations

import numpy as np
import pytest

from calib.photometric.whiten import SUPPORT, ViewFilter, Whitening, fit_whitening

#: A stable autoregression on the half-plane (sum of |a| < 1): e = 0.5 e(0,1) + 0.4 e(1,0) - 0.2 e(1,1) + 0.7 w.
TRUE = {(0, 1): 0.5, (1, 0): 0.4, (1, 1): -0.2}
INNOVATION = 0.7


def _ar_field(shape, rng):
    H, W = shape
    w = rng.normal(size=(H + 40, W + 40))
    e = np.zeros_like(w)
    for y in range(2, e.shape[0]):  # raster order: every term of the support is computed before the pixel
        row = INNOVATION * w[y] + TRUE[(1, 0)] * e[y - 1]
        row[1:] += TRUE[(1, 1)] * e[y - 1, :-1]
        for x in range(e.shape[1]):
            e[y, x] = row[x] + (TRUE[(0, 1)] * e[y, x - 1] if x else 0.0)
    return e[40:, 40:]  # past the start-up


def _mask(shape):
    m = np.ones(shape, bool)
    m[30:50, 40:80] = False  # a hole
    return m


def test_fit_recovers_an_autoregression_and_whitens_it():
    rng = np.random.default_rng(11)
    fields = [_ar_field((100, 140), rng) for _ in range(3)]
    masks = [_mask(f.shape) for f in fields]
    w = fit_whitening(masks, [f[m] for f, m in zip(fields, masks)])
    n = sum(ViewFilter(m, w).n for m in masks)
    want = np.array([TRUE.get(o, 0.0) for o in SUPPORT])
    # least squares on n pixels: each coefficient's std is the innovation's over the field's std (0.8) over
    # sqrt(n), times at most 2 for the regressors' correlation: 1.6 / sqrt(n); measured over 4 seeds, the
    # largest of the 12 errors is 1.1-2.4 / sqrt(n). The bound is 5 of those stds.
    assert np.all(np.abs(w.coeffs - want) < 8 / np.sqrt(n)), (w.coeffs.round(3), want)
    assert abs(w.scale - INNOVATION / np.std(np.concatenate([f[m] for f, m in zip(fields, masks)]))) < 0.02
    # the whitened field is white: its pixels' correlation at every lag within 4 / sqrt(n) of 0
    from calib.photometric.whiten import residual_correlation

    white = []
    for f, m in zip(fields, masks):
        vf = ViewFilter(m, w)
        r = np.full(int(m.sum()), np.nan)
        r[vf.valid] = vf.apply(f[m])
        white.append(r)
    before = residual_correlation(masks, [f[m] for f, m in zip(fields, masks)])
    after = residual_correlation(masks, white)
    assert before["0,1"] > 0.5 and before["1,0"] > 0.4
    assert all(abs(v) < 4 / np.sqrt(n) for v in after.values()), after


def test_filter_is_the_formula_on_pixels_whose_support_is_in_the_mask():
    rng = np.random.default_rng(2)
    mask = _mask((20, 30))
    coeffs = rng.normal(size=len(SUPPORT))
    w = Whitening(SUPPORT, coeffs, 0.5)
    f = ViewFilter(mask, w)
    x = rng.normal(size=(int(mask.sum()), 3))
    grid = np.full(mask.shape + (3,), np.nan)
    grid[mask] = x
    got = f.apply(x)
    rows, cols = np.nonzero(mask)
    k = 0
    for i, (r, c) in enumerate(zip(rows, cols)):
        inside = [0 <= r - dy and 0 <= c - dx < mask.shape[1] and mask[r - dy, c - dx] for dy, dx in SUPPORT]
        assert f.valid[i] == all(inside)
        if f.valid[i]:
            want = (grid[r, c] - sum(a * grid[r - dy, c - dx] for a, (dy, dx) in zip(coeffs, SUPPORT))) / 0.5
            assert np.allclose(got[k], want)
            k += 1
    assert k == f.n == got.shape[0]
    # linear: the Jacobian's columns are filtered as the residuals are
    assert np.allclose(f.apply(x @ np.array([1.0, -2.0, 0.5])), got @ np.array([1.0, -2.0, 0.5]))


def test_too_few_pixels_is_refused():
    m = np.zeros((5, 5), bool)
    m[2:, 2:] = True
    with pytest.raises(ValueError, match="whole support"):
        fit_whitening([m], [np.zeros(int(m.sum()))])
