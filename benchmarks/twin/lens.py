"""The twin's richer-lens hypothesis: how much the real RMS drops under a richer lens model.

The real observations are calibrated again with zhang's ``rational`` lens
(k1..k6, p1, p2) and with mrcal's ``LENSMODEL_SPLINED_STEREOGRAPHIC``
(:func:`calib.calibrators.mrcal.client.splined_projection`, which reports
mrcal's RMS). The twin's observations (a perfect lens of the usual model) are
calibrated the same way: their drop is what the extra parameters gain by
fitting noise alone, the baseline the real drop is read against.
"""

from __future__ import annotations

import math

from calib.calibrators.registry import calibrate_observations
from calib.errors import MrcalUnavailable
from scenes.errors import InputError

#: The splined model's knots span this many times the camera's horizontal field of view (margin for the corners).
FOV_MARGIN = 1.3


def _drop(rms: float, real_rms: float) -> dict:
    return {"rms_px": float(rms), "real_rms_drop_fraction": 1.0 - float(rms) / float(real_rms)}


def _with_twin(fit, real, twin, *args) -> dict:
    """``fit`` on the real observations, and its drop on the twin's beside it (``twin_rms_drop_fraction``)."""
    out = fit(real, *args)
    if "rms_px" in out:
        t = fit(twin, *args)
        out["twin_rms_drop_fraction"] = t["real_rms_drop_fraction"] if "rms_px" in t else None
    return out


def zhang_rational(real, model: dict) -> dict:
    """Zhang's calibration with the rational lens (all of its coefficients), or why it failed."""
    flags = {k: model[k] for k in ("skew", "fix_aspect", "fix_principal_point") if k in model}
    try:
        res = calibrate_observations("zhang", real.observations, {**flags, "lens": "rational"})
    except InputError as exc:  # CalibrationError among them: too few views for 8 coefficients, etc.
        return {"error": str(exc)}
    return _drop(res.rms, real.result.rms)


def mrcal_splined(real) -> dict:
    """mrcal's splined stereographic model on the real observations, or why it was skipped."""
    from calib.calibrators.mrcal.client import is_available, splined_projection  # noqa: PLC0415 (system mrcal, a server)

    ok, reason = is_available()
    if not ok:
        return {"skipped": f"mrcal is unavailable: {reason}"}
    cam = real.result.camera
    fov_deg = min(FOV_MARGIN * math.degrees(2 * math.atan(0.5 * cam.image_size[0] / cam.fx)), 170.0)
    try:
        out = splined_projection(real.observations, [[0.0, 0.0, 1.0]], fov_x_deg=fov_deg)
    except MrcalUnavailable as exc:
        return {"skipped": str(exc)}
    except InputError as exc:  # MrcalFailed, MrcalInputError
        return {"error": str(exc)}
    return {"lensmodel": out["lensmodel"], **_drop(out["rms_px"], real.result.rms)}


def richer_lens_hypothesis(real, twin, model: dict) -> dict:
    """The ``richer lens model`` entry of the twin's hypotheses (``real``, ``twin``: calibrated observations)."""
    fits = {"zhang_rational": _with_twin(zhang_rational, real, twin, model),
            "mrcal_splined": _with_twin(mrcal_splined, real, twin)}
    tested = any("rms_px" in f for f in fits.values())
    h = {"name": "richer lens model", "tested": tested,
         "what": "the real observations calibrated with richer lens models: the real RMS and how much it drops", **fits}
    if not tested:
        h["why"] = "; ".join(f"{k}: {f.get('skipped') or f.get('error')}" for k, f in fits.items())
    return h


def describe(h: dict) -> str:
    """One line of words for the report and the verdict."""
    parts = []
    for key, label in (("zhang_rational", "zhang --lens rational"), ("mrcal_splined", "mrcal's splined model")):
        f = h.get(key, {})
        if "rms_px" in f:
            tw = f.get("twin_rms_drop_fraction")
            parts.append(f"{label} {f['rms_px']:.3f} px ({100 * f['real_rms_drop_fraction']:.0f} % lower"
                         + (f"; {100 * tw:.0f} % on the twin's perfect lens)" if tw is not None else ")"))
        else:
            parts.append(f"{label} not run ({f.get('skipped') or f.get('error')})")
    return "a richer lens model on the real images: " + ", ".join(parts)


def lens_explains(h: dict, margin: float = 0.1) -> bool:
    """Whether a richer model lowers the real RMS by ``margin`` more than it lowers the twin's (noise fitting alone)."""
    return bool(h.get("tested")) and any(
        "rms_px" in f and f["real_rms_drop_fraction"] - (f.get("twin_rms_drop_fraction") or 0.0) >= margin
        for f in (h.get("zhang_rational", {}), h.get("mrcal_splined", {})))
