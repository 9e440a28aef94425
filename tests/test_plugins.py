"""Plug-in calibrators and detectors (calib/plugins.py): entry points and cmd: programs, and how they fail.

Every broken plug-in (import error, non-zero exit, timeout, wrong output, NaN)
must raise a PluginError naming the reason, and inside a study fail that
trial's calibrator only, never the study.
"""

from __future__ import annotations

import importlib.metadata
import os
import re
import shlex
import sys
import textwrap
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from _synthetic_board import render_board  # noqa: E402

from calib import plugins  # noqa: E402
from calib.calibrators.plugins import calibrator_names  # noqa: E402
from calib.detection.plugins import detector_names  # noqa: E402
from calib.detection.detect import DetectionWarning, detect_dataset  # noqa: E402
from calib.calibrators.registry import calibrate_observations  # noqa: E402
from calib.result import CalibrationResult  # noqa: E402
from scenes.camera import Camera, project  # noqa: E402
from scenes.errors import InputError  # noqa: E402
from scenes.poses import pose_from_angles  # noqa: E402
from scenes.spec import load_spec, rng_for  # noqa: E402
from scenes.target import Chessboard  # noqa: E402
from scenes.truth import GroundTruth, ViewTruth, make_ground_truth, write_ground_truth  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / "examples" / "plugins" / "opencv_calibrator.py"
DETECTOR = Path(__file__).resolve().parent / "plugins" / "zb_detector.py"
PY = shlex.quote(sys.executable)


def example_cmd(*extra: str) -> str:
    return f"cmd:{PY} {shlex.quote(str(EXAMPLE))} {{observations}} {{output}} --model {{model}} " + " ".join(extra)


def py_cmd(code: str, kind: str = "calibrator", timeout: float | None = None) -> str:
    """A cmd: plug-in that runs ``code`` with ``sys.argv[1:]`` = the placeholders' paths."""
    args = "{observations} {output}" if kind == "calibrator" else "{image} {output}"
    head = "cmd" if timeout is None else f"cmd[timeout={timeout:g}]"
    return f"{head}:{PY} -c {shlex.quote(textwrap.dedent(code))} {args}"


@pytest.fixture(scope="module")
def observations():
    from calib.detection.detect import oracle_observations

    spec = load_spec("default")
    truth = make_ground_truth(spec)
    return truth, oracle_observations(truth, 0.1, rng_for(5, "oracle"))


# ------------------------------------------------------------------ calibrators


def test_example_program_matches_the_builtin_opencv(observations):
    _, obs = observations
    ext = calibrate_observations(example_cmd(), obs)
    ref = calibrate_observations("opencv", obs)
    assert ext.method == example_cmd() and ext.message.startswith("[opencv-example]") and ext.view_names == obs.names
    # Same algorithm (cv2.calibrateCamera) on the same points; only the stopping rule differs
    # (ours 1e-12 relative, the built-in's its own): a far smaller difference than the
    # parameters' reported standard deviation (~0.5 px with 0.1 px corner noise).
    for p in ("fx", "fy", "cx", "cy"):
        assert abs(getattr(ext.camera, p) - getattr(ref.camera, p)) < 0.01 * ref.stddev[p], p
    assert abs(ext.rms - ref.rms) < 1e-6


def test_model_flags_reach_the_program(observations):
    _, obs = observations
    res = calibrate_observations(example_cmd(), obs, {"radial": 2, "tangential": False})
    assert res.camera.dist[4] == 0.0 and res.camera.dist[2] == res.camera.dist[3] == 0.0
    worse = calibrate_observations(example_cmd("--noise-px", "2"), obs)
    assert abs(worse.camera.fx - res.camera.fx) > 0.1  # the deliberate perturbation is visible


