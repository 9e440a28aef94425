"""Hostile round two (issue 21, items 1, 2, 3, 4, 6, 7, 12, 15, 16): through the CLI, each case exits 2 with
one line naming the file, key or path, prints no traceback, and creates or deletes nothing.

The causes are shared, so the fixes are in the shared readers and writers: every number of every file goes
through :mod:`scenes.io`'s checks (:func:`scenes.io.number`, :func:`scenes.io.numbers` ...), a covariance is
checked symmetric positive semi-definite on reading (:func:`calib.covariance.check_covariance`), and every
output goes through :func:`scenes.io.output_target` before the work (FIFOs, devices, folders, names too long,
the command's own inputs). Special files are made in tmp (a character device only as root, with /dev/null's
numbers, never in /dev).
"""

from __future__ import annotations

import json
import re
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from benchmarks.cli import main
from calib.covariance import CovarianceFileError, ParameterCovariance, check_covariance
from scenes.conventions import PARAM_NAMES
from scenes.errors import InputError
from scenes.io import atomic_write_text, integer, number, numbers, output_target, parse_json, temp_prefix
from tests._fake_dataset import assert_one_line_error_touching_nothing, fake_dataset
from tests.test_hostile import dataset_with_files, edited_json, spec_file, study_file

DEEP = "[" * 100_000


def _cov(edit):
    """An edit of a result's covariance.intrinsics (a list of lists) as a numpy array."""
    def f(obj):
        C = np.array(obj["covariance"]["intrinsics"])
        edit(C)
        obj["covariance"]["intrinsics"] = C.tolist()
    return f


# ---------------------------------------------------------------- item 1: a covariance not PSD
def c_uncertainty_negated_covariance(t):
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "neg.json", _cov(lambda C: C.__imul__(-1)))
    return ["uncertainty", bad], ["neg.json", "covariance.intrinsics", "variance of fx is negative"]


def c_uncertainty_negated_covariance_png(t):
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "neg.json", _cov(lambda C: C.__imul__(-1)))
    return ["uncertainty", bad, "-o", t / "u.png"], ["neg.json", "not positive semi-definite"]


def c_uncertainty_asymmetric_covariance(t):
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "asym.json", _cov(lambda C: C.__setitem__((0, 1), 1000.0)))
    return ["uncertainty", bad], ["asym.json", "not symmetric", "[fx, fy] = 1000"]


def c_uncertainty_covariance_not_psd(t):
    def edit(C):
        C[0, 1] = C[1, 0] = 1000.0  # symmetric, but a correlation of ~470
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "notpsd.json", _cov(edit))
    return ["uncertainty", bad], ["notpsd.json", "not positive semi-definite", "eigenvalue"]


def c_uncertainty_pose_covariance_negated(t):
    def edit(obj):
        obj["covariance"]["poses"][2] = (-np.array(obj["covariance"]["poses"][2])).tolist()
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "pose.json", edit)
    return ["uncertainty", bad], ["pose.json", "covariance.poses[2]", "negative"]


# ---------------------------------------------------------------- item 2: explain -o a folder of the user's
def c_explain_o_folder_with_user_plots(t):
    _, obs, _ = dataset_with_files(t)
    (t / "L").mkdir()
    for name in ("residuals.png", "field.png", "cost.png"):
        (t / "L" / name).write_bytes(b"the user's own plot")
    return ["explain", obs, "-o", t / "L"], ["L", "not a lesson of ours", "no lesson.md"]


def c_explain_o_folder_with_user_lesson_md(t):
    _, obs, _ = dataset_with_files(t)
    (t / "L").mkdir()
    (t / "L" / "lesson.md").write_text("# my own notes\n")
    (t / "L" / "lesson.html").write_text("<html>mine</html>\n")
    return ["explain", obs, "-o", t / "L"], ["L", "not written by zhangbench explain"]


