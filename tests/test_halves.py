"""benchmarks/halves.py: two calibrations from disjoint halves of the views, compared without a truth."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.halves import halves_difference, split_halves
from calib.observations import Observations, ViewObservation
from scenes.camera import Camera
from scenes.errors import InputError
from tests.synthetic import make_views

CAM = Camera((640, 480), 500.0, 500.0, 320.0, 240.0, 0.0, (-0.2, 0.05, 0.0, 0.0, 0.0))


def _obs(noise_px, n=10, seed=1):
    v = make_views(n, camera=CAM, cols=9, rows=6, noise_px=noise_px, seed=seed, margin_px=10.0)
    return Observations(CAM.image_size, "oracle", [ViewObservation(f"v{i:02d}", o, u) for i, (o, u) in
                                                  enumerate(zip(v.object_points, v.image_points))])


def test_split_is_disjoint_and_alternating():
    a, b = split_halves(_obs(0.0))
    assert a.names == ["v00", "v02", "v04", "v06", "v08"] and b.names == ["v01", "v03", "v05", "v07", "v09"]
    with pytest.raises(InputError, match="at least 3 views each"):
        split_halves(_obs(0.0, n=5))


def test_disagreement_grows_with_the_corner_noise():
    """Exact corners: both halves find the true camera (difference ~0, round-off). The same seed draws
    the same noise pattern, so 10x the noise is the same perturbation scaled by 10: in the linear regime
    of least squares the difference scales by 10 too (7-13 allows the nonlinearity at 0.2 px)."""
    exact = halves_difference(_obs(0.0))
    assert exact["observed_rms_px"] < 1e-6
    small = halves_difference(_obs(0.02, seed=3))
    large = halves_difference(_obs(0.2, seed=3))
    assert small["observed_rms_px"] > 1e-3
    assert 7 < large["observed_rms_px"] / small["observed_rms_px"] < 13


def test_a_method_that_fits_the_images_needs_them(tmp_path, capsys):
    # photometric_sharp on an observations file: one error line naming what to give, exit 2 (nothing run);
    # --images of a folder with no spec and no --board: the board is asked for
    from benchmarks.halves import main
    from calib.observations import write_observations

    path = write_observations(tmp_path / "obs.json", _obs(0.0))
    assert main([str(path), "--method", "photometric_sharp"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fits the images themselves" in err[0]
    assert main([str(path), "--method", "photometric_sharp", "--images", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--board" in err[0]
