"""calib.model: one frozen, validated Model; what each calibrator supports, refused with the flag and the reason."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib.model import Model, ModelError, Supports, UnsupportedModel
from calib.calibrators.registry import METHODS, check_model, supports_of
from calib.result import DEFAULT_MODEL


def test_model_is_frozen_validated_and_a_mapping():
    m = Model(radial=2, skew=True)
    assert dict(m) == {**DEFAULT_MODEL, "radial": 2, "skew": True}
    assert m == {**DEFAULT_MODEL, "radial": 2, "skew": True} and m == Model.from_dict({"radial": 2, "skew": True})
    assert hash(m) == hash(Model(skew=True, radial=2)) and len({m, Model(skew=True, radial=2)}) == 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.radial = 3
    assert Model(skew=np.bool_(True)).skew is True and Model(radial=np.int64(1)).radial == 1
    assert Model().free_parameters() == ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    assert Model(fix_aspect=True, fix_principal_point=True, radial=0, tangential=False).free_parameters() == ("fy",)


@pytest.mark.parametrize("flags, words", [
    ({"radial": 4}, "model.radial must be 0, 1, 2 or 3"),
    ({"radial": True}, "model.radial must be 0, 1, 2 or 3"),
    ({"radial": 2.0}, "model.radial must be 0, 1, 2 or 3"),
    ({"skew": 1}, "model.skew must be true or false"),
    ({"tangential": "yes"}, "model.tangential must be true or false"),
    ({"k4": True}, r"unknown flag\(s\) \['k4'\]"),
])
def test_bad_flags_are_refused_naming_the_flag(flags, words):
    with pytest.raises(ModelError, match=words):
        Model.from_dict(flags)


def test_every_calibrator_declares_what_it_supports():
    assert set(METHODS) >= {"zhang", "opencv", "mrcal"}
    everything = [Model(skew=s, radial=r, tangential=t, fix_aspect=a, fix_principal_point=p)
                  for s in (False, True) for r in range(4) for t in (False, True) for a in (False, True)
                  for p in (False, True)]
    assert all(supports_of("zhang").problem(m, "zhang") is None for m in everything)
    opencv = supports_of("opencv")
    assert [m for m in everything if opencv.problem(m, "opencv") is not None] == [m for m in everything if m.skew]
    mrcal = supports_of("mrcal")
    ok = [m for m in everything if mrcal.problem(m, "mrcal") is None]
    assert {(m.radial, m.tangential) for m in ok} == {(3, True), (2, True), (0, False)}
    assert not any(m.skew or m.fix_aspect or m.fix_principal_point for m in ok)
    with pytest.raises(UnsupportedModel, match="model fix_aspect=true is not supported by mrcal"):
        mrcal.check(Model(fix_aspect=True), "mrcal")


def test_supports_names_the_first_unsupported_flag():
    s = Supports(skew="no skew here", distortion=frozenset({(2, True)}), distortion_why="only k1 k2 p1 p2")
    assert s.problem(Model(radial=2), "x") is None
    assert s.problem(Model(radial=2, skew=True), "x") == "model skew=true is not supported by x: no skew here"
    assert s.problem(Model(radial=1), "x") == "model radial=1, tangential=true is not supported by x: only k1 k2 p1 p2"


def test_registry_refuses_an_unsupported_model_before_running(monkeypatch):
    import calib.calibrators.registry as registry
    from calib.observations import Observations, ViewObservation

    called = []
    monkeypatch.setattr(registry, "_opencv", lambda obs, model: called.append(model))
    obs = Observations((64, 48), "x", [ViewObservation("v", np.zeros((4, 3)), np.ones((4, 2)))])
    with pytest.raises(UnsupportedModel, match="skew=true is not supported by opencv"):
        registry.calibrate_observations("opencv", obs, {"skew": True})
    assert called == []
    assert isinstance(check_model({"radial": 1}), Model)
