"""The covariance of any calibrator's result at its own parameters (OpenCV's, mrcal's), from our Jacobians.

The covariance itself, its formulas and its file form: :mod:`calib.covariance`
(a leaf module, since every result carries one). This module computes it with
the reprojection problem of :mod:`calib.zhang.problem`, so it sits above
:mod:`calib.zhang`.
"""

from __future__ import annotations

import math

import numpy as np

from calib.covariance import SIGMA_RULES, ParameterCovariance
from calib.model import Model
from calib.zhang.inputs import pack_views
from calib.zhang.problem import ParameterMap, ReprojectionProblem
from calib.zhang.weights import with_covariances
from scenes.errors import InputError


def covariance_at(result, observations, *, sigma_rule: str = "unbiased", aspect_ratio: float | None = None,
                  principal_point=None) -> ParameterCovariance:
    """The covariance of a result at its own parameters, from ``J^T J`` there (any calibrator).

    Used for OpenCV's and mrcal's results, which do not hand over their
    Jacobians: the Jacobians of :class:`calib.zhang.problem.ReprojectionProblem`
    (our own, checked against finite differences) at their camera and poses.
    At *their* optimum this is their covariance too (the problem is the same
    reprojection error); off an optimum the formula does not apply.

    Parameters
    ----------
    result : CalibrationResult
    observations : Observations
        What ``result`` was calibrated from (views matched by name).
    sigma_rule : str
        ``"unbiased"`` (``F / (2 N - n_free)``, OpenCV's and ours) or ``"mrcal"``
        (the standard deviation of the residual coordinates, as mrcal's uncertainty).
    aspect_ratio, principal_point
        With ``fix_aspect`` / ``fix_principal_point``: default, the result's own.

    Raises
    ------
    InputError
        Views of the result missing from the observations.
    numpy.linalg.LinAlgError
        ``J^T J`` singular at the result.
    """
    by_name = {v.name: v for v in observations.views}
    missing = [n for n in result.view_names if n not in by_name]
    if missing:
        raise InputError(f"the observations have no view(s) {missing[:5]} of the {result.method} result")
    views = [by_name[n] for n in result.view_names]
    packed = pack_views([v.object_points for v in views], [v.image_points for v in views],
                        observations.image_size, result.view_names)
    if all(v.covariances is not None for v in views):  # weighted points: whitened rows (calib.zhang.weights)
        packed = with_covariances(packed, [v.covariances for v in views])
    return covariance_of_views(packed, result.model, result.camera, result.rvecs, result.tvecs,
                               sigma_rule=sigma_rule, aspect_ratio=aspect_ratio, principal_point=principal_point)


def covariance_of_views(packed, model, camera, rvecs, tvecs, *, sigma_rule: str = "unbiased",
                        aspect_ratio: float | None = None, principal_point=None) -> ParameterCovariance:
    """:func:`covariance_at` on packed views (:func:`calib.zhang.inputs.pack_views`), in the order of the poses."""
    if sigma_rule not in SIGMA_RULES:
        raise ValueError(f"sigma_rule must be one of {SIGMA_RULES}, got {sigma_rule!r}")
    model = Model.from_dict(model)
    cam = camera
    pmap = ParameterMap(model, aspect_ratio=cam.fx / cam.fy if aspect_ratio is None else aspect_ratio,
                        principal_point=(cam.cx, cam.cy) if principal_point is None else principal_point)
    problem = ReprojectionProblem(packed, pmap)
    poses = np.concatenate([np.asarray(rvecs, float).reshape(-1, 3),
                            np.asarray(tvecs, float).reshape(-1, 3)], axis=1)
    e, blocks = problem.evaluate(pmap.free(cam.to_vector()), poses)
    dof = 2 * packed.n_points - problem.n_free
    if sigma_rule == "mrcal":
        sigma = float(np.std(e[problem.mask_uv > 0]))
    else:
        sigma = math.sqrt(float(np.sum(e * e)) / dof)
    return ParameterCovariance.from_normal_blocks(blocks.U, blocks.W, blocks.Vb, pmap.A, sigma, dof, sigma_rule,
                                                  observed_px=packed.uv_px[packed.mask > 0],
                                                  params=model.param_names)
