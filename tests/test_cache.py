"""The render cache (benchmarks/cache.py): a spec is rendered once, and again when the spec or the renderer changes."""

import json

import pytest

from benchmarks import cache
from scenes.spec import load_spec


class FakeRender:
    """A render that writes a ground truth naming its spec, and counts its calls."""

    def __init__(self, fail: bool = False):
        self.calls = []
        self.fail = fail

    def __call__(self, spec, out_dir):
        self.calls.append(spec.seed)
        out_dir.mkdir(parents=True)
        if not self.fail:
            (out_dir / "ground_truth.json").write_text(json.dumps({"seed": spec.seed}))


def test_a_spec_is_rendered_once_and_then_read_from_the_cache(tmp_path):
    spec, render = load_spec(), FakeRender()
    first = cache.dataset_for(spec, tmp_path, render=render)
    again = cache.dataset_for(spec, tmp_path, render=render)
    assert first == again and render.calls == [spec.seed]
    assert json.loads((first / "ground_truth.json").read_text()) == {"seed": spec.seed}
    assert cache.is_cached(spec, tmp_path)
    other = cache.dataset_for(spec.with_overrides(seed=spec.seed + 1), tmp_path, render=render)
    assert other != first and render.calls == [spec.seed, spec.seed + 1]
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock")) == sorted([first.name, other.name])


def test_another_renderer_renders_again(monkeypatch, tmp_path):
    spec, render = load_spec(), FakeRender()
    first = cache.dataset_for(spec, tmp_path, render=render)
    monkeypatch.setattr(cache, "code_fingerprint", lambda: "another renderer")
    second = cache.dataset_for(spec, tmp_path, render=render)
    assert second != first and len(render.calls) == 2


def test_a_render_without_ground_truth_leaves_no_dataset(tmp_path):
    spec = load_spec()
    with pytest.raises(RuntimeError, match="left no ground_truth.json"):
        cache.dataset_for(spec, tmp_path, render=FakeRender(fail=True))
    assert not cache.is_cached(spec, tmp_path)
    assert not cache.cached_path(spec, tmp_path).exists()


def test_fingerprint_follows_the_renderer_and_scenes_sources(tmp_path):
    for package in ("scenes", "renderer", "calib"):
        (tmp_path / package).mkdir()
        (tmp_path / package / "a.py").write_text("x = 1\n")
    fp = cache.fingerprint_of(tmp_path)
    (tmp_path / "calib" / "a.py").write_text("x = 2\n")  # not part of a render
    assert cache.fingerprint_of(tmp_path) == fp
    (tmp_path / "renderer" / "a.py").write_text("x = 2\n")
    assert cache.fingerprint_of(tmp_path) != fp
    fp = cache.fingerprint_of(tmp_path)
    (tmp_path / "scenes" / "b.py").write_text("x = 1\n")  # a new module of scenes
    assert cache.fingerprint_of(tmp_path) != fp
