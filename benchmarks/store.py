"""The results store of one study: one SQLite file, written only by the coordinating process.

Tables::

    meta(key PRIMARY KEY, value)                   study name, spec hash, spec (JSON)
    trials(trial_id PRIMARY KEY, cell, detector, trial, seed, factors, status, error,
           metrics, elapsed_s, finished_at)
    scores(trial_id, calibrator, status, error, metrics, PRIMARY KEY (trial_id, calibrator))

``factors`` and ``metrics`` are JSON objects. Each finished trial is written
in one transaction (its ``trials`` row and all its ``scores`` rows), so a
study killed at any moment leaves only whole trials behind; resuming skips
exactly the trials already present.

A damaged or foreign ``trials.sqlite`` is reported (naming the file and the
remedy), never overwritten. One run at a time owns a results folder
(:class:`StudyLock`: ``fcntl.flock`` on ``OUT/<study>/.lock``, which says who
holds it); :func:`clear_results` deletes only the files a study writes.
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import os
import socket
import sqlite3
import stat
import time
from pathlib import Path

from scenes.io import atomic_write_text, make_dir

from benchmarks.study import Study, StudyError, Trial

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS trials (
    trial_id TEXT PRIMARY KEY, cell INTEGER NOT NULL, detector TEXT NOT NULL, trial INTEGER NOT NULL,
    seed INTEGER NOT NULL, factors TEXT NOT NULL, status TEXT NOT NULL, error TEXT NOT NULL,
    metrics TEXT NOT NULL, elapsed_s REAL, finished_at REAL
);
CREATE TABLE IF NOT EXISTS scores (
    trial_id TEXT NOT NULL REFERENCES trials(trial_id), calibrator TEXT NOT NULL, status TEXT NOT NULL,
    error TEXT NOT NULL, metrics TEXT NOT NULL, PRIMARY KEY (trial_id, calibrator)
);
"""


#: The lock file in a study's results folder.
LOCK_NAME = ".lock"
#: What a study writes into its results folder (benchmarks.report): the only files --fresh deletes.
RESULT_FILES = ("trials.sqlite", "trials.sqlite-wal", "trials.sqlite-shm", "trials.sqlite-journal",
                "trials.csv", "summary.json", "summary.csv", "report.md")
PLOTS = "plots"


class StudyBusyError(StudyError):
    """Another process is running a study into the same results folder."""