def c_explain_o_folder_with_other_files(t):
    _, obs, _ = dataset_with_files(t)
    (t / "L").mkdir()
    (t / "L" / "notes.txt").write_text("mine")
    return ["explain", obs, "-o", t / "L"], ["L", "notes.txt"]


# ---------------------------------------------------------------- item 3: never write over an input
def c_bound_o_dataset_spec(t):
    ds = fake_dataset(t / "ds")
    return ["bound", ds, "-o", ds / "spec.toml"], ["spec.toml", "an input of this command"]


def c_bound_o_dataset_image(t):
    ds = fake_dataset(t / "ds")
    (ds / "images").mkdir(exist_ok=True)
    (ds / "images" / "view_000.png").write_bytes(b"png")
    return ["bound", ds, "-o", ds / "images" / "view_000.png"], ["view_000.png", "lies in", "an input"]


def c_export_o_its_input(t):
    _, _, res = dataset_with_files(t)
    return ["export", res, "--to", "ros", "-o", res], ["res.json", "an input of this command"]


def c_calibrate_o_its_input(t):
    _, obs, _ = dataset_with_files(t)
    return ["calibrate", obs, "-o", obs], ["obs.json", "an input of this command"]


def c_detect_o_ground_truth(t):
    ds = fake_dataset(t / "ds")
    return ["detect", ds, "--detector", "oracle", "-o", ds / "ground_truth.json", "--quiet"], ["ground_truth.json",
                                                                                             "an input"]


def c_uncertainty_o_its_input(t):
    _, _, res = dataset_with_files(t)
    return ["uncertainty", res, "-o", res], ["res.json", "an input of this command"]


def c_score_json_its_input(t):
    ds, _, res = dataset_with_files(t)
    return ["score", ds, res, "--json", res], ["res.json", "an input of this command"]


def c_export_o_symlink_to_its_input(t):
    _, _, res = dataset_with_files(t)
    (t / "link.yaml").symlink_to(res)
    return ["export", res, "--to", "ros", "-o", t / "link.yaml"], ["link.yaml", "an input of this command"]


# ---------------------------------------------------------------- item 4: every writer refuses a FIFO
def c_bound_o_fifo(t):
    ds = fake_dataset(t / "ds")
    os.mkfifo(t / "fifo")
    return ["bound", ds, "-o", t / "fifo"], ["fifo", "not a regular file"]


def c_score_json_fifo(t):
    ds, _, res = dataset_with_files(t)
    os.mkfifo(t / "fifo")
    return ["score", ds, res, "--json", t / "fifo"], ["fifo", "not a regular file"]


def c_explain_o_fifo(t):
    _, obs, _ = dataset_with_files(t)
    os.mkfifo(t / "fifo")
    return ["explain", obs, "-o", t / "fifo"], ["fifo", "not a folder"]


# ---------------------------------------------------------------- item 6: numbers of the wrong type or range
def c_export_rms_400_digits(t):
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "big.json", lambda o: o.__setitem__("rms_px", 10**400))
    return ["export", bad, "--to", "ros"], ["big.json", "'rms_px'", "finite number", "too large"]


def c_uncertainty_rms_400_digits(t):
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "big.json", lambda o: o.__setitem__("rms_px", 10**400))
    return ["uncertainty", bad], ["big.json", "'rms_px'"]


def c_export_view_rms_400_digits(t):
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "big.json", lambda o: o["views"][1].__setitem__("rms_px", -10**400))
    return ["export", bad, "--to", "ros"], ["big.json", "'rms_px'"]


def _iterations_case(value, label):
    def case(t):
        _, _, res = dataset_with_files(t)
        bad = edited_json(res, t / "it.json", lambda o: o.__setitem__("iterations", value))
        return ["export", bad, "--to", "ros"], ["it.json", "'iterations'", label]
    return case


c_export_iterations_string = _iterations_case("many", "must be an integer")
c_export_iterations_infinite = _iterations_case(1e999, "must be an integer")
c_export_iterations_list = _iterations_case([1], "must be an integer")
c_export_iterations_negative = _iterations_case(-3, ">= 0")


