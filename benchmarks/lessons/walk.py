"""Walk through the stages of :mod:`calib.zhang` on real numbers, for ``zhangbench explain``.

Every number of a stage is read from the record the pipeline itself keeps
(:func:`calib.zhang.pipeline.calibrate_stages`, one frozen dataclass per
stage, in the order of the paper: Zhang, MSR-TR-98-71 / TPAMI 2000), never
from a second run or a second implementation of the method:

1. the homographies with their normalising transforms and the DLT's
   singular values;
2. the closed form: the conditioning ``N``, ``V``, ``b`` and ``K`` (Appendix B's
   terms through :func:`calib.zhang.closed_form.intrinsics_from_b`), or the
   constrained closed form the pipeline fell back to, or the refusal;
3. the poses (``[r1 r2 r1 x r2]`` before and after the nearest rotation);
4. the linear radial distortion;
5. the maximum-likelihood refinement (its cost per iteration, the final
   values and their standard deviations).

What is computed here besides the stages is only arithmetic *about* their
outputs: reprojection residuals (through :func:`scenes.camera.project`),
errors against the truth, the orthonormality error, the condition number.

The result is a plain dict of numbers and lists (:func:`walk`), the
``stages`` of ``zhangbench.explain/1`` (``../shared/DESIGN.md``), plus
arrays for the plots under the key ``"_arrays"`` (dropped from the JSON).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from benchmarks.score import projection_field
from calib.calibrators.registry import check_model
from calib.errors import CalibrationError
from calib.zhang.closed_form import intrinsics_from_b
from calib.zhang.pipeline import calibrate_stages
from scenes import lenses
from scenes.camera import Camera, project
from scenes.errors import InputError
from scenes.rotation import rvec_to_matrix

#: Names of ``b``'s entries (Zhang's eq. (6)).
B_NAMES = ("B11", "B12", "B22", "B13", "B23", "B33")
K_NAMES = lenses.INTRINSIC_K_NAMES


@dataclasses.dataclass
class Truth:
    """What made the observations, when it is known.

    Attributes
    ----------
    camera : Camera
    poses : dict of view name -> (rvec (3,), tvec (3,))
        Board to camera, radians and the unit of the object points.
    """

    camera: Camera
    poses: dict

    @classmethod
    def from_ground_truth(cls, gt) -> "Truth":
        return cls(gt.camera, {v.name: (np.asarray(v.rvec, float), np.asarray(v.tvec, float)) for v in gt.views})


def _f(x) -> float:
    return float(x)


def _rms(res: Sequence[np.ndarray]) -> float:
    e2 = sum(float(np.sum(r * r)) for r in res)
    n = sum(len(r) for r in res)
    return math.sqrt(e2 / n) if n else math.nan


def residuals(camera: Camera, rvecs, tvecs, object_points, image_points) -> list[np.ndarray]:
    """Observed minus projected pixels of every view, (N_i, 2) each (:func:`scenes.camera.project`)."""
    return [np.asarray(uv, float) - project(np.asarray(X, float), r, t, camera)
            for X, uv, r, t in zip(object_points, image_points, rvecs, tvecs)]


def _camera(image_size, K, dist=(0.0,) * 5, lens: str = lenses.DEFAULT) -> Camera | None:
    try:
        return Camera(tuple(image_size), K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], tuple(float(d) for d in dist),
                      model=lens)
    except InputError:  # a stage's K that is not a camera (e.g. a negative focal length): no residuals for it
        return None


def _rotation_error_deg(rvec, rvec_true) -> float:
    R = rvec_to_matrix(np.asarray(rvec, float)) @ rvec_to_matrix(np.asarray(rvec_true, float)).T
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))))


def _intrinsics(K) -> dict:
    return {"fx": _f(K[0, 0]), "fy": _f(K[1, 1]), "cx": _f(K[0, 2]), "cy": _f(K[1, 2]), "skew": _f(K[0, 1])}


def _camera_values(cam: Camera) -> dict:
    """The camera's parameters by name, in the order of its lens model's table."""
    return dict(zip(cam.param_names, cam.to_vector().tolist()))


def _errors(values: dict, truth_values: dict) -> dict:
    return {k: _f(values[k] - truth_values[k]) for k in values if k in truth_values}


def _field(camera: Camera | None, truth: Truth | None, cols: int):
    if camera is None or truth is None:
        return None

    return projection_field(camera, truth.camera, cols)


def walk(object_points, image_points, image_size, model: dict | None = None, *, view_names=None,
         view: str | None = None, truth: Truth | None = None, field_cols: int = 32) -> dict:
    """Zhang's method stage by stage, with the symbols of the paper and their values.

    Parameters
    ----------
    object_points : list of (N_i, 3) array_like
        Board points (z = 0), any length unit.
    image_points : list of (N_i, 2) array_like, pixels
    image_size : (int, int)
    model : dict, optional
        The flags of ``zhangbench calibrate`` (:data:`calib.result.DEFAULT_MODEL`).
    view_names : list of str, optional
    view : str, optional
        The view whose homography and rows of ``V`` are shown (default: the first).
    truth : Truth, optional
        When given, every stage stands beside the truth and its error.
    field_cols : int
        Columns of the projection-error-field grid (with a truth).

    Returns
    -------
    dict
        ``{"model", "view", "n_views", "n_points", "image_size", "stages": {...},
        "refused": None or {"stage", "reason", "message"}, "_arrays": {...}}``.

    Raises
    ------
    CalibrationError
        Input that :func:`calib.zhang.inputs.pack_views` refuses (bad shapes, too few points...).
    """
    model = check_model(model)
    object_points = [np.asarray(p, float) for p in object_points]
    image_points = [np.asarray(p, float) for p in image_points]
    record = calibrate_stages(object_points, image_points, image_size, view_names=view_names, **model)
    views = record.views
    names = list(views.names)
    if record.equidistant is not None:
        return _walk_equidistant(record, object_points, image_points, model, truth, field_cols)
    if view is None:
        vi = 0
    elif view in names:
        vi = names.index(view)
    else:
        raise CalibrationError("bad_option", f"--view {view!r} is not one of the views {names}")
    w, h = views.image_size
    true_poses = None
    if truth is not None:
        missing = [n for n in names if n not in truth.poses]
        true_poses = None if missing else [truth.poses[n] for n in names]
    out = {"model": dict(model), "view": names[vi], "n_views": len(names), "n_points": views.n_points,
           "image_size": [int(w), int(h)], "stages": {}, "refused": None}
    arrays: dict = {"residuals": {}, "fields": {}, "view_names": names, "image_points": image_points}
    out["_arrays"] = arrays
    stages = out["stages"]
    true_values = _camera_values(truth.camera) if truth is not None else None
    if record.error is not None:
        out["refused"] = {"stage": record.refused_at, "reason": record.error.reason, "message": str(record.error)}

    # ---- 1. homographies (Section 2.2, Appendix A)
    stages["homographies"] = _homographies(record.homographies, views, vi, truth, true_poses)

    # ---- 2. closed form (Sections 2.3, 3.1, Appendix B)
    cs = record.closed_form
    arrays["V"] = cs.V
    block = _v_block(cs.V, cs.P, cs.VP_singular_values, vi, len(names))
    if cs.error is not None:
        stages["closed_form"] = {"refused": out["refused"], **block}
        return out
    closed = _constrained_stage(cs, block) if cs.result.fallback else _full_stage(cs.result, block)
    if truth is not None:
        _beside_truth(closed, cs.result.K, true_values)
    stages["closed_form"] = closed

    # ---- 3. extrinsics (Section 3.1, Appendix C)
    ext = record.extrinsics
    stages["extrinsics"] = _extrinsics(ext, names, vi, true_poses)
    cam_cf = _camera(views.image_size, cs.K_model)
    res_cf = residuals(cam_cf, ext.rvecs, ext.tvecs, object_points, image_points) if cam_cf is not None else None
    arrays["residuals"]["closed_form"] = res_cf
    arrays["fields"]["closed_form"] = _field(cam_cf, truth, field_cols)
    closed["rms_px"] = _rms(res_cf) if res_cf is not None else math.nan

    # ---- 4. linear radial distortion (Section 3.3)
    cam_di = _camera(views.image_size, cs.K_model, record.distortion_init.dist, model.get("lens", lenses.DEFAULT))
    res_di = residuals(cam_di, ext.rvecs, ext.tvecs, object_points, image_points) if cam_di is not None else None
    stages["distortion_init"] = _distortion_init(record.distortion_init, res_di, true_values)
    lens = lenses.get(model.get("lens", lenses.DEFAULT))
    if lens.name != lenses.DEFAULT:  # which of the lens's coefficients the linear estimate leaves at 0
        est = ("k1", "k2")[:max(0, min(2, int(record.distortion_init.n_radial)))]
        stages["distortion_init"]["start_at_zero"] = [n for n in lens.coeff_names if n not in est]
    arrays["residuals"]["distortion_init"] = res_di
    arrays["fields"]["distortion_init"] = _field(cam_di, truth, field_cols)

    # ---- 5. maximum likelihood (Sections 3.2, 3.3)
    res = record.refined
    if res is None:
        return out
    stages["refined"] = _refined(res, object_points, truth, true_poses, true_values, field_cols)
    if truth is not None:
        for key in ("closed_form", "distortion_init"):
            f = arrays["fields"][key]
            stages[key]["proj_rms_px"] = f.rms_px if f is not None else math.nan
    arrays["residuals"]["refined"] = residuals(res.camera, res.rvecs, res.tvecs, object_points, image_points)
    arrays["fields"]["refined"] = _field(res.camera, truth, field_cols)
    arrays["result"] = res
    return out


def _beside_truth(closed: dict, K: np.ndarray, true_values: dict) -> None:
    """Stage 2's intrinsics beside the truth: their errors, absolute and relative."""
    tv = {k: true_values[k] for k in K_NAMES}
    closed["truth"] = tv
    closed["error"] = _errors(_intrinsics(K), tv)
    closed["error_rel"] = {k: _f((closed[k] - tv[k]) / tv[k]) for k in ("fx", "fy", "cx", "cy")}


