"""`zhangbench render` never loses a user's files and never leaves half-done output (issue 11, items 1, 3, 5-7, 13).

Refusals happen before anything is rendered, so most tests here need no Mitsuba; the SIGTERM test renders
a small dataset in a subprocess.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from benchmarks.cli import main
from renderer.writers import StagedFolder, check_output_folder, not_our_dataset
from scenes.errors import OutputError
from scenes.io import owner_tag
from tests._fake_dataset import fake_dataset, snapshot

REPO = Path(__file__).resolve().parent.parent


def render(args, capsys):
    code = main(["render", "--quiet", *map(str, args)])
    return code, capsys.readouterr()


def one_error_line(cap, command: str = "render") -> str:
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"zhangbench {command}: error:"), cap.err
    assert "Traceback" not in cap.err
    return lines[0]


# ------------------------------------------------------------------ item 1


def test_a_complete_dataset_of_ours_is_recognised(tmp_path):
    ds = fake_dataset(tmp_path / "ds", exr=True)
    assert not_our_dataset(ds) == ""
    check_output_folder(ds)  # replaceable


@pytest.mark.parametrize("extra", ["notes.txt", "observations_sb.json", "images/mine.png", "sub/"])
def test_a_dataset_holding_anything_else_is_not_ours(tmp_path, capsys, extra):
    """Item 1: a folder with spec.toml or ground_truth.json plus the user's files was replaced (files lost)."""
    ds = fake_dataset(tmp_path / "ds")
    target = ds / extra.rstrip("/")
    if extra.endswith("/"):
        target.mkdir()
        (target / "keep.txt").write_text("keep")
    else:
        target.write_text("keep me")
    before = snapshot(tmp_path)
    code, cap = render(["--out", ds, "--views", "1", "--size", "160x120", "--spp", "1"], capsys)
    assert code == 2
    line = one_error_line(cap)
    assert str(ds) in line and Path(extra.rstrip("/")).name in line
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("marker", ["spec.toml", "ground_truth.json"])
def test_one_marker_file_does_not_make_a_dataset(tmp_path, capsys, marker):
    out = tmp_path / "mine"
    out.mkdir()
    (out / marker).write_text("mine")
    (out / "thesis.tex").write_text("mine")
    before = snapshot(tmp_path)
    code, cap = render(["--out", out, "--views", "1", "--size", "160x120", "--spp", "1"], capsys)
    assert code == 2 and "thesis.tex" in one_error_line(cap)
    assert snapshot(tmp_path) == before


def test_a_symbolic_link_is_not_replaced(tmp_path):
    ds = fake_dataset(tmp_path / "ds")
    (tmp_path / "link").symlink_to(ds)
    with pytest.raises(OutputError, match="symbolic link"):
        check_output_folder(tmp_path / "link")


def test_the_folder_is_checked_again_before_it_is_replaced(tmp_path):
    """A file the user puts into the old dataset while the new one renders is not lost."""
    ds = fake_dataset(tmp_path / "ds")
    with pytest.raises(OutputError, match="late.txt"):
        with StagedFolder(ds) as stage:
            stage.write_text("spec.toml", "new")
            (ds / "late.txt").write_text("arrived while rendering")
    assert (ds / "late.txt").read_text() == "arrived while rendering"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


# ------------------------------------------------------------------ item 3


@pytest.mark.parametrize("out", [".", "..", "/"])
def test_out_dot_is_refused_before_rendering(tmp_path, capsys, monkeypatch, out):
    """Item 3: `--out .` rendered, failed renaming `.`, and left a complete `..XXXX.partial` beside it."""
    work = tmp_path / "work"
    work.mkdir()
    (work / "mine.txt").write_text("keep")
    monkeypatch.chdir(work)
    before = snapshot(tmp_path)
    code, cap = render(["--out", out, "--views", "1", "--size", "160x120", "--spp", "1"], capsys)
    assert code == 2 and "folder" in one_error_line(cap)
    assert snapshot(tmp_path) == before


# ------------------------------------------------------------------ items 5 and 7


def test_an_image_past_the_pixel_limit_is_refused_with_the_limit(tmp_path, capsys):
    """Item 5: --size 100000x100000 allocated several GB within a second."""
    code, cap = render(["--out", tmp_path / "ds", "--size", "20000x20000"], capsys)
    line = one_error_line(cap)
    assert code == 2 and "67,108,864" in line and "ZHANGBENCH_MAX_PIXELS" in line
    code, cap = render(["--out", tmp_path / "ds", "--size", "100000x100000"], capsys)
    assert code == 2 and "camera.image_size 100000x100000 has a side above 65536" in one_error_line(cap)
    assert os.listdir(tmp_path) == []


