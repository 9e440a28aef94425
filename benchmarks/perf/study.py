"""Trials per second of an oracle-corner study: the local pool against one process, mrcal resident against its CLI.

The same trials (the default lens, 20 views, oracle corners with 0.2 px
noise) run in fresh Python processes, so every measurement pays what a user's
``zhangbench study`` pays (imports, worker start-up, mrcal start-up):

1. ``zhang,opencv`` in one process (``workers=1``) and on the local pool
   (``workers`` = all cores), alternately, ``--repeat`` times: the pool's
   speed-up, as median and range (the machine may be shared: the spread says
   how much to trust one number);
2. with mrcal on, one process: mrcal run as ``mrcal-calibrate-cameras`` per
   calibration (``ZHANGBENCH_MRCAL_BACKEND=subprocess``, the old path) and by
   the resident server (the default), and what one mrcal calibration adds to a
   trial against the time mrcal's solves take (``stages.mrcal.solve_s``).

On a machine shared with other work the wall-clock rates, and so the
speed-up, measure the share of the machine this run got more than the pool;
the CPU seconds of each run (its whole process tree) do not depend on that
share, and give the speed-up the pool would reach at most on idle cores,
``workers x CPU(one process) / CPU(pool)`` (the pool's only serial part, the
forkserver's ~0.2 s of imports, is left out of that bound).

Run::

    .venv/bin/python benchmarks/perf/study.py [--trials 200] [--workers N] [--repeat 3] [--mrcal-trials 10]

The default is 200 trials, the size of a small study (``views`` has 450):
with 40 trials a run lasts about 3 s on the pool, and the pool's fixed
start-up (forkserver, preload, worker forks: about 0.5 s) is a sixth of it.
Measured on an idle 2-core machine (2026-12-15), medians of two runs: speed-up 1.95x and 2.05x (min 1.81)
at 200 trials and 1.75x (1.59-1.77) at 40; the code before the resident mrcal
and the preloading gave 1.83x at 200 (same machine, same day) and 1.59x at 40 (the figure issue 9 quotes).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def make_study(trials: int, calibrators: list[str]):
    from benchmarks.study import parse_study  # noqa: PLC0415

    return parse_study({
        "name": "perf_oracle",
        "base": "default",
        "seed": 11,
        "trials": trials,
        "calibrators": calibrators,
        "detectors": ["oracle"],
        "oracle_sigma_px": 0.2,
        "overrides": {"poses": {"views": 20}},
    })


def _child(args) -> int:
    """One measured run in this (fresh) process; prints a JSON line."""
    from benchmarks.runner import run_study  # noqa: PLC0415

    study = make_study(args.trials, [c for c in args.calibrators.split(",") if c])
    with tempfile.TemporaryDirectory(prefix="zhangbench-perf-") as tmp:
        t0 = time.perf_counter()
        summary = run_study(study, Path(tmp) / study.name, workers=args.workers, progress=False)
        dt = time.perf_counter() - t0
    try:  # stop (and reap) the pool's forkserver, so that the CPU time of its workers counts for this process
        from multiprocessing import forkserver  # noqa: PLC0415

        forkserver._forkserver._stop()
    except (AttributeError, OSError, ChildProcessError):
        pass
    if summary.ran != len(study.trial_list()) or summary.failed:
        print(json.dumps({"error": f"{summary.ran} trials ran, {summary.failed} failed"}))
        return 1
    print(json.dumps({"seconds": dt, "trials": summary.ran}))
    return 0


def _cpu_of_children() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run_child(trials: int, workers: int, calibrators: str, env_extra: dict | None = None, cpu: list | None = None) -> float:
    """Seconds of ``run_study`` in a fresh interpreter; appends the CPU seconds of its whole process tree to ``cpu``.

    The CPU time (the child, its forkserver, workers and mrcal servers, all
    reaped before it exits) does not grow when other processes share the
    machine, unlike the wall time.
    """
    env = {**os.environ, **(env_extra or {})}
    cmd = [sys.executable, __file__, "--child", "--trials", str(trials), "--workers", str(workers),
           "--calibrators", calibrators]
    c0 = _cpu_of_children()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if cpu is not None:
        cpu.append(_cpu_of_children() - c0)
    lines = proc.stdout.strip().splitlines()
    out = json.loads(lines[-1]) if lines else {"error": proc.stderr.strip()[-400:]}
    if proc.returncode != 0 or "error" in out:
        raise SystemExit(f"perf child failed: {out.get('error')}\n{proc.stderr[-2000:]}")
    return float(out["seconds"])


def mrcal_solve_ratio(n: int) -> tuple[float, float, float]:
    """Median wall time of one resident mrcal calibration, median of its solve time, and their ratio.

    The calibrations are those of the perf study's trials (oracle corners), in
    this process, after one warm-up call (the server's start-up is the study's
    one-off cost, counted in the trials-per-second figures above).
    """
    from benchmarks.trial import prepare  # noqa: PLC0415
    from calib.calibrators.registry import calibrate_observations  # noqa: PLC0415

    trials = make_study(n + 1, ["mrcal"]).trial_list()
    obs = [prepare(t, None)[1] for t in trials]
    calibrate_observations("mrcal", obs[0], {})
    walls, solves = [], []
    for o in obs[1:]:
        t0 = time.perf_counter()
        res = calibrate_observations("mrcal", o, {})
        walls.append(time.perf_counter() - t0)
        solves.append(float(res.stages["mrcal"]["solve_s"]))
    wall, solve = statistics.median(walls), statistics.median(solves)
    return wall, solve, statistics.median(w / s for w, s in zip(walls, solves))


def _spread(values: list[float]) -> str:
    return f"median {statistics.median(values):.2f} (min {min(values):.2f}, max {max(values):.2f}, n={len(values)})"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=200, help="trials per run (default 200: see the docstring)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--repeat", type=int, default=3, help="pairs of (one process, pool) runs (default 3)")
    p.add_argument("--calibrators", default="zhang,opencv", help="comma-separated (default: zhang,opencv)")
    p.add_argument("--mrcal-trials", type=int, default=10,
                   help="trials for the mrcal comparison (0: skip it; default 10)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        return _child(args)

    n = args.trials
    print(f"oracle study, {n} trials x 20 views, calibrators {args.calibrators}; load average before: "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    serial, pooled, cpu1, cpu_w = [], [], [], []
    for _ in range(args.repeat):
        serial.append(run_child(n, 1, args.calibrators, cpu=cpu1))
        pooled.append(run_child(n, args.workers, args.calibrators, cpu=cpu_w))
    rate1 = [n / s for s in serial]
    rate_w = [n / s for s in pooled]
    speed = [s / q for s, q in zip(serial, pooled)]
    print(f"one process       : trials/s {_spread(rate1)}")
    print(f"pool of {args.workers:2d} workers: trials/s {_spread(rate_w)}")
    print(f"speed-up          : {_spread(speed)} x on {os.cpu_count()} cores (target >= 1.8 on 2)")
    # CPU seconds of each whole run (interpreter start and imports included): what the pool costs
    # beyond one process, and the speed-up an otherwise idle machine would allow at most.
    c1, cw = statistics.median(cpu1), statistics.median(cpu_w)
    print(f"CPU seconds       : one process {c1:.2f}, pool {cw:.2f} ({cw - c1:+.2f} s for the pool); "
          f"CPU-bound speed-up {args.workers * c1 / cw:.2f}x (= workers x CPU(one) / CPU(pool))")

    if args.mrcal_trials > 0:
        from calib.calibrators.mrcal.client import is_available  # noqa: PLC0415

        ok, why = is_available()
        if not ok:
            print(f"mrcal comparison skipped: {why}")
            return 0
        m = args.mrcal_trials
        cal = "zhang,opencv,mrcal"
        t_base = run_child(m, 1, "zhang,opencv")
        t_sub = run_child(m, 1, cal, {"ZHANGBENCH_MRCAL_BACKEND": "subprocess"})
        t_res = run_child(m, 1, cal, {"ZHANGBENCH_MRCAL_BACKEND": "resident"})
        print(f"with mrcal, one process, {m} trials:")
        print(f"  zhang,opencv only         : {m / t_base:8.2f} trials/s")
        print(f"  + mrcal as a subprocess   : {m / t_sub:8.2f} trials/s (before: mrcal-calibrate-cameras per call)")
        print(f"  + mrcal resident server   : {m / t_res:8.2f} trials/s (after)  ->  {t_sub / t_res:.1f}x faster")
        print(f"  mrcal per trial           : subprocess {(t_sub - t_base) / m * 1e3:7.1f} ms, "
              f"resident {(t_res - t_base) / m * 1e3:7.1f} ms (incl. one server start per run)")
        wall, solve, ratio = mrcal_solve_ratio(m)
        print(f"  one resident calibration  : {wall * 1e3:.1f} ms for a {solve * 1e3:.1f} ms solve: "
              f"{ratio:.2f}x its solve (target <= 3)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