def c_export_converged_string(t):
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "c.json", lambda o: o.__setitem__("converged", "false"))
    return ["export", bad, "--to", "ros"], ["c.json", "'converged'", "true or false"]


def c_uncertainty_dof_infinite(t):
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "dof.json", lambda o: o["covariance"].__setitem__("dof", 1e999))
    return ["uncertainty", bad], ["dof.json", "covariance.dof", "integer"]


def c_uncertainty_covariance_entry_string(t):
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "s.json", lambda o: o["covariance"]["intrinsics"][3].__setitem__(3, "2"))
    return ["uncertainty", bad], ["s.json", "covariance.intrinsics", "[3][3]", "'2'"]


def c_score_truth_rvec_string(t):
    ds, _, res = dataset_with_files(t)
    gt = json.loads((ds / "ground_truth.json").read_text())
    gt["views"][0]["rvec"][1] = "0.1"
    (ds / "ground_truth.json").write_text(json.dumps(gt))
    return ["score", ds, res], ["ground_truth.json", "view 0", "'rvec'", "'0.1'"]


def c_calibrate_observations_400_digits(t):
    _, obs, _ = dataset_with_files(t)
    bad = edited_json(obs, t / "o.json", lambda o: o["views"][0]["object_points"][2].__setitem__(0, 10**400))
    return ["calibrate", bad], ["o.json", "'object_points'", "too large"]


def c_calibrate_observations_huge_image(t):
    _, obs, _ = dataset_with_files(t)
    bad = edited_json(obs, t / "o.json", lambda o: o.__setitem__("image_size", [10**400, 240]))
    return ["calibrate", bad], ["o.json", "'image_size'", "at most"]


def c_uncertainty_camera_huge_image(t):
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "r.json", lambda o: o["camera"].__setitem__("image_size", [2**62, 2**62]))
    return ["uncertainty", bad], ["r.json", "camera.image_size", "MAX_IMAGE_SIDE_PX"]


def c_calibrate_observations_detector_list(t):
    _, obs, _ = dataset_with_files(t)
    bad = edited_json(obs, t / "o.json", lambda o: o.__setitem__("detector", [1]))
    return ["calibrate", bad], ["o.json", "'detector' must be a string"]


def c_export_ros_yaml_string_number(t):
    (t / "cam.yaml").write_text(
        "image_width: 640\nimage_height: 480\ncamera_name: c\ndistortion_model: plumb_bob\n"
        "camera_matrix: {rows: 3, cols: 3, data: [500, 0, '320', 0, 500, 240, 0, 0, 1]}\n"
        "distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n")
    return ["export", t / "cam.yaml", "--to", "opencv"], ["cam.yaml", "camera_matrix.data", "'320'"]


def c_render_spec_fx_400_digits(t):
    return ["render", spec_file(t, **{"camera.fx": 10**400}), "--out", t / "ds"], ["camera.fx", "finite number"]


def c_render_spec_cols_400_digits(t):
    return ["render", spec_file(t, **{"target.cols": 10**400}), "--out", t / "ds"], ["target.cols", "2048"]


def c_study_factor_400_digits(t):
    return ["study", study_file(t, factors={"oracle_sigma_px": [10**400]}), "--out", t / "r"], ["oracle_sigma_px"]


# ---------------------------------------------------------------- item 7: deep nesting
def c_export_deep_result(t):
    (t / "deep.json").write_text(DEEP)
    return ["export", t / "deep.json", "--to", "ros"], ["deep.json", "nested too deeply"]


def c_export_deep_result_object(t):
    (t / "deep.json").write_text('{"format": ' + DEEP)
    return ["export", t / "deep.json", "--to", "ros"], ["deep.json", "nested too deeply"]


def c_export_deep_cameramodel(t):
    (t / "deep.cameramodel").write_text("{'lensmodel': 'LENSMODEL_OPENCV5', 'intrinsics': " + DEEP)
    return ["export", t / "deep.cameramodel", "--to", "ros"], ["deep.cameramodel"]


