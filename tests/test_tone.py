"""A view's tone curve (calib.photometric.model.tone_curve) and clipped pixels: the photographs' response.

A camera's codes are its own response to light, not the sRGB curve the images
are decoded with (OpenCV's sample webcam writes nearly linear codes); the
photometric fit takes each view's response over its range to second order.
The recovery test draws its images with the independent renderer
(benchmarks/independent_render.py) and encodes them with a response the
calibrator does not know: linear codes, which the sRGB decoding turns into
about the 2.4th power of the light.
"""

from __future__ import annotations


import numpy as np
import pytest

from calib.detection.linear_images import CLIP_CODES, decode
from calib.photometric.model import (TONE_RISE_RANGE, level_jacobian, predict, tone_curve, tone_jacobian, tone_rises,
                                     tone_terms)


def test_tone_curve_keeps_the_levels_and_its_derivatives_are_exact():
    R = np.linspace(0.0, 1.0, 2001)
    rng = np.random.default_rng(3)
    basis = np.stack([np.ones_like(R), rng.uniform(-1, 1, R.size), rng.uniform(-1, 1, R.size)], axis=1)
    h = 1e-6
    for n in (1, 2):
        for _ in range(20):
            kappa = rng.normal(0.0, 0.6, n)
            T, dT = tone_curve(R, kappa)
            assert T[0] == 0.0 and abs(T[-1] - 1.0) < 1e-15  # black and white keep their meaning
            fd = (tone_curve(R + h, kappa)[0] - tone_curve(R - h, kappa)[0]) / (2 * h)
            assert np.allclose(dT, fd, atol=1e-7)
            levels = rng.normal(0.0, 0.3, 6) + np.r_[0.05, 0, 0, 0.8, 0, 0]
            # d predict / d kappa and d predict / d levels, against central differences
            fd_k = np.stack([(predict(R, levels, basis, kappa + h * e) - predict(R, levels, basis, kappa - h * e)) / (2 * h)
                             for e in np.eye(n)], axis=1)
            assert np.allclose(tone_jacobian(R, levels, basis, n), fd_k, atol=1e-7)
            fd_l = np.stack([(predict(R, levels + h * e, basis, kappa) - predict(R, levels - h * e, basis, kappa)) / (2 * h)
                             for e in np.eye(6)], axis=1)
            assert np.allclose(level_jacobian(R, basis, kappa), fd_l, atol=1e-7)
    # no terms: the identity, and the old model exactly
    assert np.array_equal(tone_curve(R, ())[0], R) and tone_terms(R, 0).shape == (R.size, 0)


def test_tone_rises_is_the_slope_over_the_edges_range():
    lo, hi = TONE_RISE_RANGE
    R = np.linspace(lo, hi, 20001)
    rng = np.random.default_rng(5)
    agree = 0
    for _ in range(3000):
        kappa = rng.normal(0.0, 1.2, rng.integers(1, 3))
        dense = bool(np.all(tone_curve(R, kappa)[1] > 0))
        if abs(tone_curve(R, kappa)[1].min()) < 1e-6:  # on the boundary: either answer
            continue
        assert tone_rises(kappa) == dense, kappa
        agree += 1
    assert agree > 2900
    assert tone_rises(()) and not tone_rises([2.5]) and tone_rises([-0.99])


def test_clipped_pixels_are_the_codes_at_the_ends():
    codes = np.arange(256, dtype=np.uint8).reshape(16, 16)
    img = decode(codes)
    clipped = img.clipped()
    assert clipped.shape == codes.shape
    want = (codes <= CLIP_CODES) | (codes >= 255 - CLIP_CODES)
    assert np.array_equal(clipped, want) and want.sum() == 4  # 0, 1, 254, 255
    assert decode(codes.astype(np.uint16) * 257).clipped().sum() == 2  # 16-bit: 0 and 65535 only (257 is no end)
    assert decode(np.full((4, 4), 0.5, np.float32)).clipped() is False  # a float image is never clipped


LEVELS = (0.05, 0.6, 0.0)


@pytest.fixture(scope="module")
def linear_code_folder(tmp_path_factory):
    """4 views at 400 x 300 of the default spec (its camera and poses), written as a camera with linear codes would.

    The independent renderer's linear image, its own sensor noise (the spec's electrons), then codes
    ``round(255 y)`` instead of the sRGB curve: a user's folder, no spec beside it.
    """
    import cv2

    from benchmarks.independent_render import render_linear
    from scenes.spec import load_spec, rng_for
    from scenes.truth import make_ground_truth

    spec = load_spec().with_overrides(views=4, size=(400, 300), seed=31)
    truth = make_ground_truth(spec)
    folder = tmp_path_factory.mktemp("linear_codes")
    s = spec.sensor
    for v in truth.views:
        y = render_linear(spec.camera, spec.target, v.rvec, v.tvec, LEVELS, 8, rng_for(spec.seed, "tone-render", v.name))
        rng = rng_for(spec.seed, "tone-noise", v.name)
        e = rng.poisson(y * s.exposure * s.full_well_e) + rng.normal(0.0, s.read_noise_e, y.shape)
        codes = np.rint(np.clip(e / s.full_well_e, 0.0, 1.0) * 255.0).astype(np.uint8)
        cv2.imwrite(str(folder / f"{v.name}.png"), codes)
    return folder, spec, truth


