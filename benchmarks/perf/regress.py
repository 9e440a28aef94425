"""Time the oracle regression study (``regress_oracle``, 24 trials) with mrcal off and on.

Runs ``regress_oracle`` twice on the local pool: once with calibrators
``zhang`` and ``opencv`` (mrcal off), once with all three as the committed
baseline has them (mrcal on), and once more with the example external
calibrator alone (``examples/plugins/opencv_calibrator.py`` through
``cmd:``), the path a user's CI takes. Prints seconds per run and the ratio
on/off. Target: each well under a minute on 2 cores.

    .venv/bin/python benchmarks/perf/regress.py [--workers N]
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.regress import calibrator_studies
from benchmarks.runner import run_study
from benchmarks.study import load_study, parse_study

REPO = Path(__file__).resolve().parents[2]


def timed(study, workers) -> float:
    with tempfile.TemporaryDirectory(prefix="zb-perf-regress-") as tmp:
        t0 = time.perf_counter()
        s = run_study(study, Path(tmp) / study.name, workers=workers, progress=False)
        dt = time.perf_counter() - t0
    if s.failed:
        print(f"  warning: {s.failed} trial(s) with a failure", file=sys.stderr)
    return dt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    from calib.calibrators.registry import available_methods  # noqa: PLC0415

    base = load_study("regress_oracle")
    n = len(base.trial_list())
    off = parse_study({**base.raw, "calibrators": ["zhang", "opencv"]}, path=base.path)
    example = REPO / "examples" / "plugins" / "opencv_calibrator.py"
    cmd = f"cmd:{shlex.quote(sys.executable)} {shlex.quote(str(example))} {{observations}} {{output}} --model {{model}}"
    _, user = calibrator_studies(cmd, ["regress_oracle"])[0]
    timed(off, args.workers)  # warm-up: worker start, imports, OS caches
    t_off = timed(off, args.workers)
    print(f"regress_oracle, {n} trials, {args.workers} workers")
    print(f"  mrcal off (zhang, opencv)        : {t_off:6.1f} s")
    mrcal = available_methods().get("mrcal")
    if mrcal is True:
        t_on = timed(base, args.workers)
        print(f"  mrcal on  (zhang, opencv, mrcal) : {t_on:6.1f} s   on / off = {t_on / t_off:.2f}")
    else:
        print(f"  mrcal on: not measured, mrcal is unavailable here ({mrcal})")
    t_user = timed(user, args.workers)
    print(f"  example cmd: calibrator alone    : {t_user:6.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
