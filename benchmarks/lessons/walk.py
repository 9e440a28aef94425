"""Walk through the stages of :mod:`calib.zhang` on real numbers, for ``zhangbench explain``.

Every number comes from calling the stage functions of :mod:`calib.zhang`
in the order of the paper (Zhang, MSR-TR-98-71 / TPAMI 2000), never from a
second implementation of the method:

1. :func:`calib.zhang.homography.dlt` and :func:`~calib.zhang.homography.estimate_homographies`
   (the normalising transforms, the DLT singular values, ``H``);
2. :func:`calib.zhang.closed_form.closed_form_intrinsics`, with
   :func:`~calib.zhang.closed_form.constraint_matrix` for ``V`` and
   :func:`~calib.zhang.closed_form.intrinsics_from_b` for Appendix B's terms;
3. :func:`calib.zhang.extrinsics.poses_from_homographies` (``[r1 r2 r1 x r2]``
   before and after the nearest rotation);
4. :func:`calib.zhang.distortion_init.initial_radial`;
5. :func:`calib.zhang.calibrate` for the maximum-likelihood refinement (its
   cost per iteration, the final values and their standard deviations); the
   pipeline's own copies of the stages 1-4 (``result.stages``) are compared
   with ours (``pipeline_agrees``).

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

from calib.zhang import closed_form as cf_mod
from calib.zhang import homography as h_mod
from calib.zhang.distortion_init import initial_radial
from calib.errors import CalibrationError
from calib.zhang.extrinsics import poses_from_homographies
from calib.zhang.inputs import pack_views
from scenes.camera import Camera, project
from scenes.errors import InputError
from scenes.rotation import rvec_to_matrix

#: Names of ``b``'s entries (Zhang's eq. (6)).
B_NAMES = ("B11", "B12", "B22", "B13", "B23", "B33")
K_NAMES = ("fx", "fy", "cx", "cy", "skew")
DIST_NAMES = ("k1", "k2", "p1", "p2", "k3")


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


def _camera(image_size, K, dist=(0.0,) * 5) -> Camera | None:
    try:
        return Camera(tuple(image_size), K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], tuple(float(d) for d in dist))
    except InputError:  # a stage's K that is not a camera (e.g. a negative focal length): no residuals for it
        return None


def _rotation_error_deg(rvec, rvec_true) -> float:
    R = rvec_to_matrix(np.asarray(rvec, float)) @ rvec_to_matrix(np.asarray(rvec_true, float)).T
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))))


def _intrinsics(K) -> dict:
    return {"fx": _f(K[0, 0]), "fy": _f(K[1, 1]), "cx": _f(K[0, 2]), "cy": _f(K[1, 2]), "skew": _f(K[0, 1])}


def _camera_values(cam: Camera) -> dict:
    out = {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "skew": cam.skew}
    out.update(dict(zip(DIST_NAMES, cam.dist)))
    return out


def _errors(values: dict, truth_values: dict) -> dict:
    return {k: _f(values[k] - truth_values[k]) for k in values if k in truth_values}


def _field(camera: Camera | None, truth: Truth | None, cols: int):
    if camera is None or truth is None:
        return None
    from benchmarks.score import projection_field  # noqa: PLC0415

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
    from calib.calibrators.registry import check_model  # noqa: PLC0415

    model = check_model(model)
    object_points = [np.asarray(p, float) for p in object_points]
    image_points = [np.asarray(p, float) for p in image_points]
    views = pack_views(object_points, image_points, image_size, view_names)
    names = list(views.names)
    if view is None:
        vi = 0
    elif view in names:
        vi = names.index(view)
    else:
        raise CalibrationError("bad_option", f"--view {view!r} is not one of the views {names}")
    w, h = views.image_size
    pp = (0.5 * (w - 1), 0.5 * (h - 1)) if model["fix_principal_point"] else None
    aspect = 1.0 if model["fix_aspect"] else None
    true_poses = None
    if truth is not None:
        missing = [n for n in names if n not in truth.poses]
        true_poses = None if missing else [truth.poses[n] for n in names]
    out = {"model": dict(model), "view": names[vi], "n_views": len(names), "n_points": views.n_points,
           "image_size": [int(w), int(h)], "stages": {}, "refused": None, "pipeline_agrees": None}
    arrays: dict = {"residuals": {}, "fields": {}, "view_names": names, "image_points": image_points}
    out["_arrays"] = arrays
    stages = out["stages"]
    true_values = _camera_values(truth.camera) if truth is not None else None

    # ---- 1. homographies (Section 2.2, Appendix A)
    Hn, T_board, T_image, dlt_sv = h_mod.dlt(views.board_xy, views.uv_px, views.mask)
    H, _ = h_mod.estimate_homographies(views.board_xy, views.uv_px, views.mask)
    H_dlt = np.linalg.inv(T_image) @ Hn @ T_board
    hom = []
    for i, name in enumerate(names):
        n = int(views.counts[i])
        X = views.board_xy[i, :n]
        uv = views.uv_px[i, :n]

        def h_rms(Hi):
            q = X @ Hi[:, :2].T + Hi[:, 2]
            e = uv - q[:, :2] / q[:, 2:3]
            return math.sqrt(float(np.sum(e * e)) / n)

        entry = {"view": name, "H": (H[i] / H[i, 2, 2]).tolist(), "rms_px": h_rms(H[i]),
                 "rms_dlt_px": h_rms(H_dlt[i]), "dlt_singular_values": dlt_sv[i].tolist()}
        if i == vi:
            entry["T_board"] = T_board[i].tolist()
            entry["T_image"] = T_image[i].tolist()
        if true_poses is not None:
            r, t = true_poses[i]
            Rt = rvec_to_matrix(r)
            Ht = truth.camera.K @ np.stack([Rt[:, 0], Rt[:, 1], t], axis=1)
            Ht = Ht / Ht[2, 2]
            entry["truth"] = {"H": Ht.tolist()}
            entry["error"] = {"H_rel": _f(np.linalg.norm(H[i] / H[i, 2, 2] - Ht) / np.linalg.norm(Ht))}
        hom.append(entry)
    stages["homographies"] = hom

    # ---- 2. closed form (Sections 2.3, 3.1, Appendix B)
    P = cf_mod.unknowns(model["skew"], pp is not None, aspect)
    try:  # the pipeline's own choice: the full closed form, or the constrained one when that fails
        cf = cf_mod.initial_intrinsics(H, views.image_size, skew=model["skew"], principal_point=pp,
                                       aspect=aspect, names=names)
    except CalibrationError as exc:
        out["refused"] = {"stage": "closed_form", "reason": exc.reason, "message": str(exc)}
        N = np.diag([2.0 / (w + h)] * 2 + [1.0])
        N[:2, 2] = -N[0, 0] * np.array(pp if pp is not None else (0.5 * (w - 1), 0.5 * (h - 1)))
        Vm = cf_mod.constraint_matrix(N @ H)
        sv_p = np.linalg.svd(Vm @ P, compute_uv=False)
        stages["closed_form"] = {"refused": out["refused"], **_v_block(Vm, P, sv_p, vi, len(names))}
        out["_arrays"]["V"] = Vm
        return out
    if cf.fallback:
        closed, K0 = _constrained_stage(H, P, pp, cf, vi, names, views.image_size, arrays)
    else:
        closed, K0 = _full_stage(H, P, cf, vi, names, model, arrays)
    if truth is not None:
        tv = {k: true_values[k] for k in K_NAMES}
        closed["truth"] = tv
        closed["error"] = _errors(_intrinsics(cf.K), tv)
        closed["error_rel"] = {k: _f((closed[k] - tv[k]) / tv[k]) for k in ("fx", "fy", "cx", "cy")}
    stages["closed_form"] = closed

    # ---- 3. extrinsics (Section 3.1, Appendix C)
    R, rvecs, t, Q = poses_from_homographies(K0, H, return_unorthonormal=True)
    I3 = np.eye(3)
    ext = []
    for i, name in enumerate(names):
        e = {"view": name, "rvec": rvecs[i].tolist(), "tvec": t[i].tolist(),
             "orthonormality_error": _f(np.linalg.norm(Q[i].T @ Q[i] - I3)),
             "orthonormality_error_after": _f(np.linalg.norm(R[i].T @ R[i] - I3))}
        if i == vi:
            e["Q"] = Q[i].tolist()
            e["R"] = R[i].tolist()
        if true_poses is not None:
            r_t, t_t = true_poses[i]
            e["truth"] = {"rvec": np.asarray(r_t).tolist(), "tvec": np.asarray(t_t).tolist()}
            e["error"] = {"rotation_deg": _rotation_error_deg(rvecs[i], r_t),
                          "translation": _f(np.linalg.norm(t[i] - np.asarray(t_t)))}
        ext.append(e)
    stages["extrinsics"] = ext
    cam_cf = _camera(views.image_size, K0)
    res_cf = residuals(cam_cf, rvecs, t, object_points, image_points) if cam_cf is not None else None
    arrays["residuals"]["closed_form"] = res_cf
    arrays["fields"]["closed_form"] = _field(cam_cf, truth, field_cols)
    closed["rms_px"] = _rms(res_cf) if res_cf is not None else math.nan

    # ---- 4. linear radial distortion (Section 3.3)
    n_rad = min(int(model["radial"]), 2)
    k = initial_radial(K0, R, t, views.board_xy, views.uv_px, views.mask, n_rad)
    dist0 = np.zeros(5)
    dist0[:n_rad] = k
    dinit = {"k1": _f(dist0[0]), "k2": _f(dist0[1]), "n_radial": n_rad}
    cam_di = _camera(views.image_size, K0, dist0)
    res_di = residuals(cam_di, rvecs, t, object_points, image_points) if cam_di is not None else None
    dinit["rms_px"] = _rms(res_di) if res_di is not None else math.nan
    if truth is not None:
        dinit["truth"] = {"k1": true_values["k1"], "k2": true_values["k2"]}
        dinit["error"] = {"k1": _f(dist0[0] - true_values["k1"]), "k2": _f(dist0[1] - true_values["k2"])}
    stages["distortion_init"] = dinit
    arrays["residuals"]["distortion_init"] = res_di
    arrays["fields"]["distortion_init"] = _field(cam_di, truth, field_cols)

    # ---- 5. maximum likelihood (Sections 3.2, 3.3): the pipeline itself
    from calib.zhang import calibrate  # noqa: PLC0415

    try:
        res = calibrate(object_points, image_points, views.image_size, view_names=names, **model)
    except CalibrationError as exc:
        out["refused"] = {"stage": "refined", "reason": exc.reason, "message": str(exc)}
        return out
    st = res.stages
    out["pipeline_agrees"] = bool(
        np.allclose(st["K_closed_form"], cf.K, rtol=1e-12, atol=0)
        and np.allclose(st["K_initial"], K0, rtol=1e-12, atol=0)
        and np.allclose(st["dist_initial"][:2], dist0[:2], rtol=1e-9, atol=1e-15)
        and np.allclose(np.asarray(st["homographies"]) / np.asarray(st["homographies"])[:, 2:3, 2:3],
                        H / H[:, 2:3, 2:3], rtol=1e-12, atol=1e-12))
    vals = _camera_values(res.camera)
    refined = {**vals, "stddev": dict(res.stddev), "cost_history": [float(c) for c in res.cost_history],
               "rms_px": float(res.rms), "iterations": int(res.iterations), "converged": bool(res.converged),
               "message": res.message,
               "views": [{"view": n, "rvec": np.asarray(r).tolist(), "tvec": np.asarray(tt).tolist(),
                          "rms_px": float(e)} for n, r, tt, e in zip(res.view_names, res.rvecs, res.tvecs,
                                                                      res.per_view_rms)]}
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
        for key, cam in (("closed_form", cam_cf), ("distortion_init", cam_di)):
            f = arrays["fields"][key]
            stages[key]["proj_rms_px"] = f.rms_px if f is not None else math.nan
    stages["refined"] = refined
    arrays["residuals"]["refined"] = residuals(res.camera, res.rvecs, res.tvecs, object_points, image_points)
    arrays["fields"]["refined"] = _field(res.camera, truth, field_cols)
    arrays["result"] = res
    return out


def _full_stage(H, P, cf, vi: int, names, model: dict, arrays: dict):
    """Stage 2 when the full closed form answered: V, b, B, Appendix B's terms and K; and K put on the model."""
    Vm = cf_mod.constraint_matrix(cf.N @ H)
    arrays["V"] = Vm
    alpha, beta, gamma, u0, v0, lam = cf_mod.intrinsics_from_b(cf.b, with_lambda=True)
    b = cf.b
    B = np.array([[b[0], b[1], b[3]], [b[1], b[2], b[4]], [b[3], b[4], b[5]]])
    closed = {**_v_block(Vm, P, cf.singular_values, vi, len(names)),
              "N": cf.N.tolist(), "b": b.tolist(), "B": B.tolist(),
              "appendix_b": {"v0": _f(v0), "lambda": _f(lam), "alpha": _f(alpha), "beta": _f(beta),
                             "gamma": _f(gamma), "u0": _f(u0)},
              **_intrinsics(cf.K)}
    K0 = cf.K.copy()
    if model["fix_aspect"] and model["skew"]:
        # as calib.zhang.pipeline puts K on the model: fx = fy = sqrt(fx fy) (aspect 1)
        f = math.sqrt(K0[0, 0] * K0[1, 1])
        K0[0, 0] = K0[1, 1] = f
    return closed, K0


def _constrained_stage(H, P, pp, cf, vi: int, names, image_size, arrays: dict):
    """Stage 2 when the full closed form failed: its V (why it failed) and the constrained closed form's K."""
    w, h = image_size
    N = np.diag([2.0 / (w + h)] * 2 + [1.0])
    N[:2, 2] = -N[0, 0] * np.array(pp if pp is not None else (0.5 * (w - 1), 0.5 * (h - 1)))
    Vm = cf_mod.constraint_matrix(N @ H)
    arrays["V"] = Vm
    sv_p = np.linalg.svd(Vm @ P, compute_uv=False)
    closed = {**_v_block(Vm, P, sv_p, vi, len(names)), "N": N.tolist(), "fallback": cf.fallback,
              **_intrinsics(cf.K)}
    return closed, cf.K.copy()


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
