"""Studies: names that are plain file names, one run per results folder, damaged stores reported,
bounded trial counts built lazily, a cache that is a folder, known plot metrics (issue 11, items 2, 8, 9,
11, 12, 13, 17).

All oracle studies: nothing is rendered.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
import tomli_w

from benchmarks.cli import main
from benchmarks.runner import run_study
from benchmarks.store import LOCK_NAME, Store, StudyLock, clear_results
from benchmarks.study import Study, StudyError, known_metrics, parse_study
from benchmarks.trial import run_trial
from scenes.io import owner_tag
from tests._fake_dataset import snapshot

TINY = {
    "name": "tiny",
    "base": "default",
    "seed": 1,
    "trials": 2,
    "calibrators": ["zhang"],
    "detectors": ["oracle"],
    "overrides": {"poses": {"views": 4}},
}


def study_file(tmp_path: Path, **changes) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(tomli_w.dumps({**TINY, **changes}))
    return p


def run_cli(args, capsys):
    code = main(["study", "--quiet", "--workers", "1", "--no-plots", *map(str, args)])
    return code, capsys.readouterr()


def one_error_line(cap) -> str:
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("zhangbench study: error:"), cap.err
    return lines[0]


# ------------------------------------------------------------------ item 2


@pytest.mark.parametrize("name", ["..", ".", "a/b", "", "x y", "../up"])
def test_study_names_must_be_plain_file_names(name):
    """Item 2: name = ".." with --fresh deleted the parent of --out (and "." every other study's results)."""
    with pytest.raises(StudyError, match="plain file name"):
        parse_study({**TINY, "name": name})


def test_dotdot_with_fresh_deletes_nothing(tmp_path, capsys):
    out = tmp_path / "results"
    (out / "other_study").mkdir(parents=True)
    (out / "other_study" / "trials.sqlite").write_text("precious")
    (tmp_path / "mine.txt").write_text("precious")
    spec = study_file(tmp_path, name="..")
    before = snapshot(tmp_path)
    code, cap = run_cli([spec, "--out", out, "--fresh"], capsys)
    assert code == 2 and "'name'" in one_error_line(cap)
    assert snapshot(tmp_path) == before


def test_fresh_deletes_only_what_a_study_writes(tmp_path):
    folder = tmp_path / "r"
    (folder / "plots").mkdir(parents=True)
    for name in ("trials.sqlite", "trials.csv", "summary.json", "report.md", "plots/proj_rms_px.png"):
        (folder / name).write_text("ours")
    (folder / "notes.md").write_text("mine")
    (folder / "plots" / "sketch.svg").write_text("mine")
    clear_results(folder)
    assert sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) == ["notes.md", "plots", "plots/sketch.svg"]


# ------------------------------------------------------------------ item 8


def test_a_second_run_on_the_same_folder_is_refused_naming_the_holder(tmp_path, capsys):
    """Item 8: two runs on one --out both did all the work, then one died with sqlite3.IntegrityError."""
    folder = tmp_path / "results" / "tiny"
    folder.mkdir(parents=True)
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import fcntl, os, sys, time\n"
         f"f = open({str(folder / LOCK_NAME)!r}, 'a+'); fcntl.flock(f, fcntl.LOCK_EX)\n"
         "f.write(f'process {os.getpid()} on testhost'); f.flush(); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        code, cap = run_cli([study_file(tmp_path), "--out", tmp_path / "results"], capsys)
        line = one_error_line(cap)
        assert code == 2 and f"process {holder.pid}" in line and str(folder) in line
        assert not (folder / "trials.sqlite").exists()
    finally:
        holder.kill()
        holder.wait()
    # the lock went with its holder: now the study runs
    code, cap = run_cli([study_file(tmp_path), "--out", tmp_path / "results"], capsys)
    assert code == 0, cap.err


def test_the_lock_is_reentrant_in_one_process(tmp_path):
    with StudyLock(tmp_path / "s"):
        with StudyLock(tmp_path / "s"):
            pass
        assert (tmp_path / "s" / LOCK_NAME).read_text().startswith("process ")