def _fit(folder, spec, tone, **options):
    from calib.calibrators.registry import ImageSet
    from calib.photometric import PhotometricOptions, calibrate_photometric
    from calib.result import DEFAULT_MODEL
    from tests.test_photometric import _detect

    obs = _detect(folder, spec.target)
    images = ImageSet({n: folder / f"{n}.png" for n in obs.names}, spec.target, None)
    options.setdefault("pixels", "all")  # the all-pixel model these tests are about (a folder: "auto" tests the edges too)
    return calibrate_photometric(obs, DEFAULT_MODEL, images, PhotometricOptions(board="sharp", tone=tone, **options))


def test_photometric_fit_follows_a_response_it_was_not_told(linear_code_folder):
    """Linear codes decoded as sRGB: with the tone curve fitted (auto: the folder has no spec) the residuals are noise.

    Measured here: the four views' kappa_1 are -1.00 to -1.01 (the quadratic's best fit to the 2.4th
    power over 0.05..0.6 of full scale), chi-square/dof 0.68 and the intrinsics 0.1-1.7 reported stds
    from the truth. The chi-square is below 1 because the noise model is affine in the decoded
    intensity, and the noise of linear codes decoded as sRGB is not; the errors are bounded at 4 stds
    (the independent renderer's own floor is 1.5-3.2, tests/test_trim.py). Without the tone curve the
    edges' profiles are the wrong shape: chi-square/dof 3.6, the misfit the fitted noise model then
    takes for noise. (The focal lengths move only by 1.4 and 1.1 of its inflated stds here: on these
    symmetric renders the misfit is mostly even about each edge; on the webcam it is the halves'
    agreement that shows it, README.)
    """
    folder, spec, truth = linear_code_folder
    cam = truth.camera
    fit = _fit(folder, spec, "auto")
    st = fit.stages["photometric"]
    errs = {p: (getattr(fit.camera, p) - getattr(cam, p)) / fit.stddev[p] for p in ("fx", "fy", "cx", "cy")}
    kappa = np.array(list(st["tone"].values()))
    assert kappa.shape == (4, 1) and np.all((-1.2 < kappa) & (kappa < -0.8)), kappa
    assert st["chi2_dof"] < 1.5
    assert all(abs(e) < 4 for e in errs.values()), errs
    assert st["whitening"] is None and max(abs(r) for r in st["residual_correlation"].values()) < 0.05
    none = _fit(folder, spec, "none")
    assert none.stages["photometric"]["tone"] is None
    assert none.stages["photometric"]["chi2_dof"] > 3 * st["chi2_dof"]


def test_whitening_independent_noise_changes_nothing(linear_code_folder):
    """The renderer's noise is independent (its own Poisson and Gaussian draws): the filter is nearly the identity.

    Measured: coefficients under 0.018, scale 0.999 (2e5 pixels give each coefficient a std of 0.002; the
    quadratic tone's misfit of the 2.4th power correlates the residuals a little), and the intrinsics
    within 0.5 of their std of the fit without it (cy 0.46): the whitened fit leaves out the pixels whose
    filter support leaves the mask, a band two pixels wide inside its border, so its noise is not quite
    the same draw (dropping a fraction f of the information moves an estimate by sqrt(f / (1 - f)) of its
    std: 0.27 for the 7 % left out here). The bound is 1 std; the stds themselves agree within 10 %.
    """
    folder, spec, _ = linear_code_folder
    plain, white = _fit(folder, spec, "auto"), _fit(folder, spec, "auto", whiten="ar")
    w = white.stages["photometric"]["whitening"]
    assert np.max(np.abs(w["coeffs"])) < 0.05 and abs(w["scale"] - 1.0) < 0.01, w
    for p in ("fx", "fy", "cx", "cy"):
        assert abs(getattr(white.camera, p) - getattr(plain.camera, p)) < 1.0 * plain.stddev[p], p
        assert 0.9 < white.stddev[p] / plain.stddev[p] < 1.1, p


def test_refuses_an_unknown_tone(linear_code_folder):
    from calib.photometric import PhotometricError

    folder, spec, _ = linear_code_folder
    with pytest.raises(PhotometricError, match="tone must be one of"):
        _fit(folder, spec, "gamma")