def _distortion_init(di, res_di, true_values: dict | None) -> dict:
    """Stage 4: ``k1``, ``k2``, the RMS of the residuals ``res_di`` they leave, and their errors."""
    dist0 = di.dist
    dinit = {"k1": _f(dist0[0]), "k2": _f(dist0[1]), "n_radial": di.n_radial}
    dinit["rms_px"] = _rms(res_di) if res_di is not None else math.nan
    if true_values is not None:
        dinit["truth"] = {"k1": true_values["k1"], "k2": true_values["k2"]}
        dinit["error"] = {"k1": _f(dist0[0] - true_values["k1"]), "k2": _f(dist0[1] - true_values["k2"])}
    return dinit


def _homographies(hom, views, vi: int, truth: Truth | None, true_poses) -> list[dict]:
    """Stage 1 per view: ``H``, the RMS of the DLT and of the refined ``H``, the normalisation of view ``vi``."""
    H = hom.H
    out = []
    for i, name in enumerate(views.names):
        n = int(views.counts[i])
        X = views.board_xy[i, :n]
        uv = views.uv_px[i, :n]

        def h_rms(Hi):
            q = X @ Hi[:, :2].T + Hi[:, 2]
            e = uv - q[:, :2] / q[:, 2:3]
            return math.sqrt(float(np.sum(e * e)) / n)

        entry = {"view": name, "H": (H[i] / H[i, 2, 2]).tolist(), "rms_px": h_rms(H[i]),
                 "rms_dlt_px": h_rms(hom.H_dlt[i]), "dlt_singular_values": hom.dlt_singular_values[i].tolist()}
        if i == vi:
            entry["T_board"] = hom.T_board[i].tolist()
            entry["T_image"] = hom.T_image[i].tolist()
        if true_poses is not None:
            r, t = true_poses[i]
            Rt = rvec_to_matrix(r)
            Ht = truth.camera.K @ np.stack([Rt[:, 0], Rt[:, 1], t], axis=1)
            Ht = Ht / Ht[2, 2]
            entry["truth"] = {"H": Ht.tolist()}
            entry["error"] = {"H_rel": _f(np.linalg.norm(H[i] / H[i, 2, 2] - Ht) / np.linalg.norm(Ht))}
        out.append(entry)
    return out


