"""The twin pipeline: calibrate the real images, measure them, render the twins, detect, calibrate, compare.

The real images are detected with :func:`calib.detection.folders.detect_folder`
and calibrated with :func:`calib.calibrators.registry.calibrate_observations`, as
``zhangbench calibrate IMAGES/ --board`` does; the twins' images are detected and
calibrated by the same two calls.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import os
from pathlib import Path
import shutil
import sys
import tempfile
from types import SimpleNamespace

import numpy as np

from benchmarks.score import detection_errors, predicted_projection_std, projection_field
from benchmarks.twin import measure as M
from benchmarks.twin.build import budget_specs, sensor_noise, twin_spec_dict
from benchmarks.twin.jpeg import jpeg_quality
from benchmarks.twin.lens import describe as describe_lens, lens_explains, richer_lens_hypothesis
from benchmarks.twin import motion as MO
from calib.calibrators.registry import calibrate_observations
from calib.detection.detect import IMAGE_SUFFIXES, _to_gray, read_image
from calib.detection.folders import detect_folder
from calib.observations import Observations, ViewObservation, write_observations
from calib.result import write_calibration
from renderer.dataset import render_dataset
from renderer.writers import StagedFolder, check_output_folder, not_our_dataset
from scenes.errors import InputError
from scenes.io import read_json, write_json
from scenes.spec import parse_spec
from scenes.truth import read_ground_truth

FORMAT = "zhangbench.twin/1"
#: What a twin folder holds beside its dataset (spec.toml, ground_truth.json, images/).
TWIN_FILES = ("twin_report.json", "observations.json", "calibration.json", "real_observations.json",
              "real_calibration.json", "budget")
BUDGET_FILES = ("observations.json", "calibration.json")
TWIN_KIND = "a twin folder of ours"
#: Fewest views with a board the twin calibrates from (fewer give no usable closed form; calibrate's own floor).
MIN_VIEWS = 3
PARAMS = ("fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3")


def not_our_twin(folder: Path) -> str:
    """Why ``folder`` is not provably a complete twin folder of ours; ``""`` when it is."""
    why = not_our_dataset(folder, also=TWIN_FILES)
    if why:
        return why
    try:
        report = read_json(folder / "twin_report.json", "twin report")
    except InputError as exc:
        return str(exc)
    if not isinstance(report, dict) or report.get("format") != FORMAT:
        return f"its twin_report.json is not {FORMAT}"
    budget = folder / "budget"
    if budget.exists():
        if budget.is_symlink() or not budget.is_dir():
            return "its budget is not a folder"
        for sub in sorted(os.listdir(budget)):
            why = not_our_dataset(budget / sub, also=BUDGET_FILES)
            if why:
                return f"budget/{sub}: {why}"
    return ""


def check_twin_output(target: Path) -> None:
    """Refuse ``-o`` unless it is new, empty or a complete twin folder of ours (render --out's rule, for twins)."""
    check_output_folder(target, not_ours=not_our_twin, kind=TWIN_KIND)


def image_paths(folder: Path) -> dict[str, Path]:
    """The images of ``folder`` by view name (the reader's suffixes, as :func:`detect_image_folder`)."""
    return {p.stem: p for p in sorted(folder.iterdir()) if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES}


@dataclass
class Calibrated:
    """Observations of a folder of images and their calibration."""

    observations: Observations
    result: object


def detect_and_calibrate(folder: Path, board, detector: str, model: dict, method: str = "zhang") -> Calibrated:
    """Detect the board in ``folder``'s images and calibrate: the path of ``zhangbench calibrate IMAGES/ --board``."""
    cols, rows, square = board
    obs = detect_folder(Path(folder), f"{cols}x{rows}:{square!r}", detector, progress=False)
    if len(obs.views) < MIN_VIEWS:
        found = ", ".join(v.name for v in obs.views)
        raise InputError(f"{folder}: the {cols}x{rows} board is found in only {len(obs.views)} image(s) ({found}); "
                         f"the twin needs at least {MIN_VIEWS}")
    return Calibrated(obs, calibrate_observations(method, obs, model))


def measure_views(paths: dict[str, Path], result, board, jpeg: bool = True) -> dict:
    """Per-view image statistics (:mod:`benchmarks.twin.measure`) and their medians.

    With ``jpeg`` (and JPEG files) the noise is scaled to what the sensor had
    before the compression (:func:`benchmarks.twin.measure.jpeg_noise_gain`).
    """
    cols, rows, square = board
    cam = result.camera
    per_view, sig_all, rho_all, light_y, light_rho = {}, [], [], [], []
    for name, rvec, tvec in zip(result.view_names, result.rvecs, result.tvecs):
        gray8, _ = _to_gray(read_image(paths[name]), str(paths[name]))
        code = gray8.astype(np.float64)
        sq = M.square_samples(code, cam, rvec, tvec, cols, rows, square)
        if not (sq.dark.any() and (~sq.dark).any()):
            continue
        a, b = M.fit_noise(sq.mean_y, sq.var_y)
        sig, rho = M.edge_sigmas(code, cam, rvec, tvec, cols, rows, square)
        c0, c1 = M.fit_psf(sig, rho)
        sig_all.append(sig)
        rho_all.append(rho)
        light_y.append(sq.mean_y[~sq.dark])
        light_rho.append(M.rho_of(sq.centre_px[~sq.dark], cam))
        per_view[name] = {"black_code": float(np.median(sq.level_code[sq.dark])),
                          "white_code": float(np.median(sq.level_code[~sq.dark])),
                          "dark_ratio": float(np.median(sq.mean_y[sq.dark]) / np.median(sq.mean_y[~sq.dark])),
                          "noise_a": a, "noise_b": b,
                          "noise_std_white_code": _std_code(a, b, float(np.median(sq.mean_y[~sq.dark]))),
                          "psf_centre_px": c0, "psf_corner_px": c1, "edges": int(len(sig)),
                          "square_interior_px": float(np.sqrt(np.median(sq.n_px)))}
    if len(per_view) < MIN_VIEWS:
        raise InputError(f"the board's squares could be measured in only {len(per_view)} view(s); the twin needs {MIN_VIEWS}")
    psf = M.fit_psf(np.concatenate(sig_all), np.concatenate(rho_all))
    a2, a4, scale = M.fit_falloff(light_y, light_rho)
    med = {k: float(np.median([v[k] for v in per_view.values()])) for k in next(iter(per_view.values()))}
    qualities = [jpeg_quality(paths[n].read_bytes()) for n in per_view]
    q = [x[0] for x in qualities if x is not None]
    jq = int(np.median(q)) if q else None
    med.update(psf_centre_px=psf[0], psf_corner_px=psf[1], vignetting=[a2, a4, 0.0],
               white_y=float(np.median(scale)) if len(scale) else float(M.srgb_decode(med["white_code"])),
               jpeg_quality=jq, jpeg_mismatch=float(np.median([x[1] for x in qualities if x is not None])) if q else None)
    if jq and jpeg:
        gain = M.jpeg_noise_gain((med["white_y"] * med["dark_ratio"], med["white_y"]), med["noise_a"], med["noise_b"], jq,
                                 patch_px=int(round(med["square_interior_px"])))
        med["jpeg_noise_gain"] = gain
        med["noise_a"] *= gain
        med["noise_b"] *= gain
    return {"per_view": per_view, "median": med}


def _std_code(a: float, b: float, y: float) -> float:
    """The noise std in codes at linear ``y`` of ``var(y) = a + b y``."""
    return float(255.0 * M.srgb_slope(np.array([y]))[0] * math.sqrt(max(a + b * y, 0.0)))


def _params(result) -> dict:
    """Every intrinsic of the result's camera by its lens's names (scenes.lenses; PARAMS for brown_conrady): value, std."""
    cam = result.camera
    return {k: {"value": float(v), "std": result.stddev.get(k)} for k, v in zip(cam.param_names, cam.to_vector())}


def _renamed(obs: Observations, names: dict[str, str]) -> Observations:
    """``obs`` with its views renamed (real view name -> twin view name), the others dropped."""
    views = [ViewObservation(names[v.name], v.object_points, v.image_points) for v in obs.views if v.name in names]
    return Observations(obs.image_size, obs.detector, views)


def _rms(errors: dict) -> float:
    e = [np.asarray(x).reshape(-1, 2) for x in errors.values() if len(x)]
    return float(np.sqrt(np.mean(np.concatenate(e) ** 2) * 2)) if e else math.nan


def _median_norm(errors: dict) -> float:
    e = [np.linalg.norm(np.asarray(x).reshape(-1, 2), axis=1) for x in errors.values() if len(x)]
    return float(np.median(np.concatenate(e))) if e else math.nan


def twin_one(spec, folder: Path, board, detector: str, model: dict) -> tuple[Calibrated | None, str]:
    """Render ``spec`` into ``folder`` and detect + calibrate it as the real images were; ``(None, why)`` on failure."""
    render_dataset(spec, folder, progress=False, exr=False)
    try:
        cal = detect_and_calibrate(folder / "images", board, detector, model)
    except InputError as exc:
        return None, str(exc)
    write_observations(folder / "observations.json", cal.observations)
    write_calibration(folder / "calibration.json", cal.result)
    return cal, ""


def board_warp_hypothesis(real: Calibrated, model: dict, full: dict, folder: Path, board, detector: str) -> dict:
    """Fit the board's bow on the real images (``calibrate --board-warp``) and render a twin of that bowed board.

    The twin of the bowed board is calibrated as the real images were (as flat):
    its RMS is what the fitted bow alone leaves on a calibration that ignores it.
    """
    try:
        warped = calibrate_observations("zhang", real.observations, {**model, "board_warp": True})
    except InputError as exc:  # a calibrator (or a checkout) without the board-warp flag
        return {"name": "board warp", "tested": False, "why": f"the board's bow cannot be fitted here ({exc})"}
    bw = getattr(warped, "board_warp", None) or {}
    if "board_warp_m" not in bw:
        return {"name": "board warp", "tested": False, "why": "the calibrator returned no board_warp_m"}
    wx, wy = (float(x) for x in bw["board_warp_m"])
    spec = {**full, "target": {**full["target"], "warp": {"model": "mrcal", "x_m": wx, "y_m": wy}}}
    cal, why = twin_one(parse_spec(spec, where="twin (board warp)"), folder, board, detector, model)
    return {"name": "board warp", "tested": True, "fitted_warp_m": [wx, wy],
            "real_rms_with_warp_px": float(warped.rms),
            "real_rms_drop_fraction": 1.0 - float(warped.rms) / float(real.result.rms),
            "twin_rms_px": float(cal.result.rms) if cal else None, **({"error": why} if why else {})}


def motion_hypothesis(real: Calibrated, twin: Calibrated, model: dict, full: dict, folder: Path, board, detector: str) -> dict:
    """Fit a rolling shutter with a per-view motion on the real images and render a twin of that motion
    (:mod:`benchmarks.twin.motion`).

    The same fit on the twin's observations (no motion in them) is the baseline of
    what noise and the detector let 6 parameters per view remove. The twin of the
    fitted motion is calibrated as the real images were (as still): its RMS is what
    that motion alone leaves on a calibration that ignores it.
    """
    try:
        still, fit, real_drop = MO.fit_both(real.observations, real.result)
        _, _, twin_drop = MO.fit_both(twin.observations, twin.result)
    except InputError as exc:  # a model the fit cannot take (a camera it cannot make, ...)
        return {"name": MO.NAME, "tested": False, "why": f"the motion fit failed ({exc})"}
    per_view = MO.per_view_report(still, fit, real.observations, real.result)
    h = {"name": MO.NAME, "tested": True,
         "what": "a rolling shutter with each view's board moving at its own constant velocity during the readout, fitted "
                 "jointly with the intrinsics and poses on the real observations; only velocity x readout is identifiable, "
                 "so the velocities are stated for readout_s (one 30 fps frame: the slowest motion that explains the fit)",
         "readout_s": MO.REPORT_READOUT_S, "per_view": per_view,
         "median_motion_effect_px": float(np.median([v["motion_effect_px"] for v in per_view])),
         "common_motion": MO.common_motion(per_view),
         "real_rms_static_refit_px": real_drop["rms_static_px"], "real_rms_with_motion_px": real_drop["rms_with_motion_px"],
         "real_rms_drop_fraction": real_drop["rms_drop_fraction"],
         "real_rms2_drop_fraction": real_drop["rms2_drop_fraction"],
         "noise_rms2_drop_fraction": real_drop["noise_rms2_drop_fraction"],
         "twin_rms2_drop_fraction": twin_drop["rms2_drop_fraction"], **MO.judge(real_drop, twin_drop)}
    try:
        cal, why = twin_one(parse_spec(MO.motion_spec_dict(full, fit), where="twin (motion)"), folder, board, detector, model)
    except InputError as exc:  # a fitted motion the renderer or the truth cannot follow (MotionError, ...)
        cal, why = None, str(exc)
    h["twin_rms_px"] = float(cal.result.rms) if cal else None
    return {**h, **({"error": why} if why else {})}


def hypotheses(real, twin, truth, names, warp: dict, lens: dict | None = None, motion: dict | None = None) -> list[dict]:
    """The explanations tested (and those not yet testable here, said so)."""
    det = detection_errors(twin.observations, truth)
    out = [{"name": "detector", "tested": True,
            "what": "the twin's own corner detection error against its truth (the detector's share of the RMS)",
            "twin_detection_rms_px": _rms(det), "twin_detection_median_px": _median_norm(det)},
           warp,
           lens or {"name": "richer lens model", "tested": False, "why": "not run"},
           motion or {"name": MO.NAME, "tested": False, "why": "not run"}]
    return out


#: What the verdict says to look at for each hypothesis not ruled out.
SUSPECTS = {"board warp": "the board's flatness", "richer lens model": "the lens model (a richer or splined model)",
            MO.NAME: "motion during exposure (a rolling shutter with a hand-held board)"}


def _suspects(warp: dict, lens: dict | None, motion: dict | None) -> str:
    """The hypotheses not ruled out, in words: those that explain first, then the untested ones."""
    bow_explains = bool(warp.get("tested")) and warp["real_rms_drop_fraction"] >= 0.1
    explains = {"board warp": bow_explains, "richer lens model": bool(lens) and lens_explains(lens),
                MO.NAME: bool(motion) and MO.motion_explains(motion)}
    tested = {"board warp": bool(warp.get("tested")), "richer lens model": bool(lens and lens.get("tested")),
              MO.NAME: bool(motion and motion.get("tested"))}
    order = [k for k in SUSPECTS if explains[k]] + [k for k in SUSPECTS if not tested[k]]
    if not order:
        return "what none of the tested hypotheses covers (the board's bow, a richer lens, motion were ruled out)"
    words = dict(SUSPECTS)
    if explains[MO.NAME] and motion.get("common_motion"):
        words[MO.NAME] += " or a camera-wide effect it stands in for (the views share part of the fitted motion)"
    return ", ".join(words[k] for k in order)


def verdict(real_rms: float, budget: list[dict], unexplained: float, det: dict, warp: dict, lens: dict | None = None,
            motion: dict | None = None) -> str:
    """A plain-words reading of the budget and of each hypothesis (explained or ruled out)."""
    twin_rms = budget[-1]["rms_px"]
    parts = [f"the twin (the measured noise, blur, light falloff and JPEG on a perfect board and lens) gives "
             f"{twin_rms:.3f} px of the real {real_rms:.3f} px"]
    steps = [(b["source"], b["rms_px"]) for b in budget]
    biggest = max(range(1, len(steps)), key=lambda k: steps[k][1] ** 2 - steps[k - 1][1] ** 2)
    parts.append(f"the detector alone leaves {steps[0][1]:.3f} px (twin detection error {det['twin_detection_rms_px']:.3f} px "
                 f"RMS), and the largest step is '{steps[biggest][0].lstrip('+ ')}'")
    if warp.get("tested"):
        bow_mm = 1e3 * max(abs(x) for x in warp["fitted_warp_m"])
        parts.append(f"a board bow of {bow_mm:.2f} mm fitted on the real images lowers their RMS by "
                     f"{100 * warp['real_rms_drop_fraction']:.0f} %" + (" (it explains little)" if warp["real_rms_drop_fraction"] < 0.1 else ""))
    if lens and lens.get("tested"):
        parts.append(describe_lens(lens))
    if motion and motion.get("tested"):
        parts.append(MO.describe(motion))
    suspects = _suspects(warp, lens, motion)
    if unexplained > 0.5 * real_rms:
        parts.append(f"{unexplained:.3f} px remain unexplained: most of the real RMS is not image quality; look at {suspects}")
    elif unexplained > 0:
        parts.append(f"{unexplained:.3f} px remain unexplained: look at {suspects}")
    else:
        parts.append("nothing remains unexplained: the image quality accounts for the whole RMS")
    return "; ".join(parts) + "."


#: Views of the noise probe (:func:`match_jpeg_noise`), and how close its noise must come to the photographs'.
PROBE_VIEWS = 4
PROBE_TOLERANCE = 0.08


def _truth_as_result(truth):
    """The ground truth's camera and poses in the shape :func:`measure_views` reads."""
    return SimpleNamespace(camera=truth.camera, view_names=[v.name for v in truth.views],
                           rvecs=[v.rvec for v in truth.views], tvecs=[v.tvec for v in truth.views])


def match_jpeg_noise(full: dict, measured: dict, folder: Path, board, iterations: int = 3) -> dict:
    """Scale the twin's sensor noise until its JPEG images show the photographs' noise; returns the spec dict.

    The noise measured in JPEG photographs is what survived the compression;
    :func:`benchmarks.twin.measure.jpeg_noise_gain` predicts the loss from flat
    patches, but the twin's own images are the test: a probe of the first
    :data:`PROBE_VIEWS` views is rendered, measured as the photographs were (at
    its true poses), and the noise variance scaled by the ratio of the two
    medians until they agree within :data:`PROBE_TOLERANCE` (or ``iterations``
    probes). Without JPEG the spec is returned unchanged.
    """
    if "jpeg_quality" not in full["sensor"]:
        return full
    want = float(np.median([v["noise_std_white_code"] for v in measured["per_view"].values()]))
    for _ in range(iterations):
        probe = {**full, "poses": {"list": full["poses"]["list"][:PROBE_VIEWS]}}
        render_dataset(parse_spec(probe, where="twin (noise probe)"), folder, progress=False, exr=False)
        try:
            got_views = measure_views(image_paths(folder / "images"), _truth_as_result(read_ground_truth(folder / "ground_truth.json")),
                                      board, jpeg=False)["per_view"]
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        got = float(np.median([v["noise_std_white_code"] for v in got_views.values()]))
        if not got > 0 or abs(got / want - 1.0) <= PROBE_TOLERANCE:
            break
        gain = (want / got) ** 2
        measured["median"]["noise_a"] *= gain
        measured["median"]["noise_b"] *= gain
        measured["median"]["jpeg_noise_gain"] = measured["median"].get("jpeg_noise_gain", 1.0) * gain
        full_well, read = sensor_noise(measured["median"]["noise_a"], measured["median"]["noise_b"])
        full = {**full, "sensor": {**full["sensor"], "full_well_e": full_well, "read_noise_e": read}}
    return full


def run_twin(images: Path, board, model: dict, detector: str, out: Path, spp: int = 16, progress: bool = True) -> dict:
    """The whole twin: returns the report (also written to ``out/twin_report.json``)."""
    from tqdm import tqdm  # noqa: PLC0415 (measured cost: ~0.3 s to import; only for the bar)

    images = Path(images)
    check_twin_output(out)
    stages = ["calibrate the real images", "measure them"]
    bar = tqdm(total=10, desc="twin", unit="stage", file=sys.stderr, disable=not progress, dynamic_ncols=True)
    bar.set_postfix_str(stages[0])
    real = detect_and_calibrate(images, board, detector, model)
    dropped = list(getattr(real.observations, "dropped", []))
    bar.update(1)
    bar.set_postfix_str(stages[1])
    paths = image_paths(images)
    measured = measure_views(paths, real.result, board)
    bar.update(1)
    names = {n: f"view_{k:03d}" for k, n in enumerate(real.result.view_names)}
    full = twin_spec_dict(real.result.camera, list(zip(real.result.rvecs, real.result.tvecs)), board,
                          measured["median"], spp)
    budget = []
    with StagedFolder(out, not_ours=not_our_twin, kind=TWIN_KIND) as stage:
        bar.set_postfix_str("match the JPEG noise")
        with tempfile.TemporaryDirectory(prefix="zhangbench-twin-probe.") as probe:  # never beside the user's files
            full = match_jpeg_noise(full, measured, Path(probe) / "probe", board)
        specs = budget_specs(full)
        order = [len(specs) - 1] + list(range(len(specs) - 1))  # the full twin first, into the (empty) stage itself
        results = {}
        for k in order:
            source, spec = specs[k]
            bar.set_postfix_str(f"twin: {source}")
            folder = stage.path if k == len(specs) - 1 else stage.path / "budget" / f"{k}_{_slug(source)}"
            results[k] = twin_one(spec, folder, board, detector, model)
            bar.update(1)
        for k, (source, _) in enumerate(specs):
            cal, why = results[k]
            budget.append({"source": source, "rms_px": float(cal.result.rms) if cal else None, **({"error": why} if why else {})})
        twin, why = results[len(specs) - 1]
        if twin is None:
            raise InputError(f"the twin's own images could not be calibrated ({why})")
        bar.set_postfix_str("board warp")
        warp = board_warp_hypothesis(real, model, full, stage.path / "budget" / "5_board_warp", board, detector)
        bar.set_postfix_str("richer lens model")
        lens = richer_lens_hypothesis(real, twin, model)
        bar.update(1)
        bar.set_postfix_str("rolling shutter and motion")
        motion = motion_hypothesis(real, twin, model, full, stage.path / "budget" / "6_motion", board, detector)
        bar.update(1)
        truth = read_ground_truth(stage.path / "ground_truth.json")
        write_observations(stage.path / "real_observations.json", real.observations)
        write_calibration(stage.path / "real_calibration.json", real.result)
        report = make_report(real, twin, truth, names, measured, budget, dropped, warp, lens, motion)
        write_json(stage.path / "twin_report.json", report)
        bar.update(1)
    bar.close()
    return report


def _slug(source: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in source).strip("_").lower()[:40].rstrip("_")


def make_report(real, twin, truth, names, measured, budget, dropped, warp: dict, lens: dict | None = None,
                motion: dict | None = None) -> dict:
    """The ``zhangbench.twin/1`` report (DESIGN.md)."""
    real_rms, twin_rms = float(real.result.rms), float(twin.result.rms)
    unexplained = math.sqrt(max(real_rms**2 - twin_rms**2, 0.0))
    field = projection_field(twin.result.camera, truth.camera)
    hyp = hypotheses(real, twin, truth, names, warp, lens, motion)
    corners = detection_errors(_renamed(real.observations, names), truth)
    twin_view_rms = dict(zip(twin.result.view_names, twin.result.per_view_rms))
    ok = [b for b in budget if b["rms_px"] is not None]
    return {
        "format": FORMAT,
        "real_rms_px": real_rms, "twin_rms_px": twin_rms,
        "per_view": [{"view": n, "twin_view": names[n], "real_rms_px": float(r),
                      "twin_rms_px": float(twin_view_rms[names[n]]) if names[n] in twin_view_rms else None}
                     for n, r in zip(real.result.view_names, real.result.per_view_rms)],
        "dropped_views": [{"name": n, "reason": r} for n, r in dropped],
        "parameters": {"real": _params(real.result), "twin": _params(twin.result)},
        "measured": measured,
        "budget": budget,
        "unexplained_rms_px": unexplained,
        "hypotheses": hyp,
        "verdict": verdict(real_rms, ok, unexplained, hyp[0], warp, lens, motion) if len(ok) == len(budget) else
        "the budget is incomplete: " + "; ".join(b.get("error", "") for b in budget if b["rms_px"] is None),
        "twin_projection_error_px": {"rms": field.rms_px, "max": field.max_px,
                                     "reported_std_twin_px": predicted_projection_std(twin.result),
                                     "reported_std_real_px": predicted_projection_std(real.result)},
        "twin_truth_vs_real_corners_px": {"median": _median_norm(corners), "rms": _rms(corners)},
    }
