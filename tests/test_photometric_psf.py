"""The sharp board's PSF nuisance (calib.photometric, ``psf``): a render's Gaussian PSF is recovered, a sharp one gives ~0.

Renders: the three 240 x 180 views of tests/test_photometric.py, the default
sharp (``exact``) board, 256 spp, the default sensor (shot and read noise,
8-bit sRGB): once through an ``[optics]`` Gaussian PSF of 1 px, once without.
The fits read the dataset's sensor model, so their covariances are the inverse
Fisher information of the noise and the tolerances are in their standard
deviations.
"""

from __future__ import annotations

import numpy as np
import pytest

from calib.calibrators.registry import ImageSet
from calib.photometric import PhotometricOptions, calibrate_photometric
from calib.detection.pixel_variance import sensor_variance
from tests.test_photometric import MODEL, _detect, _spec, _truth

PSF_SIGMA_PX = 1.0


def _exact_spec(psf_sigma_px: float):
    from scenes.spec import parse_spec

    d = _spec(True, 8, 256).to_dict()
    d["target"].pop("model", None)
    d["target"].pop("texels_per_square", None)
    if psf_sigma_px:
        d["optics"] = {"psf_sigma_px": psf_sigma_px}
    return parse_spec(d)


def _render(tmp_path_factory, name, psf_sigma_px):
    from renderer.dataset import render_dataset

    spec = _exact_spec(psf_sigma_px)
    out = tmp_path_factory.mktemp(name) / "ds"
    render_dataset(spec, out, progress=False)
    return out, spec


@pytest.fixture(scope="module")
def blurred(tmp_path_factory, variant_llvm):
    return _render(tmp_path_factory, "psf_blurred", PSF_SIGMA_PX)


@pytest.fixture(scope="module")
def sharp(tmp_path_factory, variant_llvm):
    return _render(tmp_path_factory, "psf_sharp", 0.0)


def _fit(ds, spec, **opts):
    truth = _truth(ds)
    obs = _detect(ds / "images", spec.target)
    images = ImageSet({n: ds / "images" / f"{n}.png" for n in obs.names}, spec.target, spec.sensor)
    res = calibrate_photometric(obs, MODEL, images, PhotometricOptions(board="sharp", **opts))
    return res, truth


def test_recovers_the_renders_psf(blurred):
    """Each view's fitted sigma^2 is the render's 1 px^2 within 4 of its standard deviations plus the model's bias.

    The model's own shape error moves the best sigma by 0.09 % at 1 px (tests/test_coverage_psf.py), 0.002 px^2
    in the variance; the renders' PSF is sampled by 256 rays a pixel (the measured ESF sigma matched the spec's
    to 0.3 %, 0.006 px^2). 4 standard deviations: a false alarm below 1e-4 per view.
    """
    ds, spec = blurred
    res, truth = _fit(ds, spec)
    st = res.stages["photometric"]
    assert res.converged and "Gaussian PSF per view" in st["board_model"]
    for name, var in st["psf_var_px2"].items():
        sd = st["psf_var_stddev_px2"][name]
        assert 0.0 < sd < 0.05  # the PSF is determined by the view's edges (a few hundredths of a px^2)
        assert abs(var - PSF_SIGMA_PX**2) < 4 * sd + 0.014, (name, var, sd)
    # the intrinsics through the blur: within 4 reported standard deviations of the truth (the model's shape
    # error at the corners, 0.55 % of the contrast at sigma = 1 on a few pixels, is far below the noise there)
    for p in ("fx", "fy", "cx", "cy"):
        err = getattr(res.camera, p) - getattr(truth.camera, p)
        assert abs(err) < 4 * res.stddev[p], (p, err, res.stddev[p])


def test_sharp_render_gives_a_psf_near_zero_and_the_same_intrinsics(sharp):
    """On the sharp board's renders sigma^2 is ~0, and the PSF nuisance moves the intrinsics only by the noise.

    The variance is fitted through 0 (it may be slightly negative: no boundary, so no bias from one):
    within 4 of its standard deviations of 0 plus the renders' own pixel-area error (measured |var| <=
    2.7e-4 px^2 with sd 1.4-1.9e-4). The intrinsics: within 0.3 of their std of the fit without the
    nuisance on the same images. Both fits use the same pixels but for the few (< 1 %) within the blur's
    3 sigma of the outline (the mask is made again when the fitted sigma reaches differently), and an efficient estimate
    changes by a random ``sqrt(sd_with^2 - sd_without^2)`` when a nuisance is added, here below the
    reported stds' third digit: measured differences 0.06-0.09 std (before the mask was made again with
    the fitted sigma, with 7 % fewer pixels, up to 0.6 std). A bias of 0.3 std, the scale the issue's
    0.5-std target is about, fails.
    """
    ds, spec = sharp
    res, truth = _fit(ds, spec)
    ref, _ = _fit(ds, spec, psf=False)
    st = res.stages["photometric"]
    assert ref.stages["photometric"]["psf_var_px2"] is None
    # the same pixels but for those within the blur's reach of the outline: 3 sigma of the PSF's start (its
    # first Gauss-Newton steps at Zhang's geometry, whose error looks like a little blur), the mask made again
    # only when that reach is 0.5 px off the fitted one (calibrate.PSF_REACH_MOVE_PX): under 1 % of the pixels
    assert 0 <= ref.stages["photometric"]["pixels"] - st["pixels"] < 1e-2 * st["pixels"]
    for name, var in st["psf_var_px2"].items():
        sd = st["psf_var_stddev_px2"][name]
        assert abs(var) < 4 * sd + 0.002, (name, var, sd)
        assert st["psf_sigma_px"][name] < 0.06
    for p in ("fx", "fy", "cx", "cy", "k1"):
        va = getattr(res.camera, p) if p != "k1" else res.camera.dist[0]
        vb = getattr(ref.camera, p) if p != "k1" else ref.camera.dist[0]
        assert abs(va - vb) < 0.3 * ref.stddev[p], (p, va, vb, ref.stddev[p])


def test_affine_level_fields_are_recovered_and_their_jacobian_is_exact():
    # pure numpy: a render R in [0, 1] seen through planar black and white fields; the linear least squares of
    # fit_levels recovers the six terms to rounding (no noise), and level_jacobian is d predict / d levels
    from calib.photometric.model import ViewLayout, fit_levels, level_basis, level_jacobian, predict

    rng = np.random.default_rng(3)
    window, image_size = (10, 20, 90, 70), (120, 90)
    mask = rng.random((50, 80)) < 0.6
    basis = level_basis(window, mask, image_size, 3)
    assert basis.shape == (int(mask.sum()), 3) and np.all(np.abs(basis[:, 1:]) <= 1.0)
    R = rng.random(len(basis))
    levels = np.array([0.05, 0.01, -0.02, 0.8, -0.06, 0.04])
    y = predict(R, levels, basis)
    assert np.allclose(fit_levels(R, y, basis=basis), levels, atol=1e-12)
    h = 1e-6
    fd = np.stack([(predict(R, levels + h * e, basis) - predict(R, levels - h * e, basis)) / (2 * h)
                   for e in np.eye(6)], axis=1)
    assert np.allclose(level_jacobian(R, basis), fd, atol=1e-8)
    lay = ViewLayout.of("affine", True)
    assert lay.m == 6 + 6 + 1 and lay.psf_index == 12 and lay.white == slice(9, 12)
