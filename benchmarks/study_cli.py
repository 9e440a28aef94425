"""``zhangbench study NAME|PATH``: run a study (or resume it) and write ``results/<study>/``.

Examples::

    zhangbench study --list
    zhangbench study oracle_noise                       # local process pool, all cores
    zhangbench study views --workers 1                  # one by one, in this process
    zhangbench study image_noise --scheduler tcp://head:8786
    zhangbench study my_study.toml --out /tmp/results --trials 5
"""

from __future__ import annotations

import sys
from pathlib import Path

from benchmarks.study import load_study, parse_study, study_names
from scenes.errors import InputError

# The command's own imports stay inside its functions (noqa: PLC0415): benchmarks.cli imports every
# command module to build its parser, and hoisting them (matplotlib through benchmarks.report among them)
# took `zhangbench --help` from 0.9 s to 2.0 s (measured, issue 20).


def configure(parser) -> None:
    parser.add_argument("study", nargs="?", help="a named study (see --list) or a study TOML file")
    parser.add_argument("--list", action="store_true", help="list the named studies and exit")
    parser.add_argument("--out", default="results", help="results root; the study writes OUT/<name>/ (default: results)")
    parser.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores; 1 = no pool)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS", help="run on an existing Dask cluster")
    parser.add_argument("--cache", default=None, help="render cache folder (default: $ZHANGBENCH_CACHE or .cache/renders)")
    parser.add_argument("--trials", type=int, default=None, help="override the study's trials per cell")
    parser.add_argument("--detectors", default=None, metavar="A,B,...",
                        help="run only these of the study's detectors (a results folder of its own: the study's hash changes)")
    parser.add_argument("--only", action="append", default=[], metavar="FACTOR=VALUE",
                        help="keep only the cells whose factor has this value (as written in the study; repeatable)")
    parser.add_argument("--render-error-trials", type=int, default=None, metavar="N",
                        help="with bound = true: measure the render error on the first N trials of each cell only")
    parser.add_argument("--fresh", action="store_true",
                        help="discard stored results of this study (only the files a study writes) and start over")
    parser.add_argument("--retry-failed", action="store_true",
                        help="run again the stored trials that failed (a failure is otherwise kept as a result)")
    parser.add_argument("--no-plots", action="store_true", help="write tables and report without plots")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _with_trials(study, trials: int):
    raw = dict(study.raw)
    raw["trials"] = trials
    return parse_study(raw, path=study.path)


def _restricted(study, detectors: str | None, only: list, render_error_trials: int | None):
    """The study with ``--detectors``, ``--only`` and ``--render-error-trials`` applied to its spec (then re-validated)."""
    raw = dict(study.raw)
    if detectors is not None:
        names = [d.strip() for d in detectors.split(",") if d.strip()]
        bad = [d for d in names if d not in study.detectors]
        if not names or bad:
            raise InputError(f"--detectors: {bad[0] if bad else detectors!r} is not one of the study's detectors "
                             f"{list(study.detectors)}")
        raw["detectors"] = names
    factors = dict(raw.get("factors", {}))
    for item in only:
        name, sep, value = item.partition("=")
        if not sep or name not in factors:
            raise InputError(f"--only {item!r}: give FACTOR=VALUE with one of the study's factors {list(factors)}")
        kept = [v for v in factors[name] if str(v) == value]
        if not kept:
            raise InputError(f"--only {item!r}: {value!r} is not one of factors.{name} = {factors[name]}")
        factors[name] = kept
    if only:
        raw["factors"] = factors
    if render_error_trials is not None:
        raw["render_error_trials"] = render_error_trials
    return parse_study(raw, path=study.path)


def run(args) -> int:
    from benchmarks.report import write_results  # noqa: PLC0415
    from benchmarks.runner import run_study  # noqa: PLC0415

    if args.list:
        for name in study_names():
            s = load_study(name)
            print(f"{name:16s} {s.description.strip().splitlines()[0] if s.description else ''}")
        return 0
    if not args.study:
        raise InputError("name a study or a study file (see --list)")
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers must be >= 1")
    study = load_study(args.study)
    if args.trials is not None:
        if args.trials < 1:
            raise InputError("--trials must be >= 1")
        study = _with_trials(study, args.trials)
    if args.detectors is not None or args.only or args.render_error_trials is not None:
        study = _restricted(study, args.detectors, args.only, args.render_error_trials)
    from benchmarks.cache import check_cache_dir  # noqa: PLC0415
    from benchmarks.store import StudyLock, clear_results  # noqa: PLC0415
    from scenes.io import make_dir  # noqa: PLC0415

    if args.cache is not None:
        check_cache_dir(args.cache)
    make_dir(args.out, "--out")
    out_dir = Path(args.out) / study.name
    with StudyLock(out_dir):  # one run per results folder, from --fresh to the report
        if args.fresh:
            clear_results(out_dir)
        summary = run_study(study, out_dir, workers=args.workers, scheduler=args.scheduler, cache_dir=args.cache,
                            progress=not args.quiet, retry_failed=args.retry_failed)
        report = write_results(study, out_dir, cache_dir=args.cache, with_plots=not args.no_plots)
    print(
        f"{study.name}: {summary.total} trials ({summary.skipped} already stored, {summary.ran} run now, "
        f"{summary.failed} with a failure); results in {out_dir}/ (report: {report})"
    )
    return 0