def c_calibrate_deep_observations(t):
    _, obs, _ = dataset_with_files(t)
    text = obs.read_text().rstrip()
    (t / "deep.json").write_text(text[:-1] + ', "x": ' + DEEP + "]" * 100_000 + "}")
    return ["calibrate", t / "deep.json"], ["deep.json", "nested too deeply"]


def c_study_deep_toml(t):
    (t / "deep.toml").write_text('name = "x"\na = ' + DEEP)
    return ["study", t / "deep.toml", "--out", t / "r"], ["deep.toml", "nested too deeply"]


def c_render_deep_spec(t):
    (t / "deep.toml").write_text('name = "x"\na = ' + DEEP)
    return ["render", t / "deep.toml", "--out", t / "ds"], ["deep.toml", "nested too deeply"]


# ---------------------------------------------------------------- item 12: sizes that exhaust memory
def c_render_texels_50000(t):
    return ["render", spec_file(t, **{"target.model": "bilinear", "target.texels_per_square": 50000}),
            "--out", t / "ds"], ["target.texels_per_square", "1024"]


def c_render_texels_million(t):
    return ["render", spec_file(t, **{"target.texels_per_square": 1_000_000}), "--out", t / "ds"], [
        "target.texels_per_square"]


def c_study_texels_50000(t):
    return ["study", study_file(t, overrides={"poses": {"views": 4}, "target": {"texels_per_square": 50000}}),
            "--out", t / "r"], ["texels_per_square"]


def c_study_field_cols_100000(t):
    return ["study", study_file(t, field_cols=100000), "--out", t / "r"], ["field_cols", "1024"]


# ---------------------------------------------------------------- item 15: export -o
def c_export_o_trailing_slash(t):
    _, _, res = dataset_with_files(t)
    return ["export", res, "--to", "ros", "-o", f"{t / 'newdir'}/"], ["newdir/", "names a folder"]


def c_export_o_character_device(t):
    if os.geteuid() != 0:
        pytest.skip("a character device can be made in tmp only as root (os.mknod); not root here")
    _, _, res = dataset_with_files(t)
    null = os.stat("/dev/null")
    os.mknod(t / "chardev", stat.S_IFCHR | 0o666, null.st_rdev)  # in tmp; /dev is never written
    return ["export", res, "--to", "ros", "-o", t / "chardev"], ["chardev", "not a regular file"]


def c_export_o_name_too_long(t):
    _, _, res = dataset_with_files(t)
    return ["export", res, "--to", "ros", "-o", t / ("a" * 256)], ["a" * 40]


# ---------------------------------------------------------------- item 16: bad numbers accepted
def c_uncertainty_distance_tiny(t):
    _, _, res = dataset_with_files(t)
    return ["uncertainty", res, "--distance", "1e-300"], ["--distance", "0.001"]


def c_uncertainty_sigma_negative(t):
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "s.json", lambda o: o["covariance"].__setitem__("sigma_px", -1.0))
    return ["uncertainty", bad], ["s.json", "covariance.sigma_px", ">= 0"]


def c_uncertainty_sigma_infinite(t):
    _, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "s.json", lambda o: o["covariance"].__setitem__("sigma_px", 1e999))
    return ["uncertainty", bad], ["s.json", "covariance.sigma_px", "finite number"]


CASES = {name[2:]: f for name, f in sorted(globals().items()) if name.startswith("c_")}


@pytest.mark.parametrize("case", sorted(CASES))
def test_hostile_input_is_one_line_and_touches_nothing(case, tmp_path, monkeypatch, capsys):
    # a 400-digit number is cut, not printed whole
    assert_one_line_error_touching_nothing(CASES[case], tmp_path, monkeypatch, capsys, max_line=600)


