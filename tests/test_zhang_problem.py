"""calib/zhang/problem.py's ParameterMap directly: which intrinsics a model frees and how they fill the full vector.

The expectations are written out by hand from the model flags (README, calib/model.py), not computed
from ``_model_matrix``: the full vector is ``fx fy cx cy skew k1 k2 p1 p2 k3``
(scenes.conventions.PARAM_NAMES).
"""

from __future__ import annotations

import numpy as np
import pytest

from calib.model import Model
from calib.zhang.problem import ParameterMap
from scenes.conventions import PARAM_NAMES

FULL = np.array([800.0, 790.0, 320.0, 240.0, 0.5, -0.2, 0.05, 1e-3, -2e-3, 0.01])


@pytest.mark.parametrize("flags, names", [
    ({}, ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"]),  # OpenCV's default: zero skew
    ({"skew": True}, ["fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3"]),
    ({"radial": 2, "tangential": False}, ["fx", "fy", "cx", "cy", "k1", "k2"]),
    ({"radial": 0, "tangential": False}, ["fx", "fy", "cx", "cy"]),
    ({"fix_principal_point": True, "radial": 1, "tangential": False}, ["fx", "fy", "k1"]),
])
def test_free_parameters_follow_the_flags_in_the_full_order(flags, names):
    pmap = ParameterMap(Model.from_dict(flags), principal_point=(320.0, 240.0))
    assert pmap.names == names
    assert pmap.A.shape == (10, len(names))
    assert pmap.selection == [PARAM_NAMES.index(n) for n in names]
    # full(free(x)) keeps the free entries and puts the fixed ones at base (0, or the held principal point)
    full = pmap.full(pmap.free(FULL))
    for i, n in enumerate(PARAM_NAMES):
        want = FULL[i] if n in names else ((320.0, 240.0)[i - 2] if n in ("cx", "cy") and flags.get("fix_principal_point")
                                           else 0.0)
        assert full[i] == want, n


def test_a_held_principal_point_is_the_base():
    pmap = ParameterMap(Model.from_dict({"fix_principal_point": True}), principal_point=(300.5, 200.25))
    assert pmap.principal_point == (300.5, 200.25)
    np.testing.assert_array_equal(pmap.base[2:4], [300.5, 200.25])
    assert pmap.full(np.zeros(len(pmap.names)))[2:4].tolist() == [300.5, 200.25]


def test_a_tied_aspect_ratio_moves_fx_with_fy():
    a = 1.25
    pmap = ParameterMap(Model.from_dict({"fix_aspect": True}), aspect_ratio=a)
    assert pmap.names[0] == "fy" and "fx" not in pmap.names and pmap.selection is None
    assert pmap.aspect_ratio == a
    free = pmap.free(FULL)
    full = pmap.full(free)
    assert full[0] == pytest.approx(a * full[1], rel=1e-15)  # fx = a fy, always
    # free() is the least-squares fy of the pair: minimises (fx - a fy)^2 + (fy' - fy)^2
    fy = (a * FULL[0] + FULL[1]) / (a * a + 1.0)
    assert full[1] == pytest.approx(fy, rel=1e-12)
    # the others are a plain copy, skew (not free by default) 0; free() is a least-squares solve over all
    # entries, so each is exact to round-off of the largest (|fx| ~ 800: eps x 800 ~ 2e-13; atol 1e-12)
    np.testing.assert_allclose(full[2:], np.where(np.arange(2, 10) == 4, 0.0, FULL[2:]), rtol=1e-12, atol=1e-12)


def test_A_is_the_jacobian_of_full():
    pmap = ParameterMap(Model.from_dict({"fix_aspect": True, "skew": True}), aspect_ratio=0.9)
    rng = np.random.default_rng(2)
    x, dx = rng.normal(size=len(pmap.names)), rng.normal(size=len(pmap.names))
    np.testing.assert_allclose(pmap.full(x + dx) - pmap.full(x), pmap.A @ dx, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError):
        pmap.A[0, 0] = 2.0  # read-only: shared between maps of the same model
