"""Issue 16, items 2, 3, 5 and 8: the optics, lighting and sensor-pipeline keys from the spec to the detector.

* Off by default: the library specs' hashes do not move, and a resolved spec that
  uses none of the keys does not mention them.
* Bad input: one line naming the key, exit 2, nothing written.
* These sources change the images, not where the corners are: the truth is the same
  and SB's corners on clean renders stay near it with each source on.
"""

from __future__ import annotations

import copy
import os

import numpy as np
import pytest
import tomli_w

from benchmarks.cli import main
from scenes.spec import load_spec, parse_spec

#: The library specs' hashes before issue 16 (sha256 of the resolved spec).
LIBRARY_HASHES = {
    "default": "1637cec9bee04d931b091fb9fa09a002781c9bc10951ad81e944bc20f7c569b6",
    "charuco": "7e2e0feb1f81b8b0bb238a574b64bcc4191db65dde045b7c8d26c03472659cc8",
    "circles": "338e2c1d6faf8943b55de511822195ef36e0feea9d6991db07101fa888734bca",
}

SOURCES = {
    "psf": {"optics": {"psf_sigma_px": 0.8, "psf_sigma_corner_px": 1.6}},
    "vignetting": {"optics": {"vignetting": [-0.4, 0.05, 0.0]}},
    "point_lamp": {"lighting": {"preset": "point"}},
    "spot_glossy": {"lighting": {"preset": "spot", "roughness": 0.15}},
    "bayer": {"sensor": {"bayer": "RGGB", "demosaic": "ea"}},
    "bayer_jpeg": {"sensor": {"bayer": "GBRG", "demosaic": "bilinear", "jpeg_quality": 75}},
    "jpeg": {"sensor": {"jpeg_quality": 60}},
}


def spec_with(changes: dict, views=3, size=(640, 480), spp=16) -> dict:
    d = load_spec().with_overrides(views=views, size=size, spp=spp).to_dict()
    d = copy.deepcopy(d)
    for section, keys in changes.items():
        d[section] = {**d.get(section, {}), **keys}
    return d


@pytest.mark.parametrize("name", sorted(LIBRARY_HASHES))
def test_library_hashes_are_unchanged(name):
    spec = load_spec(name)
    assert spec.content_hash() == LIBRARY_HASHES[name]
    d = spec.to_dict()
    assert "optics" not in d
    assert set(d["sensor"]) == {"noise", "exposure", "full_well_e", "read_noise_e", "bits"}
    assert set(d["lighting"]) == {"preset", "radiance"}


@pytest.mark.parametrize("name", sorted(SOURCES))
def test_each_source_round_trips_through_the_resolved_spec(name):
    spec = parse_spec(spec_with(SOURCES[name]))
    again = parse_spec(tomli_w_loads(spec.to_toml()))
    assert again == spec and again.content_hash() == spec.content_hash()
    assert spec.content_hash() != parse_spec(spec_with({})).content_hash()


def tomli_w_loads(text):
    import tomllib

    return tomllib.loads(text)


BAD = [
    ("optics", {"psf_sigma_px": -0.5}, "optics.psf_sigma_px"),
    ("optics", {"psf_sigma_corner_px": -1.0}, "optics.psf_sigma_corner_px"),
    ("optics", {"vignetting": [-1.2, 0.0, 0.0]}, "optics.vignetting"),
    ("optics", {"vignetting": [0.1, 0.2]}, "optics.vignetting"),
    ("optics", {"vignetting": [-4.0, 4.0, 0.0]}, "optics.vignetting"),  # positive at both ends, 0 at rho^2 = 1/2
    ("optics", {"blur": 1.0}, "optics.blur"),
    ("sensor", {"jpeg_quality": 0}, "sensor.jpeg_quality"),
    ("sensor", {"jpeg_quality": 101}, "sensor.jpeg_quality"),
    ("sensor", {"jpeg_quality": 75.0}, "sensor.jpeg_quality"),
    ("sensor", {"jpeg_quality": 75, "bits": 16}, "sensor.jpeg_quality"),
    ("sensor", {"bayer": "RGBG"}, "sensor.bayer"),
    ("sensor", {"bayer": "RGGB", "demosaic": "ahd"}, "sensor.demosaic"),
    ("sensor", {"demosaic": "vng"}, "sensor.demosaic"),
    ("sensor", {"bayer": "RGGB", "channel_response": [0.5, 0.0, 0.7]}, "sensor.channel_response"),
    ("lighting", {"preset": "torch"}, "lighting.preset"),
    ("lighting", {"preset": "point", "intensity_w_sr": -1.0}, "lighting.intensity_w_sr"),
    ("lighting", {"preset": "point", "position_m": [0.1, 0.2]}, "lighting.position_m"),
    ("lighting", {"preset": "spot", "cutoff_deg": 10.0, "beam_width_deg": 20.0}, "lighting.beam_width_deg"),
    ("lighting", {"preset": "area", "cutoff_deg": 10.0}, "lighting.cutoff_deg"),
    ("lighting", {"preset": "uniform", "position_m": [0.0, 0.0, 0.0]}, "lighting.position_m"),
    ("lighting", {"roughness": 0.1}, "lighting.roughness"),
    ("lighting", {"preset": "uniform", "roughness": 1.5}, "lighting.roughness"),
]


@pytest.mark.parametrize("section,keys,named", BAD, ids=[f"{s}-{'-'.join(k)}" for s, k, _ in BAD])
def test_bad_input_is_one_line_naming_the_key_exit_2_nothing_written(tmp_path, capsys, section, keys, named):
    d = spec_with({section: keys})
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(d))
    before = sorted(os.listdir(tmp_path))
    code = main(["render", "--quiet", str(path), "--out", str(tmp_path / "ds")])
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert code == 2
    assert len(lines) == 1 and lines[0].startswith("zhangbench render: error:") and "Traceback" not in cap.err, cap.err
    assert named in lines[0], lines[0]
    assert sorted(os.listdir(tmp_path)) == before