def test_residual_correlation_is_the_pixels_correlation():
    """White residuals: about 0 at every lag; a two-tap horizontal sum: 1/2 at (0, 1), 0 elsewhere (std 1/sqrt(n))."""
    from calib.photometric.whiten import CORRELATION_LAGS, residual_correlation

    rng = np.random.default_rng(7)
    H, W = 120, 160
    mask = np.ones((H, W), bool)
    mask[40:60, 50:90] = False  # a hole: the lags pair only pixels both in the mask
    white = rng.normal(size=(H, W + 1))
    for field, want in ((white[:, :W], {}), ((white[:, :W] + white[:, 1:]) / np.sqrt(2), {"0,1": 0.5})):
        rho = residual_correlation([mask], [field[mask]])
        assert set(rho) == {f"{dy},{dx}" for dy, dx in CORRELATION_LAGS}
        for k, r in rho.items():
            assert abs(r - want.get(k, 0.0)) < 4 / np.sqrt(mask.sum()), (k, r)


def test_webcam_response_and_correlated_residuals(tmp_path):
    """OpenCV's left webcam (13 views): its codes are nearly linear, and its pixels' residuals are correlated.

    Measured: kappa -0.50 to -1.10 in 10 of the 13 views (-0.9 to -1.1 in 7; -0.02 in left05; -0.09 and -0.21 in left08
    and left12, whose whites reach saturation), chi-square/dof 1.30 (on the 12 views other than left05, which SB
    found only once it fell back to other flags: 1.21, and 1.91 without the tone curve), and the residuals'
    correlation 0.70-0.77 between neighbouring pixels, which the message names; through the whitening
    filter (``whiten = "ar"``: 0.76-0.82 between neighbours, 0.53-0.58 four apart, at its optimum) they
    come within 0.05 of 0 at every lag (its prediction error: 0.43 of the residuals'; measured on the 12 views).
    """
    from calib.cli import image_set
    from calib.detection.folders import detect_folder
    from calib.photometric import PhotometricOptions, calibrate_photometric
    from calib.result import DEFAULT_MODEL
    from tests.test_halves import _real_folder

    folder = _real_folder("left", tmp_path)
    obs = detect_folder(folder, "9x6:0.025", "refine", progress=False)
    images = image_set(str(folder), "9x6:0.025", obs)
    res = calibrate_photometric(obs, DEFAULT_MODEL, images, PhotometricOptions(board="sharp", pixels="all"))
    st = res.stages["photometric"]
    kappa = np.array([t[0] for t in st["tone"].values()])
    assert np.sum((-1.3 < kappa) & (kappa < -0.4)) >= 10 and np.all(kappa < 0.5), kappa
    assert st["chi2_dof"] < 1.5
    rho = st["residual_correlation"]
    assert min(rho["0,1"], rho["1,0"]) > 0.4 and rho["0,4"] < rho["0,1"], rho
    assert "correlated" in res.message and st["whitening"] is None
    res = calibrate_photometric(obs, DEFAULT_MODEL, images, PhotometricOptions(board="sharp", whiten="ar", pixels="all"))
    st = res.stages["photometric"]
    white = st["whitened_residual_correlation"]
    assert all(abs(r) < 0.1 for r in white.values()), white
    assert st["whitening"]["scale"] < 0.7 and "whitened" in res.message and "correlated" not in res.message


def test_refuses_an_unknown_whiten(linear_code_folder):
    from calib.photometric import PhotometricError

    folder, spec, _ = linear_code_folder
    with pytest.raises(PhotometricError, match="whiten must be one of"):
        _fit(folder, spec, "auto", whiten="ar2")


def test_chi2_per_pixel_names_the_view_that_misfits(linear_code_folder, tmp_path):
    """One view's codes given extra noise (4 codes std, twice the sensor's at white): its chi-square per pixel
    stands out.

    Its variance is (2^2 + 4^2) / 2^2 = 5 times the others' at white, more in the darks; the noise model,
    fitted to all views' residuals, takes in part of it. Measured: the noisy view 1.88, the others
    0.28-0.29, chi-square/dof 0.74. The test asks for the noisy view over twice every other, and for the
    views' plain mean within 30 % of the chi-square/dof (measured 7 %: the views' pixel counts differ)."""
    import shutil

    import cv2

    folder, spec, _ = linear_code_folder
    noisy = tmp_path / "noisy"
    shutil.copytree(folder, noisy)
    first = sorted(noisy.glob("*.png"))[0]
    codes = cv2.imread(str(first), cv2.IMREAD_GRAYSCALE).astype(float)
    codes += np.random.default_rng(5).normal(0.0, 4.0, codes.shape)
    cv2.imwrite(str(first), np.clip(np.rint(codes), 0, 255).astype(np.uint8))
    st = _fit(noisy, spec, "auto").stages["photometric"]
    chi2 = st["chi2_per_pixel"]
    assert sorted(chi2) == sorted(p.stem for p in noisy.glob("*.png")), chi2
    others = [c for n, c in chi2.items() if n != first.stem]
    assert chi2[first.stem] > 2.0 * max(others), chi2
    assert abs(np.mean(list(chi2.values())) / st["chi2_dof"] - 1.0) < 0.3, (chi2, st["chi2_dof"])