class StudyLock:
    """Exclusive use of a study's results folder by this process, for as long as the ``with`` block.

    ``fcntl.flock`` on ``out_dir/.lock`` (created with the folder), non-blocking:
    a second run on the same folder fails at once with :class:`StudyBusyError`
    naming the process that holds it (written into the lock file). The kernel
    releases the lock when its holder exits, however it exits, so a killed run
    never leaves a stale lock. Re-entrant within one process.
    """

    _held: dict[str, list] = {}

    def __init__(self, out_dir: str | Path):
        self.out_dir = Path(out_dir)
        self.path = self.out_dir / LOCK_NAME
        self._key: str | None = None

    def __enter__(self) -> "StudyLock":
        make_dir(self.out_dir, "study results folder")
        key = os.path.realpath(self.path)
        held = StudyLock._held.get(key)
        if held is not None:
            held[1] += 1
            self._key = key
            return self
        try:
            f = open(self.path, "a+", encoding="utf-8")
        except OSError as exc:
            raise StudyError(f"cannot open the lock file {self.path}: {exc.strerror or exc}") from None
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            f.close()
            raise StudyBusyError(
                f"{self.out_dir} is in use by another run ({holder}; lock {self.path}); wait for it to finish, "
                "or give another --out"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"process {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        f.flush()
        StudyLock._held[key] = [f, 1]
        self._key = key
        return self

    def __exit__(self, *exc) -> None:
        held = StudyLock._held.get(self._key)
        if held is None:
            return
        held[1] -= 1
        if held[1] == 0:
            del StudyLock._held[self._key]
            held[0].close()  # closing the file releases the flock


def clear_results(out_dir: str | Path) -> list[Path]:
    """Delete what a study wrote into ``out_dir`` (:data:`RESULT_FILES`, ``plots/*.png``), nothing else.

    Returns the paths deleted. Files of the user's in the folder are kept (and so is the folder).
    """
    out_dir = Path(out_dir)
    removed = []
    for name in RESULT_FILES:
        p = out_dir / name
        if p.is_file() and not p.is_symlink():
            p.unlink()
            removed.append(p)
    plots = out_dir / PLOTS
    if plots.is_dir() and not plots.is_symlink():
        for p in plots.glob("*.png"):
            if p.is_file() and not p.is_symlink():
                p.unlink()
                removed.append(p)
        try:
            plots.rmdir()
        except OSError:
            pass  # something of the user's is in it
    return removed


class Store:
    """The SQLite results of one study (see module docstring).

    Parameters
    ----------
    path : Path
        ``results/<study>/trials.sqlite``.
    study : Study
        A store belongs to one study spec: opening it with another spec
        (different content hash) raises :class:`StudyError`.
    """

    def __init__(self, path: str | Path, study: Study):
        self.path = Path(path)
        make_dir(self.path.parent, "study results folder")
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            st = None
        except OSError as exc:
            raise StudyError(f"cannot open the results store {self.path}: {exc.strerror or exc}") from None
        if st is not None and not stat.S_ISREG(st.st_mode):
            raise StudyError(f"results store {self.path} is not a regular file; move it aside")
        try:
            self.conn = sqlite3.connect(str(self.path), timeout=30.0)
        except sqlite3.Error as exc:
            raise StudyError(f"cannot open the results store {self.path}: {exc}") from None
        try:
            row = self._open(study, new=st is None or st.st_size == 0)
        except sqlite3.DatabaseError as exc:
            self.conn.close()
            raise StudyError(
                f"{self.path} is damaged or not a results store ({exc}); nothing was changed: move it aside "
                "to keep it, or rerun with --fresh to delete it and start over"
            ) from None
        digest = study.content_hash()
        if row is None:
            with self.conn:
                self.conn.executemany(
                    "INSERT INTO meta (key, value) VALUES (?, ?)",
                    [("study", study.name), ("spec_hash", digest), ("spec", json.dumps(study.raw, default=str))],
                )
        elif row[0] != digest:
            raise StudyError(
                f"{self.path}: these results were made by a different version of study {study.name!r}; "
                "delete the folder or pass --fresh to start over"
            )

    def _open(self, study: Study, new: bool):
        """Check an existing store before changing anything in it; returns its ``spec_hash`` row (None when new)."""
        if not new:
            problem = self.conn.execute("PRAGMA quick_check").fetchone()
            if problem is None or problem[0] != "ok":
                raise sqlite3.DatabaseError(f"integrity check: {problem[0] if problem else 'no answer'}")
            tables = {r[0] for r in self.conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if not {"meta", "trials", "scores"} <= tables:
                raise sqlite3.DatabaseError(f"it has tables {sorted(tables)}, not meta, trials and scores")
        self.conn.execute("PRAGMA journal_mode=WAL")
        self.conn.execute("PRAGMA synchronous=FULL")
        with self.conn:
            self.conn.executescript(SCHEMA)
        return self.conn.execute("SELECT value FROM meta WHERE key = 'spec_hash'").fetchone()

    def close(self) -> None:
        self.conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def finished_ids(self) -> set[str]:
        """Trial ids already stored (finished, successfully or not)."""
        return {r[0] for r in self.conn.execute("SELECT trial_id FROM trials")}

    def forget_failed(self) -> int:
        """Delete trials that failed, or where a calibrator failed, so a run does them again; returns how many."""
        with self.conn:
            ids = [r[0] for r in self.conn.execute(
                "SELECT trial_id FROM trials WHERE status != 'ok' UNION "
                "SELECT trial_id FROM scores WHERE status = 'failed'")]
            self.conn.executemany("DELETE FROM scores WHERE trial_id = ?", [(i,) for i in ids])
            self.conn.executemany("DELETE FROM trials WHERE trial_id = ?", [(i,) for i in ids])
        return len(ids)

    def write(self, trial: Trial, record: dict) -> None:
        """Store one finished trial in one transaction."""
        with self.conn:
            self.conn.execute(
                "INSERT INTO trials (trial_id, cell, detector, trial, seed, factors, status, error, metrics,"
                " elapsed_s, finished_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    trial.trial_id,
                    trial.cell,
                    trial.detector,
                    trial.index,
                    trial.seed,
                    json.dumps(trial.factors, sort_keys=True),
                    record["status"],
                    record.get("error", ""),
                    json.dumps(record.get("metrics", {}), sort_keys=True),
                    float(record.get("elapsed_s", 0.0)),
                    time.time(),
                ),
            )
            self.conn.executemany(
                "INSERT INTO scores (trial_id, calibrator, status, error, metrics) VALUES (?, ?, ?, ?, ?)",
                [
                    (trial.trial_id, m, s["status"], s.get("error", ""), json.dumps(s.get("metrics", {}), sort_keys=True))
                    for m, s in record.get("scores", {}).items()
                ],
            )

    def rows(self) -> list[dict]:
        """One row per (trial, calibrator), trials without calibrator rows once, ordered by trial id.

        Each row: ``trial_id cell detector trial seed factors (dict) status error
        metrics (dict, trial-level) calibrator cal_status cal_error cal_metrics (dict)``.
        """
        q = (
            "SELECT t.trial_id, t.cell, t.detector, t.trial, t.seed, t.factors, t.status, t.error, t.metrics,"
            " t.elapsed_s, s.calibrator, s.status, s.error, s.metrics FROM trials t LEFT JOIN scores s"
            " ON s.trial_id = t.trial_id ORDER BY t.trial_id, s.rowid"
        )
        out = []
        for r in self.conn.execute(q):
            out.append(
                {
                    "trial_id": r[0],
                    "cell": r[1],
                    "detector": r[2],
                    "trial": r[3],
                    "seed": r[4],
                    "factors": json.loads(r[5]),
                    "status": r[6],
                    "error": r[7],
                    "metrics": json.loads(r[8]),
                    "elapsed_s": r[9],
                    "calibrator": r[10],
                    "cal_status": r[11],
                    "cal_error": r[12],
                    "cal_metrics": json.loads(r[13]) if r[13] is not None else {},
                }
            )
        return out

    def count(self) -> int:
        return int(self.conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0])


