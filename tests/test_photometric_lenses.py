"""The photometric calibrator and the lens table: a lens it cannot fit is refused with the reason, before any work."""

from __future__ import annotations

import pytest

from calib.calibrators.registry import supports_of
from calib.model import Model, UnsupportedModel
from tests._fake_dataset import assert_one_line_error_touching_nothing, fake_dataset


@pytest.mark.parametrize("method", ["photometric", "photometric_sharp"])
@pytest.mark.parametrize("lens", ["rational", "thin_prism", "fisheye"])
def test_a_lens_other_than_brown_conrady_is_refused_before_detection(method, lens, tmp_path, monkeypatch, capsys):
    # the dataset's images are placeholder bytes: had anything been detected first, the error would be the
    # detector's about the PNG, not the lens's
    def case(work):
        ds = fake_dataset(work / "ds")
        return ["calibrate", ds, "--method", method, "--lens", lens, "-o", work / "out.json"], [
            f"model lens={lens} is not supported by {method}", "brown_conrady intrinsic vector", "--method zhang"]

    assert_one_line_error_touching_nothing(case, tmp_path, monkeypatch, capsys)


def test_the_registry_refuses_it_too_and_keeps_brown_conrady():
    s = supports_of("photometric")
    with pytest.raises(UnsupportedModel, match="lens=fisheye is not supported by photometric"):
        s.check(Model(lens="fisheye"), "photometric")
    assert s.problem(Model(), "photometric") is None
    assert s.problem(Model(skew=True, radial=2, tangential=False), "photometric") is None  # as before: any BC flags


@pytest.mark.parametrize("lens", ["rational", "fisheye"])
def test_a_direct_call_is_refused_too_not_fitted_as_brown_conrady(lens):
    # calibrate_photometric called from Python, past the registry: before this check it dropped the lens
    # flag and fitted Brown-Conrady; it must refuse before touching the (here absent) images
    from calib.errors import PhotometricError
    from calib.photometric.calibrate import calibrate_photometric
    from calib.result import DEFAULT_MODEL

    with pytest.raises(PhotometricError, match=f"lens={lens} is not supported by photometric"):
        calibrate_photometric(None, {**DEFAULT_MODEL, "lens": lens, "tangential": lens != "fisheye"}, None)
