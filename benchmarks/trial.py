"""One Monte Carlo trial: truth -> observations -> every calibrator -> scores.

This is the function the runner ships to its workers (a process pool or a
Dask cluster), so it takes and returns plain picklable data and never raises:
a failure is returned with its error and the study goes on.

- ``detector = "oracle"``: the truth comes from the spec alone
  (:func:`scenes.truth.make_ground_truth`, or the paper's planes for
  ``truth = "zhang1999"``) and :func:`calib.detection.detect.oracle_observations` adds
  seeded Gaussian noise: nothing is rendered.
- any other detector: the dataset is rendered through the cache
  (:mod:`benchmarks.cache`) and detected with :func:`calib.detection.detect.detect_dataset`.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import score
from benchmarks.bound import bound_of_views
from benchmarks.cache import dataset_for
from benchmarks.circle_bias import circle_bias_metrics
from benchmarks.lessons import degenerate
from benchmarks.study import Trial
from benchmarks.zhang1999 import paper_ground_truth
from calib.calibrators.plugins import is_external_calibrator
from calib.calibrators.registry import ImageSet, available_methods, calibrate_observations, needs_images
from calib.detection.detect import IMAGE_DETECTORS, detect_dataset, oracle_observations, resolve_detector
from scenes.errors import InputError
from scenes.io import number, read_json, write_json
from scenes.spec import parse_spec, rng_for
from scenes.truth import make_ground_truth, read_ground_truth, view_image_path


def _error_text(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def prepare(trial: Trial, cache_dir: str | os.PathLike | None):
    """The truth and the observations of one trial.

    Returns
    -------
    truth : GroundTruth
    observations : Observations
    """
    spec = parse_spec(trial.spec, where=f"trial {trial.trial_id}")
    if trial.truth == "degenerate":  # a case of the degeneracy gallery: its own poses and noise
        name = trial.factors["case"]
        truth = degenerate.case_truth(name, degenerate.case_rng(trial.seed, name))
        return truth, degenerate.observations(truth, degenerate.get_case(name).sigma_px, rng_for(trial.seed, "oracle"))
    if trial.detector == "oracle":
        if trial.truth == "zhang1999":
            truth = paper_ground_truth(spec.camera, spec.poses.views, trial.plane_angle_deg, rng_for(trial.seed, "planes"))
        else:

            truth = make_ground_truth(spec)
        obs = oracle_observations(truth, trial.oracle_sigma_px, rng_for(trial.seed, "oracle"))
        return truth, obs

    if trial.detector in IMAGE_DETECTORS:  # refused on this cell's board (mrgingham on 9 x 6): its reason, no render
        resolve_detector(spec.target, trial.detector)
    folder = dataset_for(spec, cache_dir)
    with warnings.catch_warnings():  # dropped views are counted in the trial's metrics, not printed
        warnings.simplefilter("ignore")
        obs = detect_dataset(folder, detector=trial.detector)
    return read_ground_truth(folder), obs


def calibrate_and_score(method: str, obs, truth, model, field_cols: int = 64, available: dict | None = None,
                        images=None) -> dict:
    """One calibrator on the observations, scored against the truth: the one path of studies and the demo.

    Never raises: a calibrator that is unavailable or fails, or a score that
    fails, is a result with its reason.

    Parameters
    ----------
    method : str
        A registered calibrator, or a plug-in (entry point or ``cmd:``, :mod:`calib.plugins`).
    obs : Observations
    truth : GroundTruth
    model : Model or dict
    field_cols : int
        Grid columns of the projection scores.
    available : dict, optional
        :func:`calib.calibrators.registry.available_methods` (asked when not given).
    images : ImageSet, optional
        The images, for a calibrator that fits them (:func:`calib.calibrators.registry.needs_images`).

    Returns
    -------
    outcome : dict
        ``status`` (``"ok"``, ``"failed"``, ``"unavailable"``), ``error``,
        ``metrics`` (:func:`benchmarks.score.score_calibration`, the iterations,
        convergence and each reported stddev with its z-score), ``result``
        (the CalibrationResult, or None) and ``elapsed_s`` (of the calibration).
    """
    available = _availability(available_methods([method]) if available is None else available)
    out = {"status": "ok", "error": "", "metrics": {}, "result": None, "elapsed_s": 0.0}
    reason = available.get(method) or _plugin_status(method)  # a registered calibrator, or a plug-in
    if reason is not True:
        return {**out, "status": "unavailable", "error": str(reason)}
    t0 = time.perf_counter()
    try:
        res = calibrate_observations(method, obs, model, images=images if needs_images(method) else None)
    except Exception as exc:  # noqa: BLE001 (a failing calibrator is a result, recorded with its error)
        return {**out, "status": "failed", "error": _error_text(exc), "elapsed_s": time.perf_counter() - t0}
    elapsed = time.perf_counter() - t0
    try:
        metrics = score.score_calibration(res, truth, field_cols)
    except Exception as exc:  # noqa: BLE001
        return {**out, "status": "failed", "error": f"scoring failed: {_error_text(exc)}", "elapsed_s": elapsed}
    metrics["iterations"] = int(res.iterations)
    metrics["converged"] = 1.0 if res.converged else 0.0
    for name in res.camera.param_names:  # its lens's names (scenes.lenses)
        std = res.stddev.get(name)
        if std is not None and math.isfinite(std):
            metrics[f"{name}_std"] = float(std)
            if std > 0 and f"{name}_err" in metrics:  # error / reported stddev: ~N(0, 1) over trials when honest
                metrics[f"{name}_z"] = metrics[f"{name}_err"] / float(std)
    return {**out, "metrics": metrics, "result": res, "elapsed_s": elapsed}


def image_set(trial: Trial, cache_dir, obs):
    """The :class:`calib.calibrators.registry.ImageSet` of a rendered trial's dataset (for calibrators that fit the images)."""
    spec = parse_spec(trial.spec, where=f"trial {trial.trial_id}")
    folder = dataset_for(spec, cache_dir)  # cached by prepare(): no render
    return ImageSet({v.name: view_image_path(folder, v.name) for v in obs.views}, spec.target, spec.sensor)