def _extrinsics(ext, names, vi: int, true_poses) -> list[dict]:
    """Stage 3 per view: the pose, how far ``Q`` was from a rotation, and the error against the truth."""
    I3 = np.eye(3)
    out = []
    for i, name in enumerate(names):
        e = {"view": name, "rvec": ext.rvecs[i].tolist(), "tvec": ext.tvecs[i].tolist(),
             "orthonormality_error": _f(np.linalg.norm(ext.Q[i].T @ ext.Q[i] - I3)),
             "orthonormality_error_after": _f(np.linalg.norm(ext.R_cam_board[i].T @ ext.R_cam_board[i] - I3))}
        if i == vi:
            e["Q"] = ext.Q[i].tolist()
            e["R"] = ext.R_cam_board[i].tolist()
        if true_poses is not None:
            r_t, t_t = true_poses[i]
            e["truth"] = {"rvec": np.asarray(r_t).tolist(), "tvec": np.asarray(t_t).tolist()}
            e["error"] = {"rotation_deg": _rotation_error_deg(ext.rvecs[i], r_t),
                          "translation": _f(np.linalg.norm(ext.tvecs[i] - np.asarray(t_t)))}
        out.append(e)
    return out


def _refined(res, object_points, truth: Truth | None, true_poses, true_values, field_cols: int) -> dict:
    """Stage 5: the final values, their standard deviations, the cost per iteration, and the errors."""
    vals = _camera_values(res.camera)
    refined = {**vals, "stddev": dict(res.stddev), "cost_history": [float(c) for c in res.cost_history],
               "rms_px": float(res.rms), "iterations": int(res.iterations), "converged": bool(res.converged),
               "message": res.message,
               "views": [{"view": n, "rvec": np.asarray(r).tolist(), "tvec": np.asarray(tt).tolist(),
                          "rms_px": float(e)} for n, r, tt, e in zip(res.view_names, res.rvecs, res.tvecs,
                                                                      res.per_view_rms)]}
    refined.update(_board_warp(res))
    if truth is not None:
        refined["truth"] = true_values
        refined["error"] = _errors(vals, true_values)
        if true_poses is not None:
            res_true = residuals(res.camera, res.rvecs, res.tvecs, object_points,
                                 [project(X, r, tt, truth.camera) for X, (r, tt) in zip(object_points, true_poses)])
            refined["rms_true_px"] = _rms(res_true)
        fld = _field(res.camera, truth, field_cols)
        refined["proj_rms_px"] = fld.rms_px
        refined["proj_max_px"] = fld.max_px
    return refined