# ---------------------------------------------------------------- what is accepted
def test_export_writes_a_255_byte_name(tmp_path, monkeypatch, capsys):
    """Item 15: the longest name the file system takes is written; the temporary name beside it is cut to fit."""
    monkeypatch.chdir(tmp_path)
    _, _, res = dataset_with_files(tmp_path)
    name = "b" * 255
    assert main(["export", str(res), "--to", "ros", "-o", name]) == 0
    assert "camera_matrix" in (tmp_path / name).read_text()
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]
    assert len(os.fsencode(temp_prefix(name, tmp_path))) + 8 + len(".tmp") <= os.pathconf(tmp_path, "PC_NAME_MAX")


def test_atomic_write_of_a_long_name_in_unicode(tmp_path):
    name = "é" * 127  # 254 bytes: cutting the temporary name must not split a character
    atomic_write_text(tmp_path / name, "x")
    assert (tmp_path / name).read_text() == "x" and len(os.listdir(tmp_path)) == 1


def test_uncertainty_maps_a_zero_covariance(tmp_path, monkeypatch, capsys):
    """Item 1's traceback had a second cause: a constant map (noise-free data, sigma 0: 0 px everywhere) made
    matplotlib refuse the contour levels. A zero covariance is positive semi-definite and is drawn."""
    monkeypatch.chdir(tmp_path)
    _, _, res = dataset_with_files(tmp_path)

    def zero(obj):
        c = obj["covariance"]
        c["sigma_px"] = 0.0
        for key in ("intrinsics", "poses"):
            c[key] = (0.0 * np.array(c[key])).tolist()
    bad = edited_json(res, tmp_path / "zero.json", zero)
    capsys.readouterr()
    assert main(["uncertainty", str(bad), "-o", str(tmp_path / "u.png")]) == 0
    assert "median 0 px, max 0 px" in capsys.readouterr().out
    assert (tmp_path / "u.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_explain_writes_a_lesson_folder_with_a_255_byte_name(tmp_path, monkeypatch, capsys):
    """Item 15's cause in the staged folders (render --out, explain -o): the staging name is cut to fit too."""
    monkeypatch.chdir(tmp_path)
    _, obs, _ = dataset_with_files(tmp_path)
    name = "L" * 255
    assert main(["explain", str(obs), "-o", name]) == 0
    assert "lesson.md" in os.listdir(tmp_path / name)


def test_explain_replaces_a_lesson_of_its_own(tmp_path, monkeypatch, capsys):
    """Item 2: a folder that is provably a lesson of ours is replaced whole (a stale plot goes with it)."""
    monkeypatch.chdir(tmp_path)
    _, obs, _ = dataset_with_files(tmp_path)
    assert main(["explain", str(obs), "-o", str(tmp_path / "L")]) == 0
    first = sorted(os.listdir(tmp_path / "L"))
    assert "lesson.md" in first and "lesson.html" in first
    (tmp_path / "L" / "field.png").write_bytes(b"stale plot of an earlier lesson")  # a name a lesson may hold
    assert main(["explain", str(obs), "-o", str(tmp_path / "L")]) == 0
    assert sorted(os.listdir(tmp_path / "L")) == first  # obs has no truth: no field plot, the stale one is gone
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".L.")]


def test_outputs_beside_inputs_are_fine(tmp_path, monkeypatch, capsys):
    """Item 3's rule refuses only the inputs themselves: a new file in the dataset folder is written."""
    monkeypatch.chdir(tmp_path)
    ds, obs, res = dataset_with_files(tmp_path)
    assert main(["export", str(res), "--to", "ros", "-o", str(ds / "camera.yaml")]) == 0
    assert main(["calibrate", str(obs), "-o", str(ds / "again.json")]) == 0
    assert main(["detect", str(ds), "--detector", "oracle", "--quiet"]) == 0
    assert main(["detect", str(ds), "--detector", "oracle", "--quiet"]) == 0  # its own earlier output is replaced


