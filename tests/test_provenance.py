"""Silent wrong answers refused: another dataset's result, non-finite results, non-numbers and far-away
points in observations, views that do not fit (issue 11, items 14-16 and the suspect-view flag).

The datasets are laid out by tests/_fake_dataset.py (no rendering): score and the oracle detector read
only ground_truth.json and spec.toml.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks.cli import main
from calib.observations import ObservationsError, read_observations
from calib.result import SUSPECT_RATIO, CalibrationFileError, read_calibration, suspect_views
from scenes.spec import dataset_record, load_spec
from tests._fake_dataset import fake_dataset


def cli(args, capsys):
    code = main([str(a) for a in args])
    return code, capsys.readouterr()


def one_error_line(cap, command: str) -> str:
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"zhangbench {command}: error:"), cap.err
    return lines[0]


@pytest.fixture
def two_datasets(tmp_path, capsys):
    """Datasets A and B (seeds 1 and 2: same size, same view names, other poses); A's observations and result."""
    a = fake_dataset(tmp_path / "A", seed=1, views=6)
    b = fake_dataset(tmp_path / "B", seed=2, views=6)
    obs = tmp_path / "obs.json"
    res = tmp_path / "res.json"
    assert cli(["detect", a, "--detector", "oracle", "--sigma", "0.1", "-o", obs, "--quiet"], capsys)[0] == 0
    assert cli(["calibrate", obs, "-o", res], capsys)[0] == 0
    return a, b, obs, res


# ------------------------------------------------------------------ item 14


def test_observations_and_results_record_their_dataset(two_datasets):
    a, b, obs, res = two_datasets
    h = dataset_record(a)
    assert h == {"spec_hash": load_spec(a / "spec.toml").content_hash()} != dataset_record(b)
    assert json.loads(obs.read_text())["dataset"] == h
    assert json.loads(res.read_text())["dataset"] == h
    assert read_observations(obs).dataset == h and read_calibration(res).dataset == h


def test_score_refuses_a_result_of_another_dataset_unless_forced(two_datasets, capsys):
    """Item 14: scoring A's result against B (same size and view names) exited 0 with 36 degree rotation errors."""
    a, b, obs, res = two_datasets
    code, cap = cli(["score", b, res], capsys)
    line = one_error_line(cap, "score")
    assert code == 2 and str(res) in line and "another dataset" in line and "--force" in line
    code, cap = cli(["score", b, res, "--observations", obs, "--force"], capsys)
    assert code == 0, cap.err
    code, cap = cli(["score", b, "--observations", obs, res, "--force"], capsys)
    assert code == 0
    code, cap = cli(["score", a, res, "--observations", obs], capsys)
    assert code == 0, cap.err
    # the observations are checked too
    code, cap = cli(["score", b, res, "--observations", obs], capsys)
    assert code == 2


def test_files_without_the_record_are_still_scored(two_datasets, capsys, tmp_path):
    """Readers of older files (no 'dataset' field) keep working."""
    a, b, obs, res = two_datasets
    old = json.loads(res.read_text())
    del old["dataset"]
    (tmp_path / "old.json").write_text(json.dumps(old))
    assert cli(["score", b, tmp_path / "old.json"], capsys)[0] == 0


# ------------------------------------------------------------------ item 15


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda r: r["views"][0].__setitem__("rvec", [1e999, 0, 0]), "'rvec' must be a finite number"),
        (lambda r: r["views"][0].__setitem__("tvec", [0, True, 0]), "'tvec' must be a finite number"),
        (lambda r: r.__setitem__("views", []), "'views' must be a non-empty list"),
        (lambda r: r.__setitem__("rms_px", 1e999), "'rms_px' must be a finite number"),
        (lambda r: r["stddev"].__setitem__("fx", -1e999), "stddev.fx"),
        (lambda r: r["camera"].__setitem__("fx", True), "camera.fx must be a finite number"),
    ],
)
def test_results_with_non_finite_values_or_no_views_are_refused(two_datasets, capsys, tmp_path, change, message):
    """Item 15: an infinite rvec, or no views, scored with NaN rows and exit 0."""
    a, _, _, res = two_datasets
    r = json.loads(res.read_text())
    change(r)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(r).replace("Infinity", "1e999"))  # a JSON number that parses to inf
    with pytest.raises(CalibrationFileError, match=message):
        read_calibration(bad)
    code, cap = cli(["score", a, bad], capsys)
    line = one_error_line(cap, "score")
    assert code == 2 and str(bad) in line and "nan" not in cap.out.lower()