def _board_warp(res) -> dict:
    """``board_warp_m`` (and its std) of a ``--board-warp`` result: mrcal's two bow parameters were two more
    columns of the LM; nothing for a flat board."""
    if not res.board_warp:
        return {}
    out = {"board_warp_m": np.asarray(res.board_warp["board_warp_m"]).tolist()}
    if "board_warp_stddev_m" in res.board_warp:
        out["board_warp_stddev_m"] = np.asarray(res.board_warp["board_warp_stddev_m"]).tolist()
    return out


def _walk_equidistant(record, object_points, image_points, model, truth, field_cols) -> dict:
    """A fisheye's walk (or a wide lens's whose raw points the closed form refused): the stages are the
    pipeline's own (:mod:`calib.zhang.fisheye_init`: which initialisation, its focal length and start),
    then the maximum-likelihood refinement."""
    views = record.views
    names = list(views.names)
    w, h = views.image_size
    out = {"model": dict(model), "view": names[0], "n_views": len(names), "n_points": views.n_points,
           "image_size": [int(w), int(h)], "stages": {}, "refused": None}
    arrays: dict = {"residuals": {}, "fields": {}, "view_names": names, "image_points": image_points}
    out["_arrays"] = arrays
    st = record.equidistant.stages
    res = record.refined
    if res is None:
        out["refused"] = {"stage": record.refused_at, "reason": record.error.reason, "message": str(record.error)}
        return out
    cs = record.closed_form
    if cs is not None and cs.error is not None:  # a wide lens's raw points: stages 1-2 ran, and the closed form refused
        true_poses = None
        if truth is not None and all(n in truth.poses for n in names):
            true_poses = [truth.poses[n] for n in names]
        out["stages"]["homographies"] = _homographies(record.homographies, views, 0, truth, true_poses)
        refusal = {"stage": "closed_form", "reason": cs.error.reason, "message": str(cs.error)}
        out["stages"]["closed_form"] = {"refused": refusal, **_v_block(cs.V, cs.P, cs.VP_singular_values, 0,
                                                                        len(names))}
        arrays["V"] = cs.V
    out["stages"]["initialisation"] = {
        "method": st["initialisation"], "equidistant_focal_px": _f(st["equidistant_focal_px"]),
        **_intrinsics(st["K_initial"]),
        "dist_initial": dict(zip(res.camera.lens.coeff_names, np.asarray(st["dist_initial"]).tolist())),
    }
    vals = _camera_values(res.camera)
    refined = {**vals, "stddev": dict(res.stddev), "cost_history": [float(c) for c in res.cost_history],
               "rms_px": float(res.rms), "iterations": int(res.iterations), "converged": bool(res.converged),
               "message": res.message, **_board_warp(res)}
    if truth is not None and truth.camera.model == res.camera.model:
        refined["truth"] = _camera_values(truth.camera)
        refined["error"] = _errors(vals, refined["truth"])
    if truth is not None:
        if all(n in truth.poses for n in names):  # the fitted camera and poses against the true corners
            refined["rms_true_px"] = _rms(residuals(res.camera, res.rvecs, res.tvecs, object_points,
                                                    [project(X, *truth.poses[n], truth.camera)
                                                     for X, n in zip(object_points, names)]))
        fld = _field(res.camera, truth, field_cols)
        refined["proj_rms_px"] = fld.rms_px
        refined["proj_max_px"] = fld.max_px
        arrays["fields"]["refined"] = fld
    out["stages"]["refined"] = refined
    arrays["residuals"]["refined"] = residuals(res.camera, res.rvecs, res.tvecs, object_points, image_points)
    arrays["result"] = res
    return out


