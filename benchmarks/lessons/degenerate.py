"""The degeneracy gallery: small datasets that each show one classic way calibration fails.

``zhangbench explain --degenerate`` lists the cases, ``--degenerate CASE``
runs one: it builds the case's ground truth (oracle corners where rendering
would add nothing to the failure; ``noise_growing`` renders, since blur is
what it is about), runs zhang, opencv and mrcal
(:mod:`calib.calibrators.registry`) on the same observations, scores them against the
truth (:func:`benchmarks.score.score_calibration`) and explains the outcome by
``V`` and ``J^T J`` (:mod:`benchmarks.lessons.observability`): rank, smallest
singular values, and the weakest direction named in parameters.

Every oracle case is a function of a seeded generator (:func:`case_truth`), so
the study ``benchmarks/studies/degeneracy.toml`` runs the same cases as Monte
Carlo trials (``truth = "degenerate"``, factor ``case``). The rendered case
(:data:`RENDERED`) is not in the study: it renders a sweep of defocus
(:func:`blur_sweep`) through the render cache (:mod:`benchmarks.cache`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import warnings

import numpy as np
from tqdm import tqdm

from benchmarks.cache import dataset_for
from benchmarks.lessons import observability as obsv
from benchmarks.lessons.messages import Messages
from benchmarks.lessons.observability import _direction
from benchmarks.score import detection_errors, detection_summary, projection_field, score_calibration
from calib.calibrators.registry import available_methods, calibrate_observations
from calib.detection.detect import detect_dataset, oracle_observations
from calib.observations import Observations, ViewObservation
from scenes.camera import Camera, project
from scenes.errors import InputError
from scenes.rotation import matrix_to_rvec, rvec_to_matrix
from scenes.spec import load_spec, parse_spec, rng_for
from scenes.target import Chessboard
from scenes.truth import GroundTruth, ViewTruth, read_ground_truth, view_name


#: The gallery's camera: VGA, a little anisotropic, no distortion unless a case needs it.
CAMERA = Camera((640, 480), 610.0, 600.0, 321.3, 238.7, 0.0, (0.0, 0.0, 0.0, 0.0, 0.0))
#: A lens with strong barrel distortion (the boards-near-the-centre case).
DISTORTED = dataclasses.replace(CAMERA, dist=(-0.32, 0.13, 0.0, 0.0, -0.02))
BOARD = Chessboard(9, 6, 0.03)
PINHOLE = {"skew": False, "radial": 0, "tangential": False, "fix_aspect": False, "fix_principal_point": False}
#: The usual full model (the rendered case: its camera has the default spec's distortion).
FULL = {**PINHOLE, "radial": 3, "tangential": True}


@dataclasses.dataclass(frozen=True)
class Case:
    """One degeneracy case.

    Attributes
    ----------
    name : str
    model : dict
        The model flags every calibrator is asked for.
    sigma_px : float
        Oracle noise per coordinate, pixels.
    expect : str
        ``"refusal"`` (zhang must refuse) or ``"silent"`` (a calibrator returns a large
        error with a small reported RMS).
    unobservable : tuple of str
        Parameters the explanation must name (at least one of them in the direction of ``explained_by``).
    explained_by : str
        ``"null"``: the intrinsics' null space or weakest direction of ``J^T J`` (poses eliminated);
        ``"edge"``: the direction the projection at the image's edges depends on most per unit of
        information; ``"bias"``: the parameters that absorb a systematic bias.
    """

    name: str
    model: dict
    sigma_px: float
    expect: str
    unobservable: tuple
    explained_by: str = "null"
    rendered: bool = False


def look(camera: Camera, board: Chessboard, axis_deg: float, tilt_deg: float, centre_frac=(0.5, 0.5),
         depth_m: float = 0.6, spin_deg: float = 0.0):
    """A board pose: spun by ``spin_deg`` in its plane, tilted ``tilt_deg`` about the in-image axis at ``axis_deg``
    (0 = the image's u axis, 90 = its v axis), its centre on the ray of pixel ``centre_frac * (w, h)`` at ``depth_m``.

    Returns
    -------
    rvec : (3,) ndarray, radians
    tvec : (3,) ndarray, metres
    """
    a = math.radians(axis_deg)
    R = rvec_to_matrix(np.array([math.cos(a), math.sin(a), 0.0]) * math.radians(tilt_deg)) @ \
        rvec_to_matrix(np.array([0.0, 0.0, math.radians(spin_deg)]))
    w, h = camera.image_size
    u, v = centre_frac[0] * (w - 1), centre_frac[1] * (h - 1)
    ray = np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
    centre = board.object_points().mean(axis=0)
    return matrix_to_rvec(R), ray * depth_m - R @ centre


def _truth(camera: Camera, board: Chessboard, poses) -> GroundTruth:
    obj = board.object_points()
    w, h = camera.image_size
    views = []
    for i, (r, t) in enumerate(poses):
        uv = project(obj, r, t, camera)
        vis = (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
        views.append(ViewTruth(view_name(i), np.asarray(r, float), np.asarray(t, float), obj.copy(), uv, vis))
    return GroundTruth(camera, board, views)


def _jitter(rng, scale):
    return rng.uniform(-scale, scale)


def _one_view(rng):
    return _truth(CAMERA, BOARD, [look(CAMERA, BOARD, 45 + _jitter(rng, 20), 30 + _jitter(rng, 5))])


def _two_views(rng):
    return _truth(CAMERA, BOARD, [look(CAMERA, BOARD, 0 + _jitter(rng, 10), 30, (0.45, 0.5)),
                                  look(CAMERA, BOARD, 90 + _jitter(rng, 10), 30, (0.55, 0.5))])


def _fronto(rng, tilt_deg=(0.2, 0.8)):
    poses = []
    for i in range(5):
        poses.append(look(CAMERA, BOARD, rng.uniform(0, 360), rng.uniform(*tilt_deg),
                          (rng.uniform(0.4, 0.6), rng.uniform(0.4, 0.6)), rng.uniform(0.5, 0.7), rng.uniform(-30, 30)))
    return _truth(CAMERA, BOARD, poses)


#: The one-axis case's tilt: every board at +-35 degrees about the image's v axis.
ONE_AXIS_TILT_DEG = 35.0


def _one_axis(rng):
    poses = []
    for i in range(6):
        tilt = (1 if i % 2 else -1) * ONE_AXIS_TILT_DEG
        poses.append(look(CAMERA, BOARD, 90.0, tilt, (rng.uniform(0.4, 0.6), rng.uniform(0.4, 0.6)),
                          rng.uniform(0.5, 0.7), rng.uniform(-20, 20)))
    return _truth(CAMERA, BOARD, poses)


SMALL = Chessboard(9, 6, 0.012)


def _centre_only(rng):
    poses = []
    for i in range(10):
        poses.append(look(DISTORTED, SMALL, rng.uniform(0, 360), rng.uniform(20, 40),
                          (rng.uniform(0.45, 0.55), rng.uniform(0.45, 0.55)), 0.35, rng.uniform(-30, 30)))
    return _truth(DISTORTED, SMALL, poses)


def _far_small(rng):
    poses = []
    for i in range(6):
        poses.append(look(CAMERA, BOARD, rng.uniform(0, 360), rng.uniform(20, 40),
                          (rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.7)), rng.uniform(3.5, 4.5), rng.uniform(-30, 30)))
    return _truth(CAMERA, BOARD, poses)


def _normal(rng, n=8, camera=CAMERA):
    poses = []
    for i in range(n):
        poses.append(look(camera, BOARD, rng.uniform(0, 360), rng.uniform(20, 45),
                          (rng.uniform(0.4, 0.6), rng.uniform(0.4, 0.6)), rng.uniform(0.55, 0.75), rng.uniform(-30, 30)))
    return _truth(camera, BOARD, poses)


CASES = {
    "one_view": (Case("one_view", PINHOLE, 0.2, "refusal", ("fx", "fy", "cx", "cy")), _one_view),
    "two_views_skew": (Case("two_views_skew", {**PINHOLE, "skew": True}, 0.2, "refusal", ("skew", "cx", "cy", "fx", "fy")),
                       _two_views),
    "fronto_parallel": (Case("fronto_parallel", PINHOLE, 0.2, "refusal", ("fx", "fy")), _fronto),
    "one_axis": (Case("one_axis", PINHOLE, 0.2, "silent", ("fx", "fy")), _one_axis),
    "centre_only": (Case("centre_only", {**PINHOLE, "radial": 3, "tangential": True}, 0.1, "silent",
                         ("k1", "k2", "k3"), "edge"), _centre_only),
    "far_small": (Case("far_small", PINHOLE, 0.2, "silent", ("fx", "fy", "cx", "cy")), _far_small),
    "smooth_bias": (Case("smooth_bias", PINHOLE, 0.1, "silent", ("fx", "fy"), "bias"), _normal),
    "noise_growing": (Case("noise_growing", FULL, math.nan, "silent", ("fx", "fy", "cx", "cy"), "bias",
                                rendered=True), None),
}
#: The cases that render (not oracle corners): not runnable as oracle trials of a study.
RENDERED = tuple(n for n, (c, _) in CASES.items() if c.rendered)

#: The fronto_parallel case's second set: nearly parallel boards, tilted this much (degrees).
NEARLY_PARALLEL_TILT_DEG = (1.5, 3.0)
#: The smooth_bias case's sweep: (white noise sigma px, modelled bias px).
BIAS_SWEEP = ((0.1, 0.0), (0.5, 0.0), (1.0, 0.0), (0.1, 0.5), (0.1, 1.0), (0.1, 2.0))
#: The noise_growing case's renders: the default spec at 640 x 480 (fx = fy = 500 px, its distortion), 12 views,
#: 16 spp, the lens focused far away (100 m) so every board is out of focus, with these thin-lens aperture
#: radii (metres). The blur circle's radius is fx * A / z: at the boards' median depth (0.45 m) 0, 2.2, 4.4
#: and 6.7 px, against squares about 28 px wide. Measured (seeds 0-5, zhang, full model, sharpest ->
#: most blurred): the reported RMS goes from 0.05-0.08 px to 0.17-0.30 px (+0.10 to +0.23 px), the
#: projection error field from 0.7-1.25 px to 1.3-8.3 px (+0.5 to +7.1 px: 3.4 to 37 times the RMS's
#: growth, under 10 times only for seeds 0, 3 and 4), fx is off by +0.15 to +1.6 percent at the largest
#: aperture, and the detector loses 1-3 of the 12 views there.
BLUR_APERTURES_M = (0.0, 0.002, 0.004, 0.006)
BLUR_FOCUS_M = 100.0
BLUR_SIZE = (640, 480)
BLUR_VIEWS = 12
BLUR_SPP = 16


def case_names() -> list[str]:
    return list(CASES)


def get_case(name: str) -> Case:
    if name not in CASES:
        raise InputError(f"unknown degeneracy case {name!r}; the cases are {', '.join(CASES)}")
    return CASES[name][0]


#: Random streams kept across a rename: smooth_bias was the oracle noise_growing case (same poses, same outcomes).
_RNG_KEY = {"smooth_bias": "noise_growing"}


def case_rng(seed: int, name: str) -> np.random.Generator:
    """The generator of case ``name``'s poses for ``seed``."""
    return rng_for(seed, "degenerate", _RNG_KEY.get(name, name))


def case_truth(name: str, rng: np.random.Generator) -> GroundTruth:
    """The ground truth of case ``name`` (poses drawn from ``rng``)."""
    get_case(name)
    if CASES[name][1] is None:
        raise InputError(f"degeneracy case {name!r} renders its datasets: it has no oracle truth "
                         f"(zhangbench explain --degenerate {name})")
    return CASES[name][1](rng)


def blur_bias(truth: GroundTruth, bias_px: float) -> list[np.ndarray]:
    """Displacements that a defocused, tilted board's detector makes, modelled: every corner moved by
    ``bias_px`` towards its view's board centre in the image (the dark squares bleed into the light ones
    more where the board is foreshortened). Smooth across the board, so the model can absorb most of it.
    """
    out = []
    for v in truth.views:
        uv = np.asarray(v.image_points, float)
        d = uv.mean(axis=0) - uv
        r = np.linalg.norm(d, axis=1, keepdims=True)
        out.append(bias_px * d / np.maximum(r.max(), 1e-12))
    return out


def observations(truth: GroundTruth, sigma_px: float, rng: np.random.Generator, bias_px: float = 0.0):
    """Oracle corners with noise (and the modelled blur bias) -> Observations."""
    obs = oracle_observations(truth, sigma_px, rng)
    if bias_px:
        bias = blur_bias(truth, bias_px)
        obs = Observations(obs.image_size, obs.detector + f"+blur_bias({bias_px:g}px)",
                           [ViewObservation(v.name, v.object_points, v.image_points + b[np.asarray(t.visible)])
                            for v, b, t in zip(obs.views, bias, truth.views)])
    return obs


def _edge_rms(camera: Camera, truth_camera: Camera, cols: int = 32) -> float:
    f = projection_field(camera, truth_camera, cols)
    rows, c = f.grid_shape
    edge = np.zeros(f.grid_shape, bool)
    edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = True
    n = f.norm_px.reshape(f.grid_shape)[edge & f.valid.reshape(f.grid_shape)]
    return float(np.sqrt(np.mean(n * n))) if n.size else math.nan


def run_calibrators(obs, truth: GroundTruth, model: dict, methods=("zhang", "opencv", "mrcal")) -> dict:
    """Every calibrator on the observations: ``{method: {"status", "message"|"reason", metrics...}}``."""
    avail = available_methods()
    out = {}
    for m in methods:
        if avail.get(m) is not True:
            out[m] = {"status": "unavailable", "reason": str(avail.get(m, "not registered"))}
            continue
        try:
            res = calibrate_observations(m, obs, model)
        except InputError as exc:
            out[m] = {"status": "refused", "message": str(exc),
                      "reason": getattr(exc, "reason", type(exc).__name__)}
            continue
        except Exception as exc:  # noqa: BLE001 - a reference that crashes is reported, the gallery goes on
            out[m] = {"status": "refused", "message": f"{type(exc).__name__}: {exc}", "reason": "error"}
            continue
        s = score_calibration(res, truth, 32)
        out[m] = {"status": "ok", "fx": res.camera.fx, "fy": res.camera.fy, "cx": res.camera.cx, "cy": res.camera.cy,
                  "rms_px": float(res.rms), "rms_true_px": s["rms_true_px"], "proj_rms_px": s["proj_rms_px"],
                  "edge_rms_px": _edge_rms(res.camera, truth.camera), "fx_rel_pct": s["fx_rel_pct"],
                  "cx_err": s["cx_err"], "converged": bool(res.converged)}
    return out


def explain_case(name: str, seed: int = 0, methods=("zhang", "opencv", "mrcal")) -> dict:
    """Build, calibrate and explain one case.

    Returns
    -------
    dict
        ``case``, ``model``, ``views``, ``results`` (per method, see :func:`run_calibrators`),
        ``V`` and ``J`` (:mod:`benchmarks.lessons.observability`, on the noise-free corners and at
        the truth), ``unobservable`` (the names the weakest directions carry), and for
        ``noise_growing`` the ``sweep`` rows.
    """
    case = get_case(name)
    if case.rendered:
        return explain_blur(seed, methods)
    truth = case_truth(name, case_rng(seed, name))
    obs = observations(truth, case.sigma_px, rng_for(seed, "oracle"))
    out = {"case": name, "model": case.model, "views": len(truth.views), "sigma_px": case.sigma_px,
           "expect": case.expect, "results": run_calibrators(obs, truth, case.model, methods)}
    vis = [np.asarray(v.visible) for v in truth.views]
    obj = [np.asarray(v.object_points)[m] for v, m in zip(truth.views, vis)]
    img = [np.asarray(v.image_points)[m] for v, m in zip(truth.views, vis)]
    try:
        out["V"] = obsv.v_analysis(obj, img, truth.camera.image_size, case.model, K_true=truth.camera.K)
    except Exception as exc:  # noqa: BLE001 - e.g. a homography that does not exist: say so
        out["V"] = {"error": str(exc)}
    out["J"] = obsv.j_analysis(truth.camera, [v.rvec for v in truth.views], [v.tvec for v in truth.views], obj,
                               case.model)
    out["unobservable"] = out["J"]["unobservable"]
    out["edge_names"] = out["J"]["edge_weakest"].names()
    if name == "fronto_parallel":
        # nearly parallel (1.5-3 degrees): past the refusal threshold, the closed form returns, badly
        near = _fronto(rng_for(seed, "degenerate", name, "nearly"), NEARLY_PARALLEL_TILT_DEG)
        out["nearly"] = run_calibrators(observations(near, case.sigma_px, rng_for(seed, "oracle")), near, case.model,
                                        tuple(m for m in methods if m != "mrcal"))
    if name == "smooth_bias":
        rows = []
        for sigma, bias in BIAS_SWEEP:
            o = observations(truth, sigma, rng_for(seed, "oracle"), bias)
            r = run_calibrators(o, truth, case.model, ("zhang",))["zhang"]
            rows.append({"sigma_px": sigma, "bias_px": bias, **r})
        out["sweep"] = rows
        J = obsv.jacobian(truth.camera, [v.rvec for v in truth.views], [v.tvec for v in truth.views], obj,
                          case.model)[0]
        # how much of the modelled blur bias the parameters can absorb (its part in the span of J)
        b = np.concatenate([np.concatenate([d[:, 0], d[:, 1]]) for d in
                            [bb[m] for bb, m in zip(blur_bias(truth, 1.0), vis)]])
        # J's rows are per view: all u then all v (component-major), like b above
        coef, *_ = np.linalg.lstsq(J, b, rcond=None)
        out["bias_absorbed"] = float(1.0 - np.sum((b - J @ coef) ** 2) / np.sum(b * b))
        # the intrinsics that absorb it, in units of their columns' norms (largest first)
        n_g = len(out["J"]["intrinsic_names"])
        col = np.linalg.norm(J[:, :n_g], axis=0)

        out["bias_direction"] = _direction(coef[:n_g] * col, out["J"]["intrinsic_names"])
        out["bias_names"] = out["bias_direction"].names()
    return out


# ------------------------------------------------------------- rendered blur


def blur_spec(seed: int, aperture_m: float):
    """The spec of one noise_growing render: :data:`BLUR_SIZE`, :data:`BLUR_VIEWS` views, the lens at
    ``aperture_m`` focused at :data:`BLUR_FOCUS_M` (the default spec's camera, board, sensor noise)."""
    d = load_spec().with_overrides(views=BLUR_VIEWS, size=BLUR_SIZE, spp=BLUR_SPP, seed=seed).to_dict()
    d["name"] = "degenerate_noise_growing"
    d["render"]["aperture_radius_m"] = float(aperture_m)
    d["render"]["focus_distance_m"] = BLUR_FOCUS_M
    return parse_spec(d, where="noise_growing")


def absorbed_share(truth: GroundTruth, obs, model: dict) -> tuple[float, float, np.ndarray, list]:
    """How much of the detector's error (detected minus true corners) the parameters can absorb.

    Returns
    -------
    share : float
        ``|P_J e|^2 / |e|^2``, ``P_J`` the projector on the span of ``J`` (all intrinsics and poses, at the
        truth): the part of ``e`` a calibration takes into its parameters, never seen in its residuals.
    random_share : float
        The same for white noise, in expectation: ``n_params / n_residuals``.
    coef : (n_params,) ndarray
        The parameter change that absorbs it (intrinsics first, pixels for fx .. cy).
    names : list of str
    """
    det = detection_errors(obs, truth)
    tv = {v.name: v for v in truth.views}
    names = [v.name for v in obs.views]
    J, pnames, _ = obsv.jacobian(truth.camera, [tv[n].rvec for n in names], [tv[n].tvec for n in names],
                                 [np.asarray(v.object_points, float) for v in obs.views], model)
    # J's rows are per view: all u then all v (component-major)
    e = np.concatenate([np.concatenate([det[n][:, 0], det[n][:, 1]]) for n in names])
    coef, *_ = np.linalg.lstsq(J, e, rcond=None)
    share = float(1.0 - np.sum((e - J @ coef) ** 2) / np.sum(e * e))
    return share, J.shape[1] / len(e), coef, pnames


def explain_blur(seed: int = 0, methods=("zhang", "opencv", "mrcal"), progress: bool = False) -> dict:
    """The noise_growing case: render :data:`BLUR_APERTURES_M` (render cache), detect with ``sb``,
    calibrate, score against the truth; every calibrator on the most blurred set, zhang on each."""

    case = get_case("noise_growing")
    rows, out = [], {}
    for i, a in enumerate(tqdm(BLUR_APERTURES_M, desc="noise_growing: render, detect, calibrate", unit="set",
                               disable=not progress)):
        folder = dataset_for(blur_spec(seed, a))
        truth = read_ground_truth(folder)
        with warnings.catch_warnings():  # dropped views are counted in the row
            warnings.simplefilter("ignore")
            obs = detect_dataset(folder, "sb")
        last = i == len(BLUR_APERTURES_M) - 1
        res = run_calibrators(obs, truth, case.model, methods if last else ("zhang",))
        share, random_share, coef, _ = absorbed_share(truth, obs, case.model)

        det = detection_summary(detection_errors(obs, truth))
        depth = float(np.median([v.tvec[2] for v in truth.views]))
        rows.append({"aperture_m": a, "blur_px": truth.camera.fx * a / depth, "views": len(obs.views),
                     "views_rendered": len(truth.views), "det_rms_px": det["det_rms_px"], "absorbed": share,
                     "absorbed_random": random_share, **res["zhang"]})
        if i == 0:
            first = truth
        if last:
            out["results"] = res
            n_g = len(obsv.free_intrinsics(case.model))
            J = obsv.jacobian(truth.camera, [v.rvec for v in truth.views], [v.tvec for v in truth.views],
                              [np.asarray(v.object_points, float) for v in truth.views], case.model)[0]
            col = np.linalg.norm(J[:, :n_g], axis=0)
            out["bias_direction"] = obsv._direction(coef[:n_g] * col, obsv.free_intrinsics(case.model))
            out["bias_names"] = out["bias_direction"].names()
            out["det_absorbed"] = (share, random_share)
    truth = first
    obj = [np.asarray(v.object_points) for v in truth.views]
    img = [np.asarray(v.image_points) for v in truth.views]
    out.update({"case": "noise_growing", "model": case.model, "views": len(truth.views), "sigma_px": case.sigma_px,
                "expect": case.expect, "blur_sweep": rows})
    try:
        out["V"] = obsv.v_analysis(obj, img, truth.camera.image_size, case.model, K_true=truth.camera.K)
    except Exception as exc:  # noqa: BLE001
        out["V"] = {"error": str(exc)}
    out["J"] = obsv.j_analysis(truth.camera, [v.rvec for v in truth.views], [v.tvec for v in truth.views], obj,
                               case.model)
    out["unobservable"] = out["J"]["unobservable"]
    out["edge_names"] = out["J"]["edge_weakest"].names()
    first_row, last_row = rows[0], rows[-1]
    out["blur_summary"] = {"rms_ratio": last_row["rms_px"] / first_row["rms_px"],
                           "rms_delta_px": last_row["rms_px"] - first_row["rms_px"],
                           "proj_ratio": last_row["proj_rms_px"] / first_row["proj_rms_px"],
                           "proj_delta_px": last_row["proj_rms_px"] - first_row["proj_rms_px"]}
    return out


# ------------------------------------------------------------------------ text


def render(out: dict, lang: str = "en") -> str:
    """One case's explanation as text in ``lang``."""
    T = Messages(lang)
    g = lambda x: f"{x:.4g}" if isinstance(x, (int, float)) and math.isfinite(x) else str(x)  # noqa: E731
    lines = [T("deg_title", case=out["case"]), T("case_" + out["case"]),
             T("deg_setup", views=out["views"], model=", ".join(f"{k}={v}" for k, v in out["model"].items())),
             T("deg_results")]
    for m, r in out["results"].items():
        if r["status"] == "ok":
            lines.append(f"  {m}: " + T("deg_ok", fx=g(r["fx"]), fy=g(r["fy"]), cx=g(r["cx"]), cy=g(r["cy"]),
                                       rms=g(r["rms_px"]), rms_true=g(r["rms_true_px"]), proj=g(r["proj_rms_px"]),
                                       edge=g(r["edge_rms_px"])))
        elif r["status"] == "refused":
            lines.append(f"  {m}: " + T("deg_refused", message=r["message"]))
        else:
            lines.append(f"  {m}: " + T("deg_unavailable", reason=r["reason"]))
    if "nearly" in out:
        lines.append(T("deg_nearly", low=g(NEARLY_PARALLEL_TILT_DEG[0]), high=g(NEARLY_PARALLEL_TILT_DEG[1])))
        for m, r in out["nearly"].items():
            if r["status"] == "ok":
                lines.append(f"  {m}: " + T("deg_ok", fx=g(r["fx"]), fy=g(r["fy"]), cx=g(r["cx"]), cy=g(r["cy"]),
                                           rms=g(r["rms_px"]), rms_true=g(r["rms_true_px"]),
                                           proj=g(r["proj_rms_px"]), edge=g(r["edge_rms_px"])))
            else:
                lines.append(f"  {m}: " + T("deg_refused", message=r.get("message", r.get("reason"))))
    for row in out.get("blur_sweep", []):
        lines.append("  " + T("deg_blur_row", aperture=g(row["aperture_m"] * 1000.0), blur=f"{row['blur_px']:.1f}",
                              views=row["views"], rendered=row["views_rendered"], det=g(row["det_rms_px"]),
                              absorbed=f"{row['absorbed']:.2f}", random=f"{row['absorbed_random']:.2f}",
                              rms=g(row.get("rms_px", math.nan)), proj=g(row.get("proj_rms_px", math.nan)),
                              fx_err=g(row.get("fx_rel_pct", math.nan))))
    if "blur_summary" in out:
        b = out["blur_summary"]
        lines.append(T("deg_blur_summary", rms_ratio=f"{b['rms_ratio']:.1f}", rms_delta=f"{b['rms_delta_px']:.2f}",
                       proj_ratio=f"{b['proj_ratio']:.1f}", proj_delta=f"{b['proj_delta_px']:.2f}"))
    for row in out.get("sweep", []):
        lines.append("  " + T("deg_sweep_row", sigma=g(row["sigma_px"]), bias=g(row["bias_px"]),
                              rms=g(row.get("rms_px", math.nan)), proj=g(row.get("proj_rms_px", math.nan)),
                              fx_err=g(row.get("fx_rel_pct", math.nan) * CAMERA.fx / 100.0)))
    lines.append(T("deg_why"))
    V = out["V"]
    if "error" not in V:
        lines.append("  " + T("deg_V", rows=V["rows"], cols=V["cols"], rank=V["rank"], needed=V["needed"],
                              sv=", ".join(g(s) for s in V["singular_values"][-3:])))
        lines.append("  " + T("deg_V_dir", direction=V["weakest"].text(), sv=g(V.get("weakest_singular_value", math.nan))))
    J = out["J"]
    lines.append("  " + T("deg_J", cols=J["cols"], rank=J["rank"], sv=", ".join(g(s) for s in J["singular_values"][-3:])))
    lines.append("  " + T("deg_J_dir", direction=J["schur_weakest"].text(), share=g(J["intrinsic_share"])))
    if J.get("schur_second") is not None:
        lines.append("  " + T("deg_J_second", direction=J["schur_second"].text()))
    lines.append("  " + T("deg_J_null", dim=J["schur_null_dim"]))
    lines.append("  " + T("deg_J_edge", direction=J["edge_weakest"].text()))
    if "det_absorbed" in out:
        lines.append("  " + T("deg_blur_absorbed", share=f"{out['det_absorbed'][0]:.2f}",
                              random=f"{out['det_absorbed'][1]:.2f}"))
        lines.append("  " + T("deg_bias_dir", direction=out["bias_direction"].text()))
    if "bias_absorbed" in out:
        lines.append("  " + T("deg_bias", share=g(out["bias_absorbed"])))
        lines.append("  " + T("deg_bias_dir", direction=out["bias_direction"].text()))
    lines.append(T("deg_verdict", names=", ".join(out["unobservable"])))
    lines.append(T("deg_verdict_edge", names=", ".join(out["edge_names"])))
    return "\n".join(lines)


def to_json(out: dict) -> dict:
    def clean(x):
        if isinstance(x, np.generic):
            x = x.item()
        if hasattr(x, "components"):
            return [[n, c] for n, c in x.components]
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return x

    return {"format": "zhangbench.degenerate/1", **clean(out)}


def run_cli(case: str, lang: str = "en", as_json: bool = False, output=None) -> int:
    """``zhangbench explain --degenerate [CASE]``."""
    T = Messages(lang)
    if not case:
        print(T("deg_list"))
        for name in CASES:
            print(f"  {name:16s} {T('case_' + name)}")
        return 0
    out = explain_blur(progress=True) if get_case(case).rendered else explain_case(case)
    if as_json:
        json.dump(to_json(out), sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(render(out, lang))
    return 0