def calibrate_all(trial: Trial, truth, obs, images=None) -> tuple[dict, list]:
    """Every calibrator of the trial on the same observations, each scored (:func:`calibrate_and_score`).

    Returns
    -------
    scores : dict of method -> {"status", "error", "metrics"}
        ``status`` is ``"ok"``, ``"failed"`` (with the calibrator's error) or
        ``"unavailable"`` (with the reason).
    results : list of CalibrationResult
        The successful ones, in the trial's calibrator order.
    """
    available = available_methods(trial.calibrators)  # probe only these: mrcal's probe starts a server
    out: dict[str, Any] = {}
    results = []
    for method in trial.calibrators:
        o = calibrate_and_score(method, obs, truth, dict(trial.model), trial.field_cols, available, images)
        out[method] = {"status": o["status"], "error": o["error"], "metrics": o["metrics"]}
        if o["result"] is not None:
            results.append(o["result"])
    for (a, b), rms in score.agreement(results, truth, trial.field_cols).items():
        out[a]["metrics"][f"agree_{b}_px"] = rms
        out[b]["metrics"][f"agree_{a}_px"] = rms
    return out, results


def _plugin_status(method: str):
    """True for a plug-in calibrator (entry point or cmd:, :mod:`calib.plugins`), else why it cannot run."""
    return True if is_external_calibrator(method) else f"calibrator {method!r} is not registered"


def _availability(avail) -> dict:
    """Normalise ``available_methods()`` to ``{name: True or reason}``."""
    if isinstance(avail, dict):
        return {k: (True if v is True or v is None or v == "" else v) for k, v in avail.items()}
    return {k: True for k in avail}


def run_trial(trial: Trial, cache_dir: str | None = None) -> dict:
    """Run one trial; never raises.

    Returns
    -------
    record : dict
        ``trial_id``, ``status`` (``"ok"`` or ``"failed"``), ``error``,
        ``metrics`` (trial-level: detection error, points and views seen),
        ``scores`` (see :func:`calibrate_all`), ``elapsed_s``.
    """
    t0 = time.perf_counter()
    record = {"trial_id": trial.trial_id, "status": "ok", "error": "", "metrics": {}, "scores": {}}
    try:
        truth, obs = prepare(trial, cache_dir)
        det = score.detection_summary(score.detection_errors(obs, truth))
        det.update(circle_bias_metrics(obs, truth, trial.model))  # circle grids only: the bias of circle centres
        det["views_observed"] = len(obs.views)
        det["views_dropped"] = len(getattr(obs, "dropped", []) or [])
        record["metrics"] = {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in det.items()}
        if trial.bound:
            record["metrics"].update(bound_metrics(trial, cache_dir))

        images = image_set(trial, cache_dir, obs) if trial.renders and any(map(needs_images, trial.calibrators)) else None
        record["scores"], _ = calibrate_all(trial, truth, obs, images)
    except Exception as exc:  # noqa: BLE001 (recorded, the study goes on)
        record["status"] = "failed"
        record["error"] = _error_text(exc)
    record["elapsed_s"] = time.perf_counter() - t0
    record["metrics"] = {k: v for k, v in record["metrics"].items() if not (isinstance(v, float) and math.isnan(v))}
    return record


def bound_metrics(trial: Trial, cache_dir: str | os.PathLike | None) -> dict:
    """``crlb_<param>``, ``crlb_field_rms_px``, ``render_error_rel_noise``, ``render_error_shift_std`` of the trial's dataset.

    Cached (JSON in ``<cache_dir>/bounds``, keyed by the dataset spec and the
    model), so the detectors of a cell, which share the trial's dataset, compute it once.
    """

    spec = parse_spec(trial.spec, where=f"trial {trial.trial_id}")
    # "sharp-coverage": an exact board's bound is the sharp board's (benchmarks.bound), not the
    # bilinear board's that older caches hold
    tag = ["sharp-coverage"] if trial.render_error else ["sharp-coverage", "no-render-error"]
    key = hashlib.sha256(json.dumps([spec.content_hash(), trial.model, *tag],
                                    sort_keys=True).encode()).hexdigest()[:32]
    path = Path(cache_dir) / "bounds" / f"{key}.json" if cache_dir else None
    if path is not None and path.is_file():
        try:  # ours, but a file on disk: every value is checked; a bad one is computed afresh
            cached = read_json(path, "bound cache")
            return {str(k): number(v, f"{path}: {k}") for k, v in cached.items()}
        except (InputError, AttributeError):
            pass
    truth = make_ground_truth(spec)
    res = bound_of_views(truth.camera, spec.target, [(v.rvec, v.tvec) for v in truth.views], render=spec.render,
                         lighting=spec.lighting, sensor=spec.sensor, model=trial.model, seed=spec.seed,
                         render_error=trial.render_error)
    out = {f"crlb_{k}": float(v) for k, v in res["crlb_std"].items()}
    out["crlb_field_rms_px"] = float(res["field_rms_px"])
    if trial.render_error:  # not measured: left out (the report's medians are over the trials that have it)
        out["render_error_rel_noise"] = float(res["render_error_rel_noise"])
        out["render_error_shift_std"] = float(res["render_error_shift_std"])
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, out)
    return out
