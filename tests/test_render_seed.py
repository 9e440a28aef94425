"""``render.seed``: the sampler's seed apart from the dataset's, and datasets written from given linear renders."""

from __future__ import annotations

import pytest

from renderer.dataset import render_dataset, render_linear_views, render_seed
from scenes.errors import InputError
from scenes.spec import SpecError, load_spec, parse_spec, rng_for

#: The default spec's content hash before ``render.seed`` existed (it must not change: caches, baselines).
DEFAULT_HASH = "1637cec9bee04d931b091fb9fa09a002781c9bc10951ad81e944bc20f7c569b6"


def _spec(seed: int, render_seed: int | None, **render):
    """A small, quick dataset spec: 2 views at 160 x 120, 4 spp, with ``seed`` and ``render.seed``."""
    d = load_spec().with_overrides(views=2, size=(160, 120), spp=4, seed=seed).to_dict()
    d["render"].update(render)
    if render_seed is not None:
        d["render"]["seed"] = render_seed
    return parse_spec(d)


def test_default_spec_hash_and_keys_unchanged():
    spec = load_spec()
    assert "seed" not in spec.to_dict()["render"]
    assert spec.content_hash() == DEFAULT_HASH


def test_render_seed_round_trips_and_changes_the_hash():
    spec = _spec(1, 7)
    assert spec.render.seed == 7 and spec.to_dict()["render"]["seed"] == 7
    again = parse_spec(spec.to_dict())
    assert again == spec and again.content_hash() == spec.content_hash()
    assert spec.content_hash() != _spec(1, None).content_hash()


@pytest.mark.parametrize("bad", [-1, 1.5, "3", True])
def test_bad_render_seed_is_refused(bad):
    d = load_spec().to_dict()
    d["render"]["seed"] = bad
    with pytest.raises(SpecError, match="render.seed"):
        parse_spec(d)


def test_sampler_seed_follows_render_seed_and_noise_follows_the_dataset_seed():
    a, b = _spec(1, 7), _spec(2, 7)
    assert render_seed(a, "view_000") == render_seed(b, "view_000") == int(
        rng_for(7, "render", "view_000").integers(0, 2**31 - 1))
    assert render_seed(a, "view_000") != render_seed(a, "view_001")
    # without render.seed the sampler seed is the dataset seed's, as before
    assert render_seed(_spec(1, None), "view_000") != render_seed(_spec(2, None), "view_000")
    assert render_seed(_spec(1, None), "view_000") == int(rng_for(1, "render", "view_000").integers(0, 2**31 - 1))


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_dataset_from_given_linear_renders_equals_the_rendered_one(variant_llvm, tmp_path):
    """A's dataset written from B's linear renders (B differs only in ``seed``, ``render.seed`` shared) is A's
    rendered dataset, byte for byte (PNG, EXR, truth, spec): same sampler seeds, same poses (the default
    spec's poses come from the dataset seed, so B's renders are taken at A's poses through A's truth:
    here the poses must be equal, hence the explicit pose list)."""
    base = _spec(1, 7).to_dict()
    from scenes.truth import make_ground_truth  # noqa: PLC0415

    poses = [{"rvec": list(v.rvec), "tvec": list(v.tvec)} for v in make_ground_truth(_spec(1, 7)).views]
    base["poses"]["list"] = poses
    a = parse_spec(base)
    b = parse_spec({**base, "seed": 2})
    render_dataset(a, tmp_path / "rendered", progress=False)
    render_dataset(a, tmp_path / "given", progress=False, linear=render_linear_views(b))
    rendered, given = _files(tmp_path / "rendered"), _files(tmp_path / "given")
    assert rendered.keys() == given.keys() and all(rendered[k] == given[k] for k in rendered)
    # B's own images differ (its noise draw), while its linear renders (EXR) are A's
    render_dataset(b, tmp_path / "b", progress=False)
    other = _files(tmp_path / "b")
    assert other["images/view_000.exr"] == rendered["images/view_000.exr"]
    assert other["images/view_000.png"] != rendered["images/view_000.png"]
    # and without render.seed the render itself changes with the dataset seed: the equality above is render.seed's
    no_seed = {**base, "render": {k: v for k, v in base["render"].items() if k != "seed"}}
    la = render_linear_views(parse_spec(no_seed))
    lb = render_linear_views(parse_spec({**no_seed, "seed": 2}))
    assert (la["view_000"] != lb["view_000"]).any()


def test_given_linear_renders_that_do_not_fit_are_refused_before_writing(tmp_path):
    import numpy as np  # noqa: PLC0415

    spec = _spec(1, 7)
    good = {"view_000": np.zeros((120, 160, 3), np.float32), "view_001": np.zeros((120, 160, 3), np.float32)}
    cases = [({"view_000": good["view_000"]}, "linear renders given for views"),
             ({**good, "view_001": np.zeros((100, 160, 3), np.float32)}, "view_001: shape"),
             ({**good, "view_000": np.full((120, 160, 3), np.nan, np.float32)}, "not finite")]
    for linear, message in cases:
        with pytest.raises(InputError, match=message):
            render_dataset(spec, tmp_path / "ds", progress=False, linear=linear)
        assert not (tmp_path / "ds").exists()
