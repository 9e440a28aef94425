"""``zhangbench score DATASET RESULT.json...``: score calibration results against a dataset's truth.

Prints one comparison table (every result against the truth: parameters,
projection error field, reported RMS and RMS to the true corners, pose errors),
the detection error of the observations (``--observations``, else
``DATASET/observations.json`` when present) and the agreement between the
results. ``--json OUT`` also writes the scores (``-``: standard output, the
table then goes to stderr).

A result or observations file that records the dataset it came from
(``dataset.spec_hash``) must name this dataset's spec: scoring a calibration
of another dataset gives meaningless errors, so it is refused unless
``--force``. Files without the record (older ones, other tools') are scored.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from calib.observations import read_observations
from calib.formats import read_calibration_any
from scenes.errors import InputError
from scenes.io import STDOUT, check_output_file, write_json
from scenes.spec import dataset_record
from scenes.truth import dataset_inputs, read_ground_truth

from benchmarks import score
from benchmarks.table import comparison_table


def configure(parser) -> None:
    parser.add_argument("dataset", help="dataset folder (with ground_truth.json)")
    parser.add_argument("results", nargs="+", help="calibration result files (zhangbench.calibration/1 JSON, or "
                        "OpenCV / ROS / Kalibr YAML, an mrcal .cameramodel, a COLMAP cameras.txt)")
    parser.add_argument("--observations", default=None, help="observations file, for the detection error")
    parser.add_argument("--json", default=None, metavar="OUT", help="also write the scores as JSON ('-': standard output)")
    parser.add_argument("--force", action="store_true",
                        help="score files that record another dataset (spec hash) than DATASET")


class DatasetMismatchError(InputError):
    """A result or observations file made from another dataset than the one it is scored against."""


def check_same_dataset(path, record: dict | None, dataset: Path, expected: dict | None, force: bool) -> None:
    """Refuse a file whose ``dataset.spec_hash`` differs from the dataset's (unless ``force``)."""
    if force or not record or not expected or record.get("spec_hash") == expected.get("spec_hash"):
        return
    raise DatasetMismatchError(
        f"{path} was made from the dataset of spec {record['spec_hash'][:12]}..., but {dataset} has spec "
        f"{expected['spec_hash'][:12]}...: another dataset, whose scores would be meaningless "
        "(pass --force to score it anyway)"
    )


def score_files(dataset: str | Path, results: list, observations: str | Path | None = None,
                force: bool = False) -> dict:
    """Read the files and score them (a file of another dataset is refused unless ``force``).

    Returns
    -------
    scores : dict
        ``truth`` (GroundTruth), ``columns`` (see :func:`benchmarks.table.comparison_table`),
        ``detection`` (or None), ``agreement``.
    """
    dataset = Path(dataset)
    if not dataset.is_dir():
        raise InputError(f"dataset folder not found: {dataset}")
    truth = read_ground_truth(dataset)
    expected = dataset_record(dataset)
    cals = [read_calibration_any(p) for p in results]  # ours, or OpenCV/ROS/mrcal/COLMAP/Kalibr files
    for path, c in zip(results, cals):
        check_same_dataset(path, getattr(c, "dataset", None), dataset, expected, force)
    names = [c.method for c in cals]
    for i, c in enumerate(cals):  # two results of one method: keep both apart by file name
        if names.count(c.method) > 1:
            c.method = f"{c.method}:{Path(results[i]).stem}"
    columns = []
    for path, c in zip(results, cals):
        if tuple(c.camera.image_size) != tuple(truth.camera.image_size):
            raise InputError(
                f"{path}: calibrated for {list(c.camera.image_size)} px images, the dataset's are "
                f"{list(truth.camera.image_size)} px"
            )
        columns.append({"method": c.method, "status": "ok", "error": "", "camera": c.camera,
                        "scores": score.score_calibration(c, truth)})
    detection = None
    obs_path = Path(observations) if observations else dataset / "observations.json"
    if observations or obs_path.is_file():
        obs = read_observations(obs_path)
        check_same_dataset(obs_path, obs.dataset, dataset, expected, force)
        try:
            detection = score.detection_summary(score.detection_errors(obs, truth))
        except ValueError as exc:
            raise InputError(f"{obs_path}: {exc}") from None
    return {"truth": truth, "columns": columns, "detection": detection, "agreement": score.agreement(cals, truth)}


def run(args) -> int:
    inputs = [*dataset_inputs(args.dataset), *args.results, args.observations]
    check_output_file(args.json, "--json", inputs=inputs)  # before the work, not after it
    s = score_files(args.dataset, args.results, args.observations, force=args.force)
    print(comparison_table(s["truth"].camera, s["columns"], s["detection"], s["agreement"]),
          file=sys.stderr if args.json == STDOUT else sys.stdout)
    if args.json:
        write_json(args.json, {
            "dataset": str(args.dataset),
            "scores": {c["method"]: _json_safe(c["scores"]) for c in s["columns"]},
            "detection": s["detection"],
            "agreement": [{"a": a, "b": b, "rms_px": v} for (a, b), v in s["agreement"].items()],
        })
    return 0


def _json_safe(scores: dict) -> dict:
    """NaN (a score that does not exist, e.g. pose errors of a file without poses) as JSON null."""
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in scores.items()}
