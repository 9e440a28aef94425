"""Trial metrics of circle-grid targets: how far circle images sit from the centres' projections.

For a trial whose target is a circle grid (empty otherwise: corners have no
such bias), over the observed circles of every view (:mod:`scenes.circle_bias`):

``persp_bias_rms_px``, ``persp_bias_max_px``
    The analytic perspective bias: centre of the image ellipse minus the
    projection of the centre (pinhole part, mapped through the lens's Jacobian).
``centroid_bias_rms_px``, ``centroid_bias_max_px``
    The image region's area centroid (perspective and distortion) minus the
    projection of the centre: what an ideal blob detector would be off by.
``det_minus_centroid_rms_px``
    Detected minus that centroid: the detector's own error once the geometric
    bias is accounted for (thresholding, pixels, noise).
``bias_only_fx_err``, ``bias_only_cx_err``, ``bias_only_cy_err``, ``bias_only_proj_rms_px``, ``bias_only_proj_aligned_rms_px``
    What the bias alone does to a calibration: ``calib.zhang`` on the same
    views with every observed circle placed exactly at its image centroid (no
    noise, no detector), scored against the truth (a corner target's
    equivalent would be exact).

The detection error itself (detected minus the true centre's projection) is
``det_rms_px`` and ``det_bias_*`` of :func:`benchmarks.score.detection_summary`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from benchmarks.score import score_calibration
from calib.calibrators.registry import calibrate_observations
from calib.observations import Observations
from scenes.circle_bias import image_centroid_px, perspective_bias_px


#: Every metric :func:`circle_bias_metrics` can store (the study parser's list of known metrics uses it).
METRICS = ("persp_bias_rms_px", "persp_bias_max_px", "centroid_bias_rms_px", "centroid_bias_max_px",
           "det_minus_centroid_rms_px") + tuple(
    f"bias_only_{k}" for k in ("fx_err", "cx_err", "cy_err", "proj_rms_px", "proj_aligned_rms_px"))


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if len(e) else float("nan")


def circle_bias_metrics(observations, truth, model: dict | None = None, tol_m: float = 1e-9) -> dict[str, float]:
    """The metrics of the module docstring for one trial ({} unless the target is a circle grid).

    ``model`` is the calibration model of the ``bias_only_*`` calibration (the trial's).
    """
    target = truth.target
    if getattr(target, "type", "") != "circles":
        return {}
    views = {v.name: v for v in truth.views}
    persp, centroid, det_minus, biased_views = [], [], [], []
    for ov in observations.views:
        tv = views.get(ov.name)
        obj = np.asarray(ov.object_points, float)
        if tv is None or not len(obj):
            continue
        d = np.linalg.norm(obj[:, None, :] - tv.object_points[None, :, :], axis=2)
        idx = np.argmin(d, axis=1)
        if np.any(d[np.arange(len(obj)), idx] > tol_m):
            continue  # not this truth's points: detection_errors reports it
        true_uv = tv.image_points[idx]
        persp.append(perspective_bias_px(truth.camera, tv.rvec, tv.tvec, obj, target.radius_m))
        c = image_centroid_px(truth.camera, tv.rvec, tv.tvec, obj, target.radius_m)
        centroid.append(c - true_uv)
        det_minus.append(np.asarray(ov.image_points, float) - c)
        biased_views.append(dataclasses.replace(ov, image_points=c))
    if not persp:
        return {}
    p, c, e = (np.concatenate(a) for a in (persp, centroid, det_minus))
    return {
        **_bias_only(observations, biased_views, truth, model or {}),
        "persp_bias_rms_px": _rms(p),
        "persp_bias_max_px": float(np.linalg.norm(p, axis=1).max()),
        "centroid_bias_rms_px": _rms(c),
        "centroid_bias_max_px": float(np.linalg.norm(c, axis=1).max()),
        "det_minus_centroid_rms_px": _rms(e),
    }


def _bias_only(observations, views, truth, model: dict) -> dict[str, float]:
    """Calibrate the noise-free centroids (``bias_only_*`` of the module docstring); {} if that fails."""
    try:
        res = calibrate_observations("zhang", Observations(observations.image_size, "centroids", views), dict(model))
        sc = score_calibration(res, truth)
    except Exception:  # noqa: BLE001 (a degenerate pose set: the trial's own calibrations report it)
        return {}
    keys = ("fx_err", "cx_err", "cy_err", "proj_rms_px", "proj_aligned_rms_px")
    return {f"bias_only_{k}": float(sc[k]) for k in keys}