def _full_stage(cf, block: dict) -> dict:
    """Stage 2 when the full closed form answered: V, b, B, Appendix B's terms and K."""
    alpha, beta, gamma, u0, v0, lam = intrinsics_from_b(cf.b, with_lambda=True)
    b = cf.b
    B = np.array([[b[0], b[1], b[3]], [b[1], b[2], b[4]], [b[3], b[4], b[5]]])
    return {**block, "N": cf.N.tolist(), "b": b.tolist(), "B": B.tolist(),
            "appendix_b": {"v0": _f(v0), "lambda": _f(lam), "alpha": _f(alpha), "beta": _f(beta),
                           "gamma": _f(gamma), "u0": _f(u0)},
            **_intrinsics(cf.K)}


def _constrained_stage(cs, block: dict) -> dict:
    """Stage 2 when the full closed form failed: its V (why it failed) and the constrained closed form's K."""
    return {**block, "N": cs.N.tolist(), "fallback": cs.result.fallback, **_intrinsics(cs.result.K)}


def _v_block(Vm: np.ndarray, P: np.ndarray, sv_p: np.ndarray, vi: int, n_views: int) -> dict:
    """The rows of the chosen view, ``V``, its singular values and the condition number of ``V P``."""
    sv_full = np.linalg.svd(Vm, compute_uv=False)
    m = P.shape[1]
    second = sv_p[m - 2] if len(sv_p) >= m - 1 else 0.0
    return {
        "v12": Vm[vi].tolist(), "v11_minus_v22": Vm[n_views + vi].tolist(),
        "V": Vm.tolist(), "V_singular_values": sv_full.tolist(),
        "unknowns": [B_NAMES[int(np.argmax(P[:, j]))] for j in range(m)],
        "VP_singular_values": np.asarray(sv_p).tolist(),
        # sigma_max / sigma_(m-1): how well the one null direction (b) stands apart; the last singular
        # value is the residual of V b = 0 itself (0 without noise), so sigma_max / sigma_min would be infinite.
        "condition_number": _f(sv_p[0] / second) if second > 0 else math.inf,
    }


def to_json(walked: dict) -> dict:
    """The ``zhangbench.explain/1`` document (no arrays; non-finite numbers as null)."""

    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items() if not k.startswith("_")}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, (float, np.floating)):
            return float(x) if math.isfinite(x) else None
        if isinstance(x, np.integer):
            return int(x)
        if isinstance(x, np.bool_):
            return bool(x)
        return x

    doc = {"format": "zhangbench.explain/1"}
    doc.update(clean(walked))
    return doc