def test_the_memory_estimate_is_checked(monkeypatch):
    from renderer import dataset
    from scenes.spec import load_spec

    spec = load_spec().with_overrides(size=(4000, 3000))
    monkeypatch.setattr(dataset, "available_memory_bytes", lambda: 0.5e9)
    with pytest.raises(dataset.RenderBudgetError, match=r"needs about 1\.5 GB.*0\.5 GB"):
        dataset.check_render_budget(spec)


def test_spp_past_one_mitsuba_pass_is_refused(tmp_path, capsys):
    """Item 7: --spp 1000000 ended in Mitsuba's `sample_count should be a multiple of samples_per_wavefront`."""
    code, cap = render(["--out", tmp_path / "ds", "--size", "160x120", "--spp", "1000000"], capsys)
    line = one_error_line(cap)
    # 160 x 120 x spp <= 2^32 - 1: at most 223696 spp; the stratified sampler needs a square: 472^2
    assert code == 2 and "render.spp = 1000000" in line and "2^32" in line and "223696" in line and "222784" in line
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------------ item 6


def test_exposure_beyond_the_poisson_draw_is_refused_at_parse_time(tmp_path, capsys):
    """Item 6: exposure = 1e300 ended in numpy's `lam value too large`."""
    from tests.test_render_dataset import write_spec

    spec = write_spec(tmp_path / "s.toml", sensor__exposure=1e300)
    code, cap = render([spec, "--out", tmp_path / "ds", "--size", "160x120"], capsys)
    line = one_error_line(cap)
    assert code == 2 and "sensor.exposure" in line and "9.2e18" in line


def test_the_noise_model_itself_refuses_an_undrawable_mean():
    from renderer.noise import expose
    from scenes.errors import InputError
    from scenes.spec import SensorSpec

    with pytest.raises(InputError, match="sensor.exposure"):
        expose(np.full((2, 2), 1e10), SensorSpec(exposure=1e6, full_well_e=1e6), np.random.default_rng(0))


# ------------------------------------------------------------------ item 13