def test_a_literal_1e999_is_refused(two_datasets, tmp_path):
    a, _, _, res = two_datasets
    text = res.read_text().replace('"rms_px": ', '"rms_px": 1e999, "was": ', 1)
    (tmp_path / "big.json").write_text(text)
    with pytest.raises(CalibrationFileError, match="finite"):
        read_calibration(tmp_path / "big.json")


# ------------------------------------------------------------------ item 16


def test_booleans_as_coordinates_are_refused(two_datasets, capsys, tmp_path):
    """Item 16: JSON booleans were read as 0.0 / 1.0 and calibrated."""
    _, _, obs, _ = two_datasets
    o = json.loads(obs.read_text())
    o["views"][2]["image_points"][5] = [True, 100.0]
    bad = tmp_path / "bool.json"
    bad.write_text(json.dumps(o))
    code, cap = cli(["calibrate", bad], capsys)
    line = one_error_line(cap, "calibrate")
    assert code == 2 and str(bad) in line and "view 2" in line and "point 5" in line


def test_points_far_outside_the_image_are_refused(two_datasets, capsys, tmp_path):
    """Item 16: points far outside image_size calibrated to a principal point outside the image, exit 0."""
    _, _, obs, _ = two_datasets
    o = json.loads(obs.read_text())
    w, h = o["image_size"]
    o["views"][1]["image_points"][0] = [w + 0.1 * w + 5.0, 10.0]  # beyond the margin of 0.1 x 320 = 32 px
    bad = tmp_path / "far.json"
    bad.write_text(json.dumps(o))
    code, cap = cli(["calibrate", bad], capsys)
    line = one_error_line(cap, "calibrate")
    assert code == 2 and "point 0" in line and "32 px" in line
    o["views"][1]["image_points"][0] = [w + 0.1 * w - 5.0, 10.0]  # inside the margin: accepted
    bad.write_text(json.dumps(o))
    read_observations(bad)


def test_strings_as_coordinates_are_refused(tmp_path):
    o = {"format": "zhangbench.observations/1", "image_size": [100, 100], "detector": "x",
         "views": [{"name": "a", "object_points": [[0, 0, 0]], "image_points": [["5", 5]]}]}
    (tmp_path / "s.json").write_text(json.dumps(o))
    with pytest.raises(ObservationsError, match="point 0 must be 2 numbers"):
        read_observations(tmp_path / "s.json")


# ------------------------------------------------------------------ suspect views


def test_a_view_with_shuffled_correspondences_is_flagged(two_datasets, capsys, tmp_path):
    """One view whose points are shuffled calibrated with a per-view RMS of 43 px and no warning."""
    _, _, obs, _ = two_datasets
    o = json.loads(obs.read_text())
    pts = o["views"][3]["image_points"]
    o["views"][3]["image_points"] = [pts[i] for i in np.random.default_rng(0).permutation(len(pts))]
    bad = tmp_path / "shuffled.json"
    bad.write_text(json.dumps(o))
    res = tmp_path / "r.json"
    code, cap = cli(["calibrate", bad, "-o", res], capsys)
    warnings = [line for line in cap.err.splitlines() if "warning" in line]
    name = o["views"][3]["name"]
    assert len(warnings) == 1 and repr(name) in warnings[0] and "median" in warnings[0], cap.err
    flagged = json.loads(res.read_text())["suspect_views"]
    assert [s["name"] for s in flagged] == [name] and "median" in flagged[0]["reason"]


def test_honest_views_are_not_flagged():
    """Gaussian noise alone: per-view RMS of 4-54 points never reaches 5x the median (about 3e-8 per view)."""
    rng = np.random.default_rng(5)
    for n_points in (4, 54):
        for _ in range(200):
            rms = np.sqrt(np.mean(rng.normal(0, 0.5, (12, n_points, 2)) ** 2 * 2, axis=(1, 2)))
            assert suspect_views([f"v{i}" for i in range(12)], rms) == []
    assert suspect_views(["a", "b", "c"], [1e-10, 1e-10, 5e-9]) == []  # noise-free round-off: under the floor
    flagged = suspect_views(["a", "b", "c", "d"], [0.3, 0.31, 0.29, 0.3 * SUSPECT_RATIO * 1.1])
    assert [f["name"] for f in flagged] == ["d"]