@pytest.mark.parametrize(
    "code, reason",
    [
        ("import sys; print('lens model exploded', file=sys.stderr); sys.exit(3)", r"exit status 3.*lens model exploded"),
        ("import sys; open(sys.argv[2], 'w').write('{not json')", r"not valid JSON"),
        ("import sys, json; json.dump({'format': 'x'}, open(sys.argv[2], 'w'))", r"'format' must be"),
        ("pass", r"wrote no output file"),
        (
            # A calibration file whose fx is NaN (Python's json writes NaN).
            """
            import sys, json
            obs = json.load(open(sys.argv[1]))
            cam = {"image_size": obs["image_size"], "fx": float("nan"), "fy": 1.0, "cx": 1.0, "cy": 1.0}
            views = [{"name": v["name"], "rvec": [0, 0, 0], "tvec": [0, 0, 1]} for v in obs["views"]]
            json.dump({"format": "zhangbench.calibration/1", "method": "m", "camera": cam, "rms_px": 0.1,
                       "views": views}, open(sys.argv[2], "w"))
            """,
            r"camera.fx is nan|not a finite number",
        ),
        (
            """
            import sys, json
            obs = json.load(open(sys.argv[1]))
            cam = {"image_size": obs["image_size"], "fx": 1.0, "fy": 1.0, "cx": 1.0, "cy": 1.0}
            views = [{"name": v["name"], "rvec": [0, 0, 0], "tvec": [0, 0, 1]} for v in obs["views"][1:]]
            json.dump({"format": "zhangbench.calibration/1", "method": "m", "camera": cam, "rms_px": 0.1,
                       "views": views}, open(sys.argv[2], "w"))
            """,
            r"returned \d+ views, the observations have",
        ),
    ],
    ids=["exit", "json", "format", "no-output", "nan", "views"],
)
def test_broken_program_raises_with_the_reason(observations, code, reason):
    _, obs = observations
    with pytest.raises(plugins.PluginError, match=reason):
        calibrate_observations(py_cmd(code), obs)


def test_program_that_hangs_is_killed_at_its_time_limit(observations):
    import time

    _, obs = observations
    t0 = time.perf_counter()
    with pytest.raises(plugins.PluginError, match=r"timed out after 0.5 s.*started"):
        calibrate_observations(py_cmd("import sys, time; print('started', file=sys.stderr, flush=True); time.sleep(60)",
                                      timeout=0.5), obs)
    assert time.perf_counter() - t0 < 20


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").read_text().split(") ")[-1][0] != "Z"  # a zombie is dead


@pytest.mark.parametrize("then", ["exit", "hang"])
def test_detached_child_neither_holds_the_command_past_its_limit_nor_survives(tmp_path, observations, then):
    """Issue 21 item 5: a child in its own session (``setsid``) keeps the plug-in's stderr open.

    Before the fix the command waited on that pipe for the child's 25 s and then
    said "timed out"; it must end at the program's own end (``exit``) or at its
    limit (``hang``), and the escaped child must be killed too.
    """
    import time

    _, obs = observations
    pid_file = tmp_path / "child.pid"
    code = f"""
        import subprocess, sys, time
        child = subprocess.Popen(["setsid", "sleep", "25"])  # inherits stdout and stderr
        open({str(pid_file)!r}, "w").write(str(child.pid))
        print("spawned", file=sys.stderr, flush=True)
        if {then!r} == "hang":
            time.sleep(60)
    """
    t0 = time.perf_counter()
    reason = r"wrote no output file.*spawned" if then == "exit" else r"timed out after 2 s.*spawned"
    with pytest.raises(plugins.PluginError, match=reason):
        calibrate_observations(py_cmd(code, timeout=2), obs)
    assert time.perf_counter() - t0 < 15  # a hang would be the child's 25 s (or the program's 60 s)
    child = int(pid_file.read_text())
    for _ in range(50):  # SIGKILL is delivered asynchronously
        if not _alive(child):
            break
        time.sleep(0.1)
    assert not _alive(child), "the plug-in's detached child outlived the plug-in"


def test_huge_one_line_stderr_is_cut_and_says_how_much(observations):
    """Issue 21 item 14: 10 MB of stderr on one line must not become a 10 MB error line."""
    _, obs = observations
    code = "import sys; sys.stderr.write('x' * 10_000_000 + ' the end'); sys.exit(1)"
    with pytest.raises(plugins.PluginError, match=r"exit status 1") as err:
        calibrate_observations(py_cmd(code), obs)
    msg = str(err.value)
    assert len(msg) < 2000 and "\n" not in msg
    cut = re.search(r"([\d,]+) characters? cut", msg)
    assert cut, msg
    # exactly what was left out: the whole line but the quoted end
    assert int(cut.group(1).replace(",", "")) == 10_000_000 + len(" the end") - plugins.STDERR_CHARS
    assert msg.rstrip().endswith("the end")


_BIG_RESULT = """
    import sys, json
    obs = json.load(open(sys.argv[1]))
    cam = {{"image_size": obs["image_size"], "fx": 300.0, "fy": 300.0, "cx": 160.0, "cy": 120.0}}
    views = [{{"name": v["name"], "rvec": [0, 0, 0], "tvec": [0, 0, 1]}} for v in obs["views"]]
    text = json.dumps({{"format": "zhangbench.calibration/1", "method": "m", "camera": cam, "rms_px": 0.5,
                       "views": views}})
    open(sys.argv[2], "w").write(text.replace({old!r}, {new}))
"""