def test_stale_partials_of_dead_processes_are_swept_at_the_next_render(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    host = owner_tag().rsplit("-", 1)[0]
    stale = tmp_path / f".ds.{host}-{int(dead.stdout)}.x1.partial"
    (stale / "images").mkdir(parents=True)
    (stale / "images" / "view_000.png").write_bytes(b"half")
    alive = tmp_path / f".ds.{owner_tag()}.x2.partial"
    alive.mkdir()
    with StagedFolder(tmp_path / "ds") as stage:
        stage.write_text("spec.toml", "x")
    assert not stale.exists() and alive.exists() and (tmp_path / "ds" / "spec.toml").is_file()


def test_sigterm_during_render_leaves_nothing(variant_llvm, tmp_path):
    """Item 13: SIGTERM during `render` left `.NAME.XXXX.partial`; now it cleans up like Ctrl-C (exit 143)."""
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "benchmarks.cli", "render", "--quiet", "--out", str(out), "--views", "40",
           "--size", "320x240", "--spp", "16"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline:  # wait until the first image is in the staging folder
        if list(tmp_path.glob(".ds.*.partial/images/*.png")):
            break
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "terminated" in err and "Traceback" not in err
    assert os.listdir(tmp_path) == []


def test_sigterm_inside_a_render_op_is_still_a_termination(monkeypatch, tmp_path, capsys):
    """Dr.Jit re-raises what a signal handler raises inside mi.render as a RuntimeError caused by it
    (seen once in CI: exit 1 with a traceback); the CLI must still say "terminated" and exit 143."""
    import renderer.cli
    from benchmarks.cli import Terminated, main

    def render_interrupted(args):
        try:
            raise Terminated()
        except Terminated as exc:
            raise RuntimeError("drjit.custom(<_RenderOp>): error while performing a custom operation") from exc

    monkeypatch.setattr(renderer.cli, "run", render_interrupted)
    assert main(["render", "--out", str(tmp_path / "ds")]) == 143
    assert "terminated" in capsys.readouterr().err
    monkeypatch.setattr(renderer.cli, "run", lambda args: (_ for _ in ()).throw(RuntimeError("a real bug")))
    with pytest.raises(RuntimeError, match="a real bug"):  # any other RuntimeError is not hidden
        main(["render", "--out", str(tmp_path / "ds")])


def test_sigterm_while_an_extension_initialises_is_still_a_termination(monkeypatch, tmp_path, capsys):
    """SIGTERM during the render's first `import OpenEXR` surfaced as "ImportError: initialization failed"
    caused by Terminated (seen in a loaded CI run: exit 1 with a traceback); it is still exit 143."""
    import renderer.cli
    from benchmarks.cli import Terminated, main

    def import_interrupted(args):
        try:
            raise Terminated()
        except Terminated as exc:
            raise ImportError("initialization failed") from exc

    monkeypatch.setattr(renderer.cli, "run", import_interrupted)
    assert main(["render", "--out", str(tmp_path / "ds")]) == 143
    assert "terminated" in capsys.readouterr().err
    monkeypatch.setattr(renderer.cli, "run", lambda args: (_ for _ in ()).throw(ImportError("a real one")))
    with pytest.raises(ImportError, match="a real one"):  # an import error of its own is not hidden
        main(["render", "--out", str(tmp_path / "ds")])


# ------------------------------------------------------------------ smaller: the pose sampler's budget


def test_the_pose_budget_and_the_count_reached_are_stated(monkeypatch):
    """`views = 1000000` blamed the poses; now the spec refuses it (MAX_VIEWS) and the sampler states its budget."""
    from scenes import poses
    from scenes.spec import SpecError, load_spec, parse_spec

    d = load_spec().to_dict()
    d["poses"]["views"] = 1_000_000
    with pytest.raises(SpecError, match=r"poses.views = 1000000 is more than 10000 views.*MAX_VIEWS"):
        parse_spec(d)
    calls = {"n": 0}
    real = poses.pose_is_valid

    def rarely_valid(*args):
        calls["n"] += 1
        return real(*args) if calls["n"] % 200 == 0 else (False, "test rejection")

    monkeypatch.setattr(poses, "pose_is_valid", rarely_valid)
    monkeypatch.setattr(poses, "MIN_POSE_TRIES", 1000)  # keeps the test short: 30 views x 100 = 3000 tries
    spec = load_spec()
    with pytest.raises(poses.PoseError) as e:
        poses.sample_poses(spec.camera, spec.target, 30, spec.poses.ranges, np.random.default_rng(0))
    msg = str(e.value)
    assert "budget of 3000 tries" in msg and "100 per view, at least 1000" in msg
    found = int(msg.split("found only ")[1].split(" of ")[0])
    assert 0 < found < 30 and "of 30 valid poses" in msg


def test_multijitter_spp_that_mitsuba_would_round_is_refused():
    """Mitsuba's multijitter sampler rounds spp up to a floor(sqrt) x ceil grid (it warned "Sample count rounded
    up to 223728" for 223697 and rendered that), so the spec would record an spp that was not rendered."""
    from scenes.spec import SpecError, load_spec, parse_spec

    d = load_spec().to_dict()
    d["render"].update(sampler="multijitter", spp=223697)
    with pytest.raises(SpecError, match="round it up to 223728.*use 223256 or 223728"):
        parse_spec(d)
    for ok in (1, 2, 6, 12, 16, 64, 223728):
        d["render"]["spp"] = ok
        assert parse_spec(d).render.spp == ok


@pytest.mark.parametrize("exr", [True, False])
def test_what_the_dataset_writer_produces_is_recognised_and_replaced(variant_llvm, tmp_path, capsys, exr):
    """The replace check and the writer cannot drift apart: a real render is provably ours, and is replaced."""
    out = tmp_path / "ds"
    args = ["--out", out, "--views", "2", "--size", "160x120", "--spp", "1"] + ([] if exr else ["--no-exr"])
    assert render(args, capsys)[0] == 0
    assert not_our_dataset(out) == ""
    assert render(args + ["--seed", "5"], capsys)[0] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no staging or .old folder left


def test_an_output_the_os_refuses_fails_before_mitsuba(variant_llvm, tmp_path, capsys, monkeypatch):
    """Item 4 for render (`--out /sys/x` as root passes the permission bits): the staging folder comes first."""
    import tempfile

    from renderer import scene

    def refuse(*args, **kwargs):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(tempfile, "mkdtemp", refuse)
    monkeypatch.setattr(scene.BoardScene, "__init__", lambda *a, **k: pytest.fail("Mitsuba was started"))
    code, cap = render(["--out", tmp_path / "ds", "--views", "1", "--size", "160x120", "--spp", "1"], capsys)
    line = one_error_line(cap)
    assert code == 2 and "Operation not permitted" in line and str(tmp_path / "ds") in line
    assert os.listdir(tmp_path) == []