def test_the_truth_does_not_depend_on_these_sources():
    """They change the images only: the ground truth (poses, corners) is the clean spec's, bit for bit."""
    from scenes.truth import make_ground_truth

    clean = make_ground_truth(parse_spec(spec_with({})))
    for name, changes in SOURCES.items():
        gt = make_ground_truth(parse_spec(spec_with(changes)))
        for a, b in zip(clean.views, gt.views):
            assert np.array_equal(a.image_points, b.image_points) and np.array_equal(a.rvec, b.rvec), name


def sb_errors(tmp_path, name, changes):
    """SB corners minus the truth (px) on a noise-free 640 x 480 render of 3 views; (N, 2) per view concatenated."""
    from calib.detection.detect import detect_dataset
    from renderer.dataset import render_dataset
    from scenes.truth import read_ground_truth

    spec = parse_spec(spec_with({**changes, "sensor": {**changes.get("sensor", {}), "noise": False}}))
    out = tmp_path / name
    render_dataset(spec, out, progress=False, exr=False)
    gt = {v.name: np.asarray(v.image_points) for v in read_ground_truth(out / "ground_truth.json").views}
    obs = detect_dataset(out, "sb")
    assert len(obs.views) == len(gt), f"{name}: SB found the board in {len(obs.views)} of {len(gt)} views"
    return {v.name: np.asarray(v.image_points) - gt[v.name] for v in obs.views}


def test_sb_corners_stay_near_the_truth_with_each_source(variant_llvm, tmp_path):
    """SB's corners on clean (noise-free) renders with each source stay near the truth.

    The sources do not move the corners, but they change the image the detector
    sees, and SB has its own bias on clean renders (0.045 px median here; 0.14 px
    RMS on the default board, ../shared/DESIGN.md). Bound: median distance to
    the truth below 0.1 px (the issue's bound for the sources that do move the
    truth) and within 0.06 px of the clean render's; a source that moved the
    image (a PSF or vignetting off centre, a Bayer tile misread by one pixel)
    would shift every corner by 0.25-1 px. A lamp shades each corner with a
    gradient, which pulls SB's saddle fit towards the light (measured: 0.084 and
    0.093 px median, mean shift about 0.04 px towards the lamp, up and right):
    a property of the detector on such images, bounded at 0.15 px.
    """
    errors = {"clean": sb_errors(tmp_path, "clean", {})}
    for name, changes in SOURCES.items():
        errors[name] = sb_errors(tmp_path, name, changes)
    medians = {n: float(np.median(np.linalg.norm(np.concatenate(list(e.values())), axis=1))) for n, e in errors.items()}
    means = {n: np.concatenate(list(e.values())).mean(axis=0).round(3).tolist() for n, e in errors.items()}
    print({n: (round(m, 4), means[n]) for n, m in medians.items()})
    for name, m in medians.items():
        lamp = "lamp" in name or "spot" in name
        assert m < (0.15 if lamp else 0.1), f"{name}: SB median error {m:.3f} px"
        assert m - medians["clean"] < (0.1 if lamp else 0.06), f"{name}: {m:.3f} px against {medians['clean']:.3f} px clean"


def test_the_bound_refuses_a_dataset_with_image_sources_it_does_not_model(tmp_path, capsys):
    """The Cramér–Rao bound models a grey PNG of a sharp, evenly lit board: a PSF or a JPEG is named and refused."""
    from scenes.truth import make_ground_truth, write_ground_truth

    spec = parse_spec(spec_with({"optics": {"psf_sigma_px": 1.0}, "sensor": {"jpeg_quality": 90}}, views=1))
    (tmp_path / "spec.toml").write_text(spec.to_toml())
    write_ground_truth(tmp_path / "ground_truth.json", make_ground_truth(spec))
    code = main(["bound", str(tmp_path), "-o", str(tmp_path / "bound.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "optics.psf_sigma_px" in err[0] and "sensor.jpeg_quality" in err[0], err
    assert not (tmp_path / "bound.json").exists()


def test_a_study_with_the_bound_refuses_image_sources():
    """A study's bound = true with a PSF in its overrides fails when the study is read, naming the key."""
    import tomllib
    from pathlib import Path

    from benchmarks.study import StudyError, parse_study

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "studies" / "detector_efficiency.toml"
    data = tomllib.loads(path.read_text())
    parse_study(copy.deepcopy(data), path)  # as shipped: fine
    data["overrides"]["optics"] = {"psf_sigma_px": 0.7}
    with pytest.raises(StudyError, match="optics.psf_sigma_px"):
        parse_study(data, path)


def test_optics_and_motion_together(variant_llvm, tmp_path):
    """A PSF, vignetting, a Bayer JPEG and a moving board with a rolling shutter in one spec: the sensor's two
    separable pieces (film_response, then the sample's time) compose, and SB's corners stay near the moving
    board's truth (median below 0.15 px, the lamp-free bound above plus the motion's own detector bias)."""
    changes = {**SOURCES["psf"], "sensor": {"bayer": "RGGB", "jpeg_quality": 90},
               "motion": {"velocity_mps": [0.05, -0.03, 0.0], "exposure_s": 0.004, "rolling_shutter_s": 0.02}}
    errors = sb_errors(tmp_path, "together", changes)
    median = float(np.median(np.linalg.norm(np.concatenate(list(errors.values())), axis=1)))
    print("psf + bayer jpeg + motion: SB median", round(median, 4))
    assert median < 0.15