@pytest.mark.parametrize(
    "old, new, reason",
    [
        ('"rms_px": 0.5', '\'"rms_px": \' + "9" * 5000', r"not valid JSON.*digits"),
        ('"rms_px": 0.5', '\'"rms_px": \' + "9" * 400', r"rms_px|not a valid calibration"),
        ('"fx": 300.0', '\'"fx": \' + "[" * 100_000 + "]" * 100_000', r"not valid JSON.*nest"),
    ],
    ids=["5000-digits", "400-digits", "deep-nesting"],
)
def test_unreadable_program_output_is_a_plugin_error_with_the_reason(observations, old, new, reason):
    """Issue 21 item 9: every failure to read a plug-in's output is a PluginError (that trial's failure)."""
    _, obs = observations
    with pytest.raises(plugins.PluginError, match=reason):
        calibrate_observations(py_cmd(_BIG_RESULT.format(old=old, new=new)), obs)


@pytest.mark.parametrize(
    "name, reason",
    [
        ("cmd:", "empty command"),
        ("cmd:prog {observations}", r"must contain \{output\}"),
        ("cmd:prog {observations} {output} {frobnicate}", r"unknown placeholder \{frobnicate\}"),
        ("cmd:prog '{observations} {output}", "cannot split"),
        ("cmd[timeout=-1]:prog {observations} {output}", "timeout must be a positive"),
        ("cmd:/no/such/program {observations} {output}", "program not found"),
    ],
)
def test_bad_command_lines(observations, name, reason):
    _, obs = observations
    with pytest.raises(plugins.PluginError, match=reason):
        calibrate_observations(name, obs)


def test_placeholders_are_substituted_without_a_shell(tmp_path, observations):
    # No shell: ';' and '$HOME' reach the program as plain arguments, and nothing else runs.
    _, obs = observations
    marker = tmp_path / "marker"
    code = """
        import sys, shutil
        assert sys.argv[3:] == [';', 'touch', sys.argv[5], '$HOME'], sys.argv
        raise SystemExit(7)
    """
    name = py_cmd(code) + f" ';' touch {shlex.quote(str(marker))} '$HOME'"
    with pytest.raises(plugins.PluginError, match="exit status 7"):
        calibrate_observations(name, obs)
    assert not marker.exists()


# ------------------------------------------------------------------ entry points


class _EP:
    """A stand-in for importlib.metadata.EntryPoint."""

    def __init__(self, name, value, obj=None, error=None):
        self.name, self.value, self._obj, self._error = name, value, obj, error

    def load(self):
        if self._error:
            raise self._error
        return self._obj


def _fake_entry_points(monkeypatch, group_eps: dict):
    seen = []

    def fake(*, group):
        seen.append(group)
        return group_eps.get(group, [])

    monkeypatch.setattr(importlib.metadata, "entry_points", fake)
    return seen


def test_entry_point_calibrator_runs_like_a_builtin(monkeypatch, observations):
    truth, obs = observations
    calls = []

    def mycal(o, model):
        calls.append(model)
        return calibrate_observations("opencv", o, model)

    seen = _fake_entry_points(monkeypatch, {"zhangbench.calibrators": [_EP("mycal", "pkg:mycal", mycal)]})
    res = calibrate_observations("mycal", obs, {"radial": 2})
    assert isinstance(res, CalibrationResult) and calls[0]["radial"] == 2 and calls[0]["skew"] is False
    assert "zhangbench.calibrators" in seen


@pytest.mark.parametrize(
    "ep, reason",
    [
        (_EP("mycal", "nopkg:f", error=ModuleNotFoundError("No module named 'nopkg'")), r"cannot be loaded.*nopkg"),
        (_EP("mycal", "pkg:f", obj=lambda o, m: 42), "returned int, expected a CalibrationResult"),
        (_EP("mycal", "pkg:f", obj=lambda o, m: 1 / 0), "raised ZeroDivisionError"),
    ],
    ids=["import-error", "wrong-type", "raises"],
)
def test_broken_entry_point_raises_with_the_reason(monkeypatch, observations, ep, reason):
    _, obs = observations
    _fake_entry_points(monkeypatch, {"zhangbench.calibrators": [ep]})
    with pytest.raises(plugins.PluginError, match=reason):
        calibrate_observations("mycal", obs)


