"""``zhangbench explain``: Zhang's method stage by stage on real numbers, and how it fails.

::

    zhangbench explain OBS.json|DATASET|IMAGES/ [--board 9x6:0.025] [model flags] [--view NAME]
                       [--lang en|zh] [--json] [-o LESSON_DIR]
    zhangbench explain --degenerate [CASE] [--lang en|zh] [--json]

The model flags are those of ``zhangbench calibrate``. With a dataset folder
the corners are detected (``--detector``, default ``sb`` when the images are
there, else ``oracle``) and every stage stands beside the truth. ``--json``
prints ``zhangbench.explain/1``; ``-o`` writes ``lesson.md`` and a
self-contained ``lesson.html`` with plots. ``--degenerate`` without a case
lists the cases of the degeneracy gallery (:mod:`benchmarks.lessons.degenerate`).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from scenes.errors import InputError

# The command's own imports stay inside its functions (noqa: PLC0415): benchmarks.cli imports every
# command module to build its parser, and hoisting them (matplotlib through benchmarks.report among them)
# took `zhangbench --help` from 0.9 s to 2.0 s (measured, issue 20).


def configure(parser: argparse.ArgumentParser) -> None:
    from calib.cli import add_board_flags, add_model_flags  # noqa: PLC0415

    parser.add_argument("source", nargs="?", help="observations JSON, a dataset folder, or a folder of images (--board)")
    parser.add_argument("--board", metavar="COLSxROWS:SQUARE_M", help="with an image folder: e.g. 9x6:0.025")
    parser.add_argument("--detector", choices=["sb", "classic", "oracle"],
                        help="with a dataset: corner detector (default sb if the images exist, else oracle)")
    parser.add_argument("--sigma", type=float, default=0.0, metavar="PX",
                        help="with --detector oracle: noise per coordinate, px (default 0)")
    add_model_flags(parser)  # those of calibrate
    add_board_flags(parser)
    parser.add_argument("--view", metavar="NAME", help="the view whose homography is shown (default: the first)")
    parser.add_argument("--lang", choices=["en", "zh"], default="en", help="language of the text (default en)")
    parser.add_argument("--json", action="store_true", help="print zhangbench.explain/1 JSON instead of text")
    parser.add_argument("-o", "--output", metavar="LESSON_DIR", help="write lesson.md and lesson.html here")
    parser.add_argument("--degenerate", nargs="?", const="", default=None, metavar="CASE",
                        help="the degeneracy gallery: list the cases, or explain one")


def load_input(source: str, board: str | None, detector: str | None, sigma: float):
    """Observations and (for a dataset) the truth of ``source``.

    Returns
    -------
    observations : calib.observations.Observations
    truth : benchmarks.lessons.walk.Truth or None
    """
    from benchmarks.lessons.walk import Truth  # noqa: PLC0415
    from calib.cli import load_source  # noqa: PLC0415

    path = Path(source)
    if sigma and detector != "oracle":
        raise InputError(f"--sigma is the oracle detector's noise: give --detector oracle with it (got {detector!r})")
    if path.is_dir() and (path / "ground_truth.json").is_file():
        if board is not None:
            raise InputError(f"{path} is a dataset (it has ground_truth.json): --board is for a folder of your own images")
        from calib.detection.detect import DetectionWarning, detect_dataset  # noqa: PLC0415
        from scenes.truth import read_ground_truth, view_image_path  # noqa: PLC0415

        gt = read_ground_truth(path)
        if detector is None:
            detector = "sb" if all(view_image_path(path, v.name).is_file() for v in gt.views) else "oracle"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DetectionWarning)
            obs = detect_dataset(path, detector, sigma_px=sigma if detector == "oracle" else 0.0, progress=True)
        for name, reason in getattr(obs, "dropped", []):
            print(f"zhangbench explain: warning: view {name!r} dropped: {reason}", file=sys.stderr)
        return obs, Truth.from_ground_truth(gt)
    if detector is not None:
        raise InputError("--detector is for a dataset folder (one with ground_truth.json)")
    return load_source(source, board), None


def run(args: argparse.Namespace) -> int:
    from benchmarks.lessons import text  # noqa: PLC0415
    from benchmarks.lessons.walk import to_json, walk  # noqa: PLC0415
    from calib.cli import model_from_args  # noqa: PLC0415

    if args.degenerate is not None:
        from benchmarks.lessons import degenerate  # noqa: PLC0415

        if args.source:
            raise InputError("--degenerate takes a case name, not a source; e.g. zhangbench explain --degenerate one_axis")
        if args.output:
            raise InputError("-o writes the lesson of a walk-through; with --degenerate use --json (or run the study "
                             "'zhangbench study degeneracy' for a report)")
        return degenerate.run_cli(args.degenerate, lang=args.lang, as_json=args.json, output=args.output)
    if not args.source:
        raise InputError("give OBS.json, a dataset folder or an image folder (or --degenerate to see the gallery)")
    if args.output:
        from benchmarks.lessons.lesson import check_lesson_folder  # noqa: PLC0415

        check_lesson_folder(args.output)  # before the work: a new folder, an empty one or a lesson of ours
    obs, truth = load_input(args.source, args.board, args.detector, args.sigma)
    walked = walk(obs.object_points, obs.image_points, obs.image_size, model_from_args(args),
                  view_names=obs.names, view=args.view, truth=truth)
    if args.output:
        from benchmarks.lessons.lesson import write_lesson  # noqa: PLC0415

        md, html = write_lesson(args.output, walked, lang=args.lang, source=args.source)
        print(f"wrote {md} and {html}", file=sys.stderr)
    if args.json:
        json.dump(to_json(walked), sys.stdout, indent=1, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(text.render(text.sections(walked, args.lang, args.source)))
    return 0
