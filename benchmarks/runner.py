"""Run a study's trials on a local process pool (default) or an existing Dask cluster.

The coordinating process (this one) is the only writer of the results store:
workers return plain records, and each record is stored in its own
transaction the moment it arrives, so a study killed at any moment resumes
where it stopped (finished trials are skipped, none is lost or repeated).

- ``workers=1``: the trials run one by one in this process (no pool).
- ``workers=N`` (default: the machine's cores): a
  :class:`concurrent.futures.ProcessPoolExecutor`.
- ``scheduler="tcp://host:8786"``: a :class:`dask.distributed.Client` on an
  existing cluster; the workers need this package installed and, for rendered
  studies, the same render cache path (a shared file system).
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import itertools
import multiprocessing
import os
import signal
import sys
from pathlib import Path
from typing import Callable, Iterable

from tqdm import tqdm

from benchmarks.cache import check_cache_dir, default_cache_dir
from benchmarks.store import Store, StudyLock
from benchmarks.study import Study, Trial
from benchmarks.trial import run_trial


@dataclasses.dataclass
class RunSummary:
    """What one run did: how many trials were already there, ran now, failed."""

    total: int
    skipped: int
    ran: int
    failed: int


#: Imported once by the pool's forkserver, in this order, so that every worker forks with
#: them loaded: without it each worker imports numpy, OpenCV, scipy and the calibrators
#: itself before its first trial (~0.4 s of CPU per worker, the larger part of what kept the
#: pool's speed-up on 2 cores at ~1.6x for a 40-trial study). The first sets the thread
#: limits before numpy loads (setting them in :func:`_init_worker` is too late for
#: OpenBLAS, which reads them when numpy is imported).
WORKER_PRELOAD = [
    "benchmarks.worker_env",
    "benchmarks.trial",
    "benchmarks.score",
    "calib.calibrators.registry",
    "calib.zhang",
    "calib.calibrators.opencv",
    "calib.calibrators.mrcal.client",
    "calib.detection.detect",
    "scenes.truth",
    "cv2",
]


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _init_worker() -> None:
    """One thread per worker process: the pool already uses every core. SIGTERM unwinds like Ctrl-C,
    so a render in progress removes its staging folder (renderer.writers.StagedFolder)."""
    signal.signal(signal.SIGTERM, _raise_interrupt)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    try:
        import cv2  # noqa: PLC0415 (OpenCV: optional here, and a measured load cost kept out of the parent)

        cv2.setNumThreads(1)
    except ImportError:
        pass


#: Trials in flight per worker: the trials are built as they are submitted, never all at once, so a
#: study's size costs no memory before its first trial.
IN_FLIGHT_PER_WORKER = 4


def _local_results(trials: Iterable[Trial], workers: int, cache_dir: str | None) -> Iterable[tuple[Trial, dict]]:
    trials = iter(trials)
    if workers <= 1:
        for t in trials:
            yield t, run_trial(t, cache_dir)
        return
    # forkserver, not fork: forking a process whose BLAS/OpenCV thread pools already run (e.g. after
    # trials ran in-process) can deadlock the child on a lock held by a thread that was not copied.
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(WORKER_PRELOAD)  # only takes effect if the forkserver is not running yet
    pool = cf.ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, mp_context=ctx)
    pending: dict = {}

    def fill() -> None:
        while len(pending) < IN_FLIGHT_PER_WORKER * workers:
            t = next(trials, None)
            if t is None:
                return
            pending[pool.submit(run_trial, t, cache_dir)] = t

    try:
        fill()
        while pending:
            finished, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for fut in finished:
                t = pending.pop(fut)
                try:
                    rec = fut.result()
                except cf.process.BrokenProcessPool as exc:
                    raise RuntimeError(
                        f"a worker process died ({exc}); finished trials are stored, rerun the study to resume"
                    ) from None
                yield t, rec
            fill()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _dask_results(trials: Iterable[Trial], scheduler: str, cache_dir: str | None) -> Iterable[tuple[Trial, dict]]:
    from dask.distributed import Client, as_completed  # noqa: PLC0415 (dask: seconds, only with --scheduler)

    trials = iter(trials)
    with Client(scheduler, set_as_default=False) as client:
        window = IN_FLIGHT_PER_WORKER * max(1, sum(client.nthreads().values()))
        by_key: dict = {}
        outstanding: dict = {}

        def submit(t: Trial):
            fut = client.submit(run_trial, t, cache_dir=cache_dir, pure=False)
            by_key[fut.key] = t
            outstanding[fut.key] = fut
            return fut

        first = [submit(t) for t in itertools.islice(trials, window)]
        queue = as_completed(first, loop=client.loop)
        try:
            for fut in queue:
                t = by_key.pop(fut.key)
                outstanding.pop(fut.key, None)
                rec = fut.result()
                nxt = next(trials, None)
                if nxt is not None:
                    queue.add(submit(nxt))
                yield t, rec
        finally:
            if outstanding:
                client.cancel(list(outstanding.values()))


def run_study(
    study: Study,
    out_dir: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    cache_dir: str | Path | None = None,
    progress: bool = True,
    on_record: Callable[[Trial, dict], None] | None = None,
    retry_failed: bool = False,
) -> RunSummary:
    """Run (or resume) a study into ``out_dir/trials.sqlite``, holding its :class:`benchmarks.store.StudyLock`.

    Parameters
    ----------
    study : Study
    out_dir : path
        ``results/<study>``.
    workers : int, optional
        Local worker processes; default ``os.cpu_count()``. Ignored with ``scheduler``.
    scheduler : str, optional
        Address of an existing Dask scheduler.
    cache_dir : path, optional
        The render cache (:mod:`benchmarks.cache`); default its own default.
    progress : bool
        Show a tqdm bar with ETA on stderr.
    on_record : callable, optional
        Called with each (trial, record) after it is stored.
    retry_failed : bool
        Run again the stored trials that failed (or where a calibrator failed);
        otherwise a failure is a result and is kept.
    """
    out_dir = Path(out_dir)
    total = study.n_trials()
    cache = str(check_cache_dir(Path(cache_dir).resolve() if cache_dir is not None else default_cache_dir()))
    with StudyLock(out_dir), Store(out_dir / "trials.sqlite", study) as store:
        if retry_failed:
            store.forget_failed()
        done = store.finished_ids()
        summary = RunSummary(total=total, skipped=min(len(done), total), ran=0, failed=0)
        if summary.skipped >= total:
            return summary
        todo = (t for t in study.iter_trials() if t.trial_id not in done)
        if scheduler:
            results = _dask_results(todo, scheduler, cache)
        else:
            results = _local_results(todo, workers or os.cpu_count() or 1, cache)
        bar = tqdm(
            total=total, initial=summary.skipped, desc=study.name, unit="trial", file=sys.stderr,
            disable=not progress, dynamic_ncols=True,
        )
        try:
            for trial, record in results:
                store.write(trial, record)
                summary.ran += 1
                bad = record["status"] != "ok" or any(s["status"] == "failed" for s in record["scores"].values())
                summary.failed += int(bad)
                bar.update(1)
                if summary.failed:
                    bar.set_postfix(failed=summary.failed, refresh=False)
                if on_record is not None:
                    on_record(trial, record)
        finally:
            bar.close()
            close = getattr(results, "close", None)
            if close is not None:
                close()
    return summary