def test_the_covariances_we_write_pass_the_check(tmp_path):
    """Item 1's check must not refuse honest covariances: zhang's on real data (Zhang's five views), also
    rank-deficient ones (fix_aspect ties fx to fy: correlation 1, an eigenvalue 0 to round-off)."""
    from calib.observations import Observations, ViewObservation
    from calib.calibrators.registry import calibrate_observations
    from tests.real_data import load_zhang1998

    try:
        o, i, size = load_zhang1998()
    except Exception as exc:  # noqa: BLE001
        pytest.skip(f"Zhang's 1998 data is not here ({exc})")
    obs = Observations(size, "zhang1998", [ViewObservation(f"v{k}", a, b) for k, (a, b) in enumerate(zip(o, i))])
    for model in ({}, {"skew": True}, {"fix_aspect": True}):
        r = calibrate_observations("zhang", obs, model)
        back = ParameterCovariance.from_json(json.loads(json.dumps(r.covariance.to_json())), r.covariance.n_views)
        np.testing.assert_allclose(back.intrinsics, r.covariance.intrinsics, rtol=1e-15, atol=0)
        assert np.array_equal(back.intrinsics, back.intrinsics.T)


def test_check_covariance_names_what_is_wrong():
    C = np.diag([4.0, 1.0, 0, 0, 0, 0, 0, 0, 0, 0])
    check_covariance(C, "c", PARAM_NAMES)
    C[0, 1] = C[1, 0] = 2.0 * (1 - 1e-12)  # correlation 1 - 1e-12: PSD to round-off
    check_covariance(C, "c", PARAM_NAMES)
    C[0, 1] = C[1, 0] = 2.1  # correlation 1.05
    with pytest.raises(CovarianceFileError, match="not positive semi-definite"):
        check_covariance(C, "c", PARAM_NAMES)
    C = np.diag([4.0, 1.0, 0, 0, 0, 0, 0, 0, 0, 0])
    C[2, 0] = C[0, 2] = 0.5
    with pytest.raises(CovarianceFileError, match="cx has variance 0 but a non-zero covariance"):
        check_covariance(C, "c", PARAM_NAMES)


@pytest.mark.parametrize("value, message", [
    (10**400, "too large"), (True, "got True"), ("2", "got '2'"), (float("inf"), "got inf"), ([1], "got [1]"),
    (None, "got None"), (-1.0, ">= 0"),
], ids=["400 digits", "true", "string", "inf", "list", "null", "negative"])
def test_number_refuses_what_python_would_convert(value, message):
    with pytest.raises(InputError, match=f"f.json: 'x' must be .*{re.escape(message)}"):
        number(value, "f.json: 'x'", lo=0.0)


def test_integer_and_numbers():
    assert integer(3.0, "k") == 3 and isinstance(integer(3.0, "k"), int)
    for bad in ("3", 3.5, float("inf"), [3], False):
        with pytest.raises(InputError, match="k must be an integer"):
            integer(bad, "k")
    assert numbers([[1, 2], [3, 4.5]], "p", (None, 2)).tolist() == [[1, 2], [3, 4.5]]
    assert numbers([], "p", (None, 2)).shape == (0, 2)
    with pytest.raises(InputError, match=r"p must be a finite number at \[1\]\[0\], got True"):
        numbers([[1, 2], [True, 4]], "p", (None, 2))
    with pytest.raises(InputError, match=r"p\[0\] must have 2 entries, got 3"):
        numbers([[1, 2, 3]], "p", (None, 2))
    with pytest.raises(InputError, match="too large"):
        numbers([[10**400, 1]], "p", (None, 2))


def test_output_target_refuses_before_the_work(tmp_path):
    with pytest.raises(InputError, match="names a folder"):
        output_target(f"{tmp_path}/new/", "-o")
    (tmp_path / "in.json").write_text("{}")
    with pytest.raises(InputError, match="an input of this command"):
        output_target(tmp_path / "in.json", "-o", inputs=[tmp_path / "in.json"])
    assert output_target(tmp_path / "out.json", "-o", inputs=[tmp_path / "in.json"]) == tmp_path / "out.json"
    with pytest.raises(InputError, match="nested too deeply"):
        parse_json(DEEP, "x.json")