# ------------------------------------------------------------------ item 9


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_a_damaged_store_is_reported_and_never_overwritten(tmp_path, capsys, damage):
    """Item 9: a corrupt or truncated trials.sqlite gave a traceback."""
    out = tmp_path / "results"
    spec = study_file(tmp_path, trials=30)
    if damage == "garbage":
        (out / "tiny").mkdir(parents=True)
        (out / "tiny" / "trials.sqlite").write_bytes(b"this is not a database" * 100)
    else:
        assert run_cli([spec, "--out", out], capsys)[0] == 0
        db = out / "tiny" / "trials.sqlite"
        for extra in ("-wal", "-shm"):
            Path(f"{db}{extra}").unlink(missing_ok=True)
        data = db.read_bytes()
        db.write_bytes(data[: len(data) // 2])
    db = out / "tiny" / "trials.sqlite"
    damaged = db.read_bytes()
    code, cap = run_cli([spec, "--out", out], capsys)
    line = one_error_line(cap)
    assert code == 2 and str(db) in line and "--fresh" in line and "move it aside" in line
    assert db.read_bytes() == damaged
    # the remedy it names works
    assert run_cli([spec, "--out", out, "--fresh"], capsys)[0] == 0


# ------------------------------------------------------------------ item 11


def test_a_cache_that_is_a_file_is_refused_up_front(tmp_path, capsys):
    """Item 11: every trial was stored as a failure with FileExistsError."""
    cache = tmp_path / "cache"
    cache.write_text("not a folder")
    code, cap = run_cli([study_file(tmp_path), "--out", tmp_path / "results", "--cache", cache], capsys)
    assert code == 2 and str(cache) in one_error_line(cap) and "not a folder" in cap.err
    assert not (tmp_path / "results").exists()


# ------------------------------------------------------------------ item 12


def test_absurd_trial_counts_are_refused_with_the_reason():
    """Item 12: trials = 100000000 built 3 GB of trials before the first one ran."""
    t0 = time.perf_counter()
    with pytest.raises(StudyError, match=r"100,000,000 trials .* more than 10,000,000"):
        parse_study({**TINY, "trials": 100_000_000})
    assert time.perf_counter() - t0 < 5  # refused without building them


def test_trials_are_built_as_they_are_run(tmp_path, monkeypatch):
    """The runner never asks for the whole trial list (a large study costs no memory up front)."""
    study = parse_study({**TINY, "trials": 3})
    monkeypatch.setattr(Study, "trial_list", lambda self: pytest.fail("the runner built the whole trial list"))
    s = run_study(study, tmp_path / "a", workers=2, progress=False)
    assert (s.total, s.ran, s.failed) == (3, 3, 0)
    assert run_study(study, tmp_path / "a", workers=1, progress=False).skipped == 3


# ------------------------------------------------------------------ item 13 (cache)


def test_stale_partials_in_the_render_cache_are_swept(tmp_path):
    """kill -9 during a rendered study left *.partial folders in the cache; the next render sweeps them."""
    from benchmarks.cache import dataset_for
    from scenes.spec import load_spec

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    host = owner_tag().rsplit("-", 1)[0]
    stale = [tmp_path / f"..abc.{host}-{int(dead.stdout)}.tmp.{host}-{int(dead.stdout)}.q1.partial",
             tmp_path / f".abc.{host}-{int(dead.stdout)}.tmp"]
    for p in stale:
        p.mkdir()
    live = tmp_path / f".abc.{owner_tag()}.x.partial"
    live.mkdir()

    def fake_render(spec, out_dir):
        out_dir.mkdir()
        (out_dir / "ground_truth.json").write_text("{}")

    folder = dataset_for(load_spec().with_overrides(views=1), tmp_path, render=fake_render)
    assert (folder / "ground_truth.json").is_file()
    assert not any(p.exists() for p in stale) and live.exists()


# ------------------------------------------------------------------ item 17


def test_unknown_plot_metrics_are_refused_listing_the_known_ones():
    """Item 17: metrics = ["no_such_metric"] gave the report a column of dashes."""
    with pytest.raises(StudyError, match=r"unknown metric 'no_such_metric' \(known: .*proj_rms_px"):
        parse_study({**TINY, "plot": {"metrics": ["no_such_metric"]}})


def test_every_metric_a_trial_stores_is_known():
    """The known list cannot go stale: every metric of a real trial (and its abs_ twin) is in it."""
    study = parse_study({**TINY, "calibrators": ["zhang", "opencv"], "trials": 1})
    rec = run_trial(next(study.iter_trials()))
    assert rec["status"] == "ok", rec["error"]
    names = set(rec["metrics"]) | {m for s in rec["scores"].values() for m in s["metrics"]}
    assert names and names <= known_metrics(study.calibrators), names - known_metrics(study.calibrators)
    for st in ("benchmarks/studies",):
        for p in sorted(Path(__file__).resolve().parent.parent.joinpath(st).glob("*.toml")):
            from benchmarks.study import load_study

            load_study(p)  # every shipped study names known metrics only


def test_sigterm_during_a_study_stops_cleanly_and_resumes(tmp_path):
    """Item 13 for studies: SIGTERM unwinds like Ctrl-C (exit 143, no traceback), leaving whole trials."""
    import signal
    import sqlite3

    repo = Path(__file__).resolve().parent.parent
    spec = study_file(tmp_path, trials=400)
    out = tmp_path / "results"
    cmd = [sys.executable, "-m", "benchmarks.cli", "study", str(spec), "--out", str(out), "--workers", "2",
           "--no-plots", "--quiet"]
    proc = subprocess.Popen(cmd, cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    db = out / "tiny" / "trials.sqlite"
    deadline = time.time() + 120
    stored = 0
    while time.time() < deadline and proc.poll() is None:
        if db.is_file():
            try:
                with sqlite3.connect(db) as conn:
                    stored = conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
            except sqlite3.Error:
                stored = 0
        if stored >= 5:
            break
        time.sleep(0.1)
    assert proc.poll() is None and stored >= 5, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143 and "terminated" in err and "Traceback" not in err, err
    with sqlite3.connect(db) as conn:
        kept = conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
        scored = conn.execute("SELECT COUNT(DISTINCT trial_id) FROM scores").fetchone()[0]
    assert 5 <= kept < 400 and scored == kept  # whole trials only (resuming them: test_study_run)
    assert not [p for p in out.rglob("*") if p.name.endswith((".tmp", ".partial"))]
