"""``zhangbench detect DATASET|IMAGES --detector NAME [--board 9x6:0.025] [--sigma PX] [--seed N] [-o OBS.json]``.

Detects the chessboard corners in every image of a dataset folder, or of a
folder of a user's own images with ``--board COLSxROWS:SQUARE_M`` (as
``zhangbench calibrate IMAGES/`` does; all images one size; the file names
without extension are the view names), (or, with
``--detector oracle``, takes the true corners plus seeded Gaussian noise of
``--sigma`` pixels, reading no image) and writes an observations file
(``zhangbench.observations/1``), by default ``DATASET/observations_<detector>.json``.
Views whose detection fails are left out, listed on stderr and in the file's
``dropped`` field. Prints a progress bar (stderr) and a one-line summary.
``--detector refine`` writes each corner's covariance (``covariances``).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
import re
import sys
import time
import warnings

from calib.detection.detect import DetectionWarning, detect_dataset
from scenes.errors import InputError
from scenes.io import STDOUT, check_output_file
from scenes.io import write_json


def _sigma(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--sigma must be a number of pixels, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"--sigma must be a finite number >= 0 (pixels), got {text!r}")
    return value


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", help="dataset folder (ground_truth.json, images/<view>.png), or a folder of "
                        "images with --board")
    parser.add_argument(
        "--detector", default="sb",
        metavar="sb|classic|refine[:START]|mrgingham|charuco|circles|auto|oracle|NAME|cmd:'PROG {image} {output}'",
        help="sb: findChessboardCornersSB; classic: findChessboardCorners + cornerSubPix; refine: SB's (or START's) "
        "corners fitted by a blurred-corner model, with per-corner covariances; mrgingham: mrcal's detector (square "
        "N x N boards only); charuco: CharucoDetector; circles: findCirclesGrid; auto: the target type's default; "
        "oracle: true corners + Gaussian noise (no images); an installed zhangbench.detectors entry point; "
        "or an external program writing a zhangbench.corners/1 file. Default: sb",
    )
    parser.add_argument("--board", metavar="COLSxROWS:SQUARE_M",
                        help="a folder of images (no ground truth): inner corners and square size in metres, e.g. 9x6:0.025")
    parser.add_argument("--sigma", type=_sigma, default=0.0, metavar="PX", help="oracle noise per coordinate, pixels (default 0)")
    parser.add_argument("--seed", type=int, default=0, help="oracle noise seed (default 0)")
    parser.add_argument("-o", "--output", default=None, metavar="OBS.json",
                        help="observations file to write (default: DATASET/observations_<detector>.json; "
                        "'-': standard output)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    if args.detector != "oracle" and args.sigma:
        raise InputError(f"--sigma applies to --detector oracle only (got --detector {args.detector})")

    dataset = Path(args.dataset)
    is_dataset = (dataset / "ground_truth.json").is_file()
    if not is_dataset and args.detector == "oracle":
        raise InputError(f"--detector oracle needs a dataset's ground truth, and {dataset} has no ground_truth.json")
    if is_dataset and args.board is not None:
        raise InputError(f"--board is for a folder of images; {dataset} is a dataset (its spec gives the board)")
    label = args.detector if re.fullmatch(r"[\w.-]+", args.detector) else "cmd"  # cmd: programs: no path in a file name
    out = args.output if args.output == STDOUT else (
        Path(args.output) if args.output else dataset / f"observations_{label}.json")
    from scenes.truth import dataset_inputs

    check_output_file(out, "-o", inputs=dataset_inputs(dataset))  # before the work, not after it
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DetectionWarning)  # reported below, once per view
        if is_dataset:
            obs = detect_dataset(dataset, args.detector, sigma_px=args.sigma, seed=args.seed, progress=not args.quiet)
        else:
            from calib.detection.folders import detect_folder  # noqa: PLC0415  (a folder of images, as calibrate reads one)

            if not dataset.is_dir():
                raise InputError(f"dataset folder not found: {dataset} (nor a folder of images)")
            obs = detect_folder(dataset, args.board, args.detector, progress=not args.quiet)
    for name, reason in obs.dropped:
        print(f"zhangbench detect: warning: view {name!r} dropped: {reason}", file=sys.stderr)
    write_json(out, obs.to_json())
    n_pts = sum(len(v.image_points) for v in obs.views)
    print(
        f"detected {len(obs.views)} / {obs.total_views} views ({obs.detector}, {n_pts} corners) "
        f"in {time.perf_counter() - t0:.1f} s -> {'standard output' if out == STDOUT else out}",
        file=sys.stderr if out == STDOUT else sys.stdout,
    )
    return 0