def test_entry_point_returning_nan_poses(monkeypatch, observations):
    _, obs = observations

    def nan_pose(o, model):
        res = calibrate_observations("opencv", o, model)
        res.tvecs[2] = np.array([np.nan, 0.0, 1.0])
        return res

    _fake_entry_points(monkeypatch, {"zhangbench.calibrators": [_EP("mycal", "pkg:f", nan_pose)]})
    with pytest.raises(plugins.PluginError, match=r"view 2 .*not finite"):
        calibrate_observations("mycal", obs)


def test_real_entry_point_lookup_uses_the_group_names(tmp_path, monkeypatch, observations):
    # A real installed distribution (a .dist-info folder on sys.path, as pip leaves it):
    # importlib.metadata finds it only under the documented group names.
    _, obs = observations
    (tmp_path / "zb_fake_plugin.py").write_text(textwrap.dedent("""
        from calib.calibrators.registry import calibrate_observations
        def calibrate(observations, model):
            return calibrate_observations("zhang", observations, model)
        def detect(image, target):
            raise RuntimeError("not used")
    """))
    info = tmp_path / "zb_fake_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: zb-fake-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[zhangbench.calibrators]\nfakecal = zb_fake_plugin:calibrate\n\n[zhangbench.detectors]\nfakedet = zb_fake_plugin:detect\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    assert plugins.CALIBRATOR_GROUP == "zhangbench.calibrators" and plugins.DETECTOR_GROUP == "zhangbench.detectors"
    assert "fakecal" in calibrator_names() and "fakedet" in detector_names()
    assert "fakecal" not in detector_names()
    res = calibrate_observations("fakecal", obs)
    assert res.method == "fakecal" and len(res.view_names) == len(obs.views)


# -------------------------------------------------------------------- detectors

