"""Hostile input through the CLI (issue 11): every case exits 2 with one line naming the file, key or path,
prints no traceback, and creates or deletes nothing outside what the command owns.

Each case builds its files in a fresh tmp folder (the current folder during the command, so a stray
write anywhere below it shows), snapshots the whole tree, runs ``benchmarks.cli.main`` in-process and
compares the tree afterwards. Nothing here renders: every refusal must come before the work.
Special files (FIFOs) are made in tmp; nothing is written to /dev, /sys or /proc.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import tomli_w

from benchmarks.cli import main
from scenes.spec import load_spec
from tests._fake_dataset import assert_one_line_error_touching_nothing, fake_dataset, snapshot

ORACLE_STUDY = {"name": "tiny", "base": "default", "seed": 1, "trials": 2, "calibrators": ["zhang"],
                "detectors": ["oracle"], "overrides": {"poses": {"views": 4}}}


def spec_file(tmp: Path, **changes) -> Path:
    d = load_spec().to_dict()
    for dotted, value in changes.items():
        section, key = dotted.split(".")
        d[section][key] = value
    p = tmp / "spec.toml"
    p.write_text(tomli_w.dumps(d))
    return p


def study_file(tmp: Path, **changes) -> Path:
    p = tmp / "study.toml"
    p.write_text(tomli_w.dumps({**ORACLE_STUDY, **changes}))
    return p


def dataset_with_files(tmp: Path):
    """A dataset, its oracle observations and a zhang result (made through the CLI)."""
    ds = fake_dataset(tmp / "ds", seed=1, views=5)
    obs, res = tmp / "obs.json", tmp / "res.json"
    assert main(["detect", str(ds), "--detector", "oracle", "--sigma", "0.1", "-o", str(obs), "--quiet"]) == 0
    assert main(["calibrate", str(obs), "-o", str(res)]) == 0
    return ds, obs, res


def edited_json(src: Path, dst: Path, edit) -> Path:
    obj = json.loads(src.read_text())
    edit(obj)
    dst.write_text(json.dumps(obj).replace("Infinity", "1e999"))
    return dst


# Each case: tmp -> (argv, substrings the error line must contain). The files it makes are the user's.
def c_render_spec_plus_user_files(t):
    (t / "P" / "data").mkdir(parents=True)
    (t / "P" / "spec.toml").write_text("name = 'x'")
    (t / "P" / "data" / "mine.csv").write_text("1,2")
    return ["render", "--out", t / "P", "--views", "1", "--size", "160x120", "--spp", "1"], ["P", "data"]


def c_render_truth_plus_user_file(t):
    (t / "P").mkdir()
    (t / "P" / "ground_truth.json").write_text("{}")
    (t / "P" / "notes.txt").write_text("x")
    return ["render", "--out", t / "P", "--views", "1"], ["P", "notes.txt"]


def c_render_over_detected_dataset(t):
    ds = fake_dataset(t / "ds")
    (ds / "observations_sb.json").write_text("{}")
    return ["render", "--out", ds, "--views", "1", "--size", "160x120"], ["ds", "observations_sb.json"]


def c_study_dotdot_fresh(t):
    (t / "results" / "other").mkdir(parents=True)
    (t / "results" / "other" / "trials.sqlite").write_text("x")
    return ["study", study_file(t, name=".."), "--out", t / "results", "--fresh"], ["'name'", "'..'"]


def c_study_dot_fresh(t):
    (t / "results" / "other").mkdir(parents=True)
    (t / "results" / "other" / "trials.sqlite").write_text("x")
    return ["study", study_file(t, name="."), "--out", t / "results", "--fresh"], ["'name'", "'.'"]


def c_render_out_dot(t):
    (t / "mine.txt").write_text("x")
    return ["render", "--out", ".", "--views", "1", "--size", "160x120"], ["current folder"]


def c_detect_o_dir(t):
    ds = fake_dataset(t / "ds")
    (t / "outdir").mkdir()
    return ["detect", ds, "--detector", "oracle", "-o", t / "outdir", "--quiet"], ["outdir", "is a folder"]


def c_detect_o_under_file(t):
    ds = fake_dataset(t / "ds")
    (t / "afile").write_text("x")
    return ["detect", ds, "--detector", "oracle", "-o", t / "afile" / "obs.json"], ["afile", "is a file"]


def c_calibrate_o_dir(t):
    _, obs, _ = dataset_with_files(t)
    (t / "outdir").mkdir()
    return ["calibrate", obs, "-o", t / "outdir"], ["outdir", "is a folder"]


def c_score_json_dir(t):
    ds, _, res = dataset_with_files(t)
    (t / "outdir").mkdir()
    return ["score", ds, res, "--json", t / "outdir"], ["outdir", "is a folder"]


def c_study_out_file(t):
    (t / "afile").write_text("x")
    return ["study", study_file(t), "--out", t / "afile"], ["afile", "not a folder"]


def c_demo_out_file(t):
    (t / "afile").write_text("x")
    return ["demo", "--out", t / "afile", "--views", "1", "--size", "160x120"], ["afile", "not a folder"]


def c_render_huge_size(t):
    return ["render", "--out", t / "ds", "--size", "20000x20000"], ["20000x20000", "ZHANGBENCH_MAX_PIXELS"]


def c_spec_exposure(t):
    return ["render", spec_file(t, **{"sensor.exposure": 1e300}), "--out", t / "ds"], ["spec.toml", "sensor.exposure"]


def c_render_spp(t):
    return ["render", "--out", t / "ds", "--size", "160x120", "--spp", "1000000"], ["render.spp", "2^32"]


def c_study_corrupt_store(t):
    (t / "results" / "tiny").mkdir(parents=True)
    (t / "results" / "tiny" / "trials.sqlite").write_bytes(b"garbage" * 500)
    return ["study", study_file(t), "--out", t / "results"], ["trials.sqlite", "--fresh"]


def c_regress_bad_baseline(t):
    (t / "base.json").write_text("{ not json")
    return ["regress", "--baseline", t / "base.json"], ["base.json", "not valid JSON"]


def c_regress_wrong_baseline(t):
    (t / "base.json").write_text(json.dumps({"format": "zhangbench.baseline/1", "studies": {"x": {"rows": 3}}}))
    return ["regress", "--baseline", t / "base.json"], ["base.json", "studies.x"]


def c_study_cache_file(t):
    (t / "cachefile").write_text("x")
    return ["study", study_file(t), "--out", t / "results", "--cache", t / "cachefile"], ["cachefile", "not a folder"]


def c_study_absurd_trials(t):
    return ["study", study_file(t, trials=100_000_000), "--out", t / "results"], ["study.toml", "100,000,000"]


def c_score_other_dataset(t):
    _, _, res = dataset_with_files(t)
    other = fake_dataset(t / "other", seed=2, views=5)
    return ["score", other, res], ["res.json", "another dataset", "--force"]


def c_score_infinite_rvec(t):
    ds, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "bad.json", lambda r: r["views"][0].__setitem__("rvec", [float("inf"), 0, 0]))
    return ["score", ds, bad], ["bad.json", "rvec"]


def c_score_no_views(t):
    ds, _, res = dataset_with_files(t)
    bad = edited_json(res, t / "bad.json", lambda r: r.__setitem__("views", []))
    return ["score", ds, bad], ["bad.json", "views"]


def c_calibrate_bool_points(t):
    _, obs, _ = dataset_with_files(t)
    bad = edited_json(obs, t / "bad.json", lambda o: o["views"][0]["image_points"].__setitem__(0, [True, False]))
    return ["calibrate", bad], ["bad.json", "image_points", "point 0"]


def c_calibrate_far_points(t):
    _, obs, _ = dataset_with_files(t)
    bad = edited_json(obs, t / "bad.json", lambda o: o["views"][0]["image_points"].__setitem__(3, [5000.0, 9000.0]))
    return ["calibrate", bad], ["bad.json", "point 3", "outside"]


def c_study_unknown_metric(t):
    return ["study", study_file(t, plot={"metrics": ["no_such_metric"]}), "--out", t / "r"], ["no_such_metric", "known"]


def c_detect_o_fifo(t):
    ds = fake_dataset(t / "ds")
    os.mkfifo(t / "fifo")
    return ["detect", ds, "--detector", "oracle", "-o", t / "fifo", "--quiet"], ["fifo", "not a regular file"]


def c_calibrate_o_fifo(t):
    _, obs, _ = dataset_with_files(t)
    os.mkfifo(t / "fifo")
    return ["calibrate", obs, "-o", t / "fifo"], ["fifo", "not a regular file"]


def c_spec_is_folder(t):
    (t / "specdir").mkdir()
    return ["render", t / "specdir", "--out", t / "ds"], ["specdir", "is a folder"]


def c_spec_huge_image(t):
    return ["render", spec_file(t, **{"camera.image_size": [100000, 100000]}), "--out", t / "ds"], ["camera.image_size"]


def c_spec_off_centre(t):
    return ["render", spec_file(t, **{"camera.cy": 5000.0}), "--out", t / "ds"], ["camera.cy", "outside the image"]


def c_spec_skew(t):
    return ["render", spec_file(t, **{"camera.skew": 1e12}), "--out", t / "ds"], ["camera.skew"]


def c_spec_tiny_fx(t):
    return ["render", spec_file(t, **{"camera.fx": 1e-300}), "--out", t / "ds"], ["camera.fx", "field of view"]


def c_spec_many_views(t):
    return ["render", spec_file(t, **{"poses.views": 1_000_000}), "--out", t / "ds"], ["poses.views", "10000"]


def c_render_many_views(t):
    return ["render", "--out", t / "ds", "--views", "1000000"], ["poses.views", "MAX_VIEWS"]


# The commands added after the sweep (export, uncertainty, bound, explain) refuse their outputs the same way.
def c_export_o_dir(t):
    _, _, res = dataset_with_files(t)
    (t / "outdir").mkdir()
    return ["export", res, "--to", "ros", "-o", t / "outdir"], ["outdir", "is a folder"]


def c_uncertainty_o_dir(t):
    _, _, res = dataset_with_files(t)
    (t / "outdir").mkdir()
    return ["uncertainty", res, "-o", t / "outdir"], ["outdir", "is a folder"]


def c_uncertainty_o_fifo(t):
    _, _, res = dataset_with_files(t)
    os.mkfifo(t / "fifo")
    return ["uncertainty", res, "-o", t / "fifo"], ["fifo", "not a regular file"]


def c_bound_o_dir(t):
    ds = fake_dataset(t / "ds")
    (t / "outdir").mkdir()
    return ["bound", ds, "-o", t / "outdir"], ["outdir", "is a folder"]


def c_explain_o_file(t):
    _, obs, _ = dataset_with_files(t)
    (t / "afile").write_text("x")
    return ["explain", obs, "-o", t / "afile"], ["afile", "not a folder"]


CASES = {name[2:]: f for name, f in sorted(globals().items()) if name.startswith("c_")}


@pytest.mark.parametrize("case", sorted(CASES))
def test_hostile_input_is_one_line_and_touches_nothing(case, tmp_path, monkeypatch, capsys):
    assert_one_line_error_touching_nothing(CASES[case], tmp_path, monkeypatch, capsys)


def test_a_second_study_run_is_refused_and_touches_nothing(tmp_path, monkeypatch, capsys):
    """Item 8 through the CLI: the lock is held by another process."""
    monkeypatch.chdir(tmp_path)
    folder = tmp_path / "results" / "tiny"
    folder.mkdir(parents=True)
    spec = study_file(tmp_path)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, time\n"
         f"f = open({str(folder / '.lock')!r}, 'a+'); fcntl.flock(f, fcntl.LOCK_EX); f.write('process 4242'); "
         "f.flush(); print('held', flush=True); time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        before = snapshot(tmp_path)
        code = main(["study", str(spec), "--out", str(tmp_path / "results"), "--quiet", "--workers", "1"])
        cap = capsys.readouterr()
        lines = cap.err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and "process 4242" in lines[0] and "results/tiny" in lines[0]
        assert snapshot(tmp_path) == before
    finally:
        holder.kill()
        holder.wait()


def test_dash_writes_standard_output_only(tmp_path, monkeypatch, capsys):
    """`-o -` (and `--json -`) write JSON to stdout and nothing to disk; the human summary goes to stderr."""
    monkeypatch.chdir(tmp_path)
    ds, obs, res = dataset_with_files(tmp_path)
    before = snapshot(tmp_path)
    capsys.readouterr()
    for argv in (["detect", ds, "--detector", "oracle", "-o", "-", "--quiet"], ["calibrate", obs, "-o", "-"],
                 ["score", ds, res, "--json", "-"]):
        assert main([str(a) for a in argv]) == 0
        out = capsys.readouterr().out
        assert isinstance(json.loads(out), dict), argv
    assert snapshot(tmp_path) == before


def test_a_study_path_that_is_a_folder(tmp_path, capsys):
    (tmp_path / "studydir").mkdir()
    assert main(["study", str(tmp_path / "studydir"), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "studydir is a folder" in err and len(err.strip().splitlines()) == 1
    assert sorted(os.listdir(tmp_path)) == ["studydir"]