def rows_to_csv(rows: list[dict], timing: bool = True) -> str:
    """The trials table as CSV: one line per (trial, calibrator), factors and metrics as columns."""
    factor_keys = sorted({k for r in rows for k in r["factors"]})
    trial_keys = sorted({k for r in rows for k in r["metrics"]})
    cal_keys = sorted({k for r in rows for k in r["cal_metrics"]})
    head = ["trial_id", "cell", "detector", "trial", "seed"] + factor_keys + ["status", "error"]
    head += trial_keys + ["calibrator", "cal_status", "cal_error"] + cal_keys + (["elapsed_s"] if timing else [])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for r in rows:
        line = [r["trial_id"], r["cell"], r["detector"], r["trial"], r["seed"]]
        line += [_cell(r["factors"].get(k)) for k in factor_keys] + [r["status"], r["error"]]
        line += [_cell(r["metrics"].get(k)) for k in trial_keys]
        line += [r["calibrator"] or "", r["cal_status"] or "", r["cal_error"] or ""]
        line += [_cell(r["cal_metrics"].get(k)) for k in cal_keys]
        if timing:
            line.append(_cell(r["elapsed_s"]))
        w.writerow(line)
    return buf.getvalue()


def export_csv(store: Store, path: str | Path) -> Path:
    """Write ``trials.csv`` atomically."""
    return atomic_write_text(path, rows_to_csv(store.rows()))


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)