CAM = Camera((320, 240), 300.0, 300.0, 161.1, 119.3, 0.0, (-0.2, 0.05, 0.0005, -0.0003, 0.0))  # small: quick to rasterise
BOARD = Chessboard(9, 6, 0.025)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Three views of a numpy-rasterised board (tests/_synthetic_board.py) and one image without a board."""
    import math

    root = tmp_path_factory.mktemp("plugin-dataset")
    views = []
    for i in range(4):
        rvec, tvec = pose_from_angles(BOARD, math.radians(25), math.radians(40 + 70 * i), math.radians(10 * i),
                                      np.array([0.01, -0.005, 0.42]))
        uv = project(BOARD.object_points(), rvec, tvec, CAM)
        views.append(ViewTruth(f"view_{i:03d}", rvec, tvec, BOARD.object_points(), uv, np.ones(len(uv), bool)))
    gt = GroundTruth(CAM, BOARD, views)
    write_ground_truth(root / "ground_truth.json", gt)
    (root / "images").mkdir()
    for i, v in enumerate(gt.views):
        img = render_board(CAM, BOARD, v.rvec, v.tvec) if i != 3 else np.full((240, 320), 200, np.uint8)
        cv2.imwrite(str(root / "images" / f"{v.name}.png"), img)
    return root, gt


def det_cmd(*extra):
    return f"cmd:{PY} {shlex.quote(str(DETECTOR))} {{image}} {{output}} {{cols}} {{rows}} " + " ".join(extra)


def test_cmd_detector_gives_the_builtin_result(dataset):
    root, gt = dataset
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DetectionWarning)
        ref = detect_dataset(root, "sb")
        ext = detect_dataset(root, det_cmd())
    assert ext.names == ref.names == ["view_000", "view_001", "view_002"]
    assert [n for n, _ in ext.dropped] == ["view_003"] and "board not found" in ext.dropped[0][1]
    for a, b in zip(ext.views, ref.views):
        np.testing.assert_array_equal(a.image_points, b.image_points)  # JSON round trip of float64 is exact
        np.testing.assert_array_equal(a.object_points, b.object_points)


def test_cmd_detector_partial_board_keeps_its_ids(dataset):
    root, _ = dataset
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DetectionWarning)
        ext = detect_dataset(root, det_cmd("--partial", "10"))
    assert all(len(v.image_points) == 10 for v in ext.views)
    np.testing.assert_array_equal(ext.views[0].object_points, BOARD.object_points()[:10])


@pytest.mark.parametrize("bad, reason", [("exit", "exit status 4.*camera driver"), ("nan", "image point 3 is not finite"),
                                         ("format", "zhangbench.corners/1"), ("count", "53 image points, the board has 54"),
                                         # Issue 21 item 17: JSON booleans and strings are not coordinates, and a
                                         # corner 1e9 px away is not in the 320 x 240 image.
                                         ("bool", r"image point 2: true is not a number"),
                                         ("str", r'image point 4: "12.5" is not a number'),
                                         ("far", r"image point 5 \(1e\+09, 100\) is outside the 320 x 240 image")])
def test_broken_cmd_detector_fails_the_detection_with_the_reason(dataset, bad, reason):
    root, _ = dataset
    with pytest.raises(plugins.PluginError, match=reason):
        detect_dataset(root, det_cmd("--bad", bad))


def test_entry_point_detector(monkeypatch, dataset):
    from calib.detection.detect import detect_image

    root, _ = dataset

    def mydet(image, target):
        uv = detect_image(image, target, "classic")
        return uv[5:], np.arange(5, target.n_points)

    def nan_det(image, target):
        return np.full((target.n_points, 2), np.nan)

    def bool_det(image, target):
        return np.ones((target.n_points, 2), bool)

    _fake_entry_points(monkeypatch, {"zhangbench.detectors": [_EP("mydet", "p:d", mydet), _EP("nandet", "p:n", nan_det),
                                                                 _EP("booldet", "p:b", bool_det)]})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DetectionWarning)
        obs = detect_dataset(root, "mydet")
    assert len(obs.views) == 3 and all(len(v.image_points) == BOARD.n_points - 5 for v in obs.views)
    assert "found no 9x6 chessboard" in obs.dropped[0][1]  # a DetectionError from the plug-in drops the view
    with pytest.raises(plugins.PluginError, match="not finite"):
        detect_dataset(root, "nandet")
    with pytest.raises(plugins.PluginError, match="image point 0.*not a number"):
        detect_dataset(root, "booldet")
    with pytest.raises(InputError, match="detector must be one of"):
        detect_dataset(root, "nosuchdet")


# ---------------------------------------------------------------------- studies


def test_study_runs_the_example_and_survives_broken_plugins(tmp_path):
    from benchmarks.runner import run_study
    from benchmarks.store import Store
    from benchmarks.study import parse_study
    from benchmarks.summary import summarize

    good = example_cmd()
    crash = py_cmd("import sys; print('segfault in my solver', file=sys.stderr); sys.exit(139)")
    hang = py_cmd("import time; time.sleep(60)", timeout=0.5)
    study = parse_study({
        "name": "plugins", "seed": 1, "trials": 2, "calibrators": ["opencv", good, crash, hang],
        "detectors": ["oracle"], "overrides": {"poses": {"views": 5}},
    })
    summary = run_study(study, tmp_path / "out", workers=1, progress=False)
    assert summary.ran == 2  # both trials ran to the end: the study goes on
    with Store(tmp_path / "out" / "trials.sqlite", study) as store:
        rows = summarize(store.rows(), list(study.calibrators))
    by = {r["calibrator"]: r for r in rows}
    assert by["opencv"]["ok"] == by[good]["ok"] == 2
    # Same algorithm: the example's projection error equals the built-in's to far below its size.
    a, b = by["opencv"]["metrics"]["proj_rms_px"]["median"], by[good]["metrics"]["proj_rms_px"]["median"]
    assert abs(a - b) < 1e-3 * a
    crash_error, hang_error = next(iter(by[crash]["errors"])), next(iter(by[hang]["errors"]))  # numbers shown as #
    assert by[crash]["failed"] == 2 and "exit status #" in crash_error and "segfault in my solver" in crash_error
    assert by[hang]["failed"] == 2 and "timed out" in hang_error


def test_study_validates_plugin_names():
    from benchmarks.study import StudyError, parse_study

    base = {"name": "s", "trials": 1, "overrides": {"poses": {"views": 5}}}
    parse_study({**base, "detectors": [det_cmd()], "calibrators": [example_cmd()]})
    with pytest.raises(StudyError, match=r"calibrators: .*must contain \{output\}"):
        parse_study({**base, "calibrators": ["cmd:prog {observations}"]})
    with pytest.raises(StudyError, match=r"detectors: .*must contain \{image\}"):
        parse_study({**base, "detectors": ["cmd:prog {output}"]})
    with pytest.raises(StudyError, match="unknown calibrator 'nosuch'"):
        parse_study({**base, "calibrators": ["nosuch"]})
