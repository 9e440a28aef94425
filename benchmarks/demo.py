"""``zhangbench demo``: render, detect, calibrate with every calibrator, compare with the truth.

On the embedded default spec (``scenes/library/default.toml``: 1280 x 960,
the default lens and board) with 10 views at 16 samples per pixel (well
under a minute on 2 cores):

1. render the dataset (cached by the spec's content hash and the renderer's code, so a second run is instant),
2. detect the corners (OpenCV's ``findChessboardCornersSB`` by default),
3. calibrate with every calibrator (zhang, opencv, mrcal) and score each, through
   :func:`benchmarks.trial.calibrate_and_score` (the same path as a study's
   trials); one that is not available is reported as unavailable, never dropped,
4. print one table: every parameter and score against the truth.

Everything it makes lands in ``--out`` (default ``out/demo``): the dataset,
``observations.json`` and ``calibration_<method>.json`` for each calibrator,
so the same files can go through ``zhangbench score`` again.
"""

from __future__ import annotations

from pathlib import Path
import sys
import time
import warnings

from benchmarks import score
from benchmarks.bound import dataset_bound
from benchmarks.cache import dataset_for
from benchmarks.table import comparison_table
from benchmarks.trial import calibrate_and_score
from calib.calibrators import registry
from calib.detection.detect import detect_dataset
from calib.model import Model
from calib.observations import write_observations
from calib.result import DEFAULT_MODEL, write_calibration
from scenes.io import make_dir
from scenes.spec import SpecError, load_spec
from scenes.truth import read_ground_truth


#: Every calibrator the demo runs, available or not.
CALIBRATORS = ("zhang", "opencv", "mrcal")


def configure(parser) -> None:
    parser.add_argument("--spec", default=None, help="dataset spec (default: the embedded default)")
    parser.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    parser.add_argument("--views", type=int, default=10, help="views to render (default: 10)")
    parser.add_argument("--size", default=None, help="image size WxH (default: the spec's, 1280x960)")
    parser.add_argument("--spp", type=int, default=16, help="samples per pixel (default: 16)")
    parser.add_argument("--detector", default="sb", choices=["sb", "classic"], help="corner detector (default: sb)")
    parser.add_argument("--bound", action="store_true",
                        help="also print the Cramér–Rao bound (zhangbench bound; an exact board's Jacobians "
                             "are analytic, a bilinear one's rendered, ~1 min)")


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise SpecError(f"--size must be WxH (e.g. 640x480), got {text!r}") from None
    if w < 1 or h < 1:
        raise SpecError(f"--size must be WxH with positive integers, got {text!r}")
    return w, h


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def run_demo(spec, out: Path, detector: str = "sb", calibrators=CALIBRATORS) -> dict:
    """Render (cached), detect, calibrate with each calibrator, score.

    Returns
    -------
    demo : dict
        ``dataset`` (folder), ``truth``, ``observations``, ``columns`` (see
        :func:`benchmarks.table.comparison_table`), ``detection``, ``agreement``.
    """
    make_dir(out, "--out")
    t0 = time.perf_counter()
    _log(f"demo: rendering {spec.poses.views} views at {spec.camera.image_size[0]}x{spec.camera.image_size[1]}, "
         f"{spec.render.spp} spp (cached in {out / 'datasets'}) ...")
    folder = dataset_for(spec, out / "datasets")
    _log(f"demo: dataset {folder} ({time.perf_counter() - t0:.1f} s)")
    truth = read_ground_truth(folder)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obs = detect_dataset(folder, detector=detector)
    for w in caught:
        _log(f"demo: {w.message}")
    write_observations(out / "observations.json", obs)
    _log(f"demo: detected {len(obs.views)} of {len(truth.views)} views ({detector})")
    available = registry.available_methods()
    columns, results = [], []
    for method in calibrators:
        o = calibrate_and_score(method, obs, truth, Model(), available=available)
        if o["status"] != "ok":
            columns.append({"method": method, "status": o["status"], "error": o["error"]})
            continue
        res = o["result"]
        write_calibration(out / f"calibration_{method}.json", res)
        _log(f"demo: {method} calibrated in {o['elapsed_s']:.2f} s")
        columns.append({"method": method, "status": "ok", "error": "", "camera": res.camera, "scores": o["metrics"]})
        results.append(res)
    return {
        "dataset": folder,
        "truth": truth,
        "observations": obs,
        "columns": columns,
        "detection": score.detection_summary(score.detection_errors(obs, truth)),
        "agreement": score.agreement(results, truth),
    }


def run(args) -> int:
    if args.views < 1 or args.spp < 1:
        raise SpecError("--views and --spp must be >= 1")
    size = _parse_size(args.size) if args.size else None
    spec = load_spec(args.spec).with_overrides(views=args.views, size=size, spp=args.spp)
    t0 = time.perf_counter()
    d = run_demo(spec, Path(args.out), detector=args.detector)

    model = Model().text()
    print(f"zhangbench demo: {spec.name} spec, {len(d['observations'].views)} of {spec.poses.views} views detected "
          f"with {args.detector}; model {model}")
    bound = None
    if args.bound:
        _log("demo: Cramér–Rao bound (image Jacobians of every view) ...")
        bound = dataset_bound(d["dataset"], dict(DEFAULT_MODEL))
    print(comparison_table(d["truth"].camera, d["columns"], d["detection"], d["agreement"], bound=bound))
    if bound:
        board = ("exact (sharp edges, analytic pixel-area coverage)" if bound["board_model"] == "exact"
                 else f"{bound['board_model']}, {bound['texels_per_square']} texels per square")
        print(f"crlb_std: the bound on each parameter's std from these images' pixels (board model "
              f"{board}; the dataset's board: {bound['dataset_board_model']}); rendering error / sensor noise {bound['render_error_rel_noise']:.2g}, "
              f"moving an efficient estimate by up to {bound['render_error_shift_std']:.2g} crlb_std")
    print(f"\n(dataset {d['dataset']}, files in {args.out}; {time.perf_counter() - t0:.1f} s)")
    print(f"score again: zhangbench score {d['dataset']} {args.out}/calibration_*.json "
          f"--observations {args.out}/observations.json")
    return 0
