"""The twin's spec: the calibrated camera and poses, the board, and the measured image statistics.

Mapping of the measurements onto the spec's sensor model (:mod:`renderer.noise`):
the board is emissive with radiance 1 and the exposure is 1, so a square of
reflectance ``R`` records linear ``y = R`` (times the vignetting): ``target.light``
is the fitted light level at the centre (:func:`benchmarks.twin.measure.fit_falloff`)
and ``target.dark`` the same times the measured dark/light ratio. The noise
``var(y) = a + b y`` of the spec is ``(y F + r^2) / F^2``: ``full_well_e = 1 / b``,
``read_noise_e = sqrt(a) F``. The budget's twins take the sources away again.
"""

from __future__ import annotations

import math

import numpy as np

from scenes.spec import DatasetSpec, parse_spec

#: The budget: each twin adds one source to the one before; the last is the full twin.
BUDGET_SOURCES = ("detector floor (no noise, no blur)", "+ noise", "+ blur", "+ lighting", "+ JPEG")
#: Floor and ceiling of the full well the noise fit may give (electrons): a noise-free image gives b = 0.
FULL_WELL_RANGE_E = (50.0, 1e7)


def sensor_noise(a: float, b: float) -> tuple[float, float]:
    """``(full_well_e, read_noise_e)`` of ``var(y) = a + b y`` (linear units)."""
    full = float(np.clip(1.0 / b if b > 0 else FULL_WELL_RANGE_E[1], *FULL_WELL_RANGE_E))
    return full, math.sqrt(max(a, 0.0)) * full


def twin_spec_dict(camera, poses, board: tuple[int, int, float], stats: dict, spp: int, seed: int = 1) -> dict:
    """The full twin's spec as a dict (see the module's mapping).

    Parameters
    ----------
    camera : scenes.camera.Camera
        The calibrated camera.
    poses : list of ((3,), (3,))
        Calibrated ``(rvec, tvec)`` per view, board to camera.
    board : (cols, rows, square_m)
    stats : dict
        ``white_y``, ``dark_ratio``, ``noise_a``, ``noise_b``, ``psf_centre_px``,
        ``psf_corner_px``, ``vignetting`` (3,), ``jpeg_quality`` (int or None).
    """
    cols, rows, square = board
    light = float(np.clip(stats["white_y"], 0.02, 1.0))
    dark = float(np.clip(light * stats["dark_ratio"], 0.0, light * 0.98))
    full, read = sensor_noise(stats["noise_a"], stats["noise_b"])
    sensor = {"noise": True, "exposure": 1.0, "full_well_e": full, "read_noise_e": read, "bits": 8}
    if stats.get("jpeg_quality"):
        sensor["jpeg_quality"] = int(stats["jpeg_quality"])
    optics = {"psf_sigma_px": float(stats["psf_centre_px"]), "psf_sigma_corner_px": float(stats["psf_corner_px"]),
              "vignetting": [float(x) for x in stats["vignetting"]]}
    return {
        "name": "twin", "seed": int(seed),
        "camera": {"image_size": [int(x) for x in camera.image_size], "fx": float(camera.fx), "fy": float(camera.fy),
                   "cx": float(camera.cx), "cy": float(camera.cy), "skew": float(camera.skew),
                   "dist": [float(x) for x in camera.dist]},
        "target": {"type": "chessboard", "cols": int(cols), "rows": int(rows), "square": float(square),
                   "border": float(square), "dark": dark, "light": light},
        "poses": {"list": [{"rvec": [float(x) for x in np.ravel(r)], "tvec": [float(x) for x in np.ravel(t)]}
                           for r, t in poses]},
        "lighting": {"preset": "emissive", "radiance": 1.0},
        "render": {"spp": int(spp)},
        "sensor": sensor,
        "optics": optics,
    }


def budget_specs(full: dict) -> list[tuple[str, DatasetSpec]]:
    """``(source, spec)`` of the budget's twins, sources added one at a time (:data:`BUDGET_SOURCES`)."""
    out = []
    for k, source in enumerate(BUDGET_SOURCES):
        d = {key: (dict(v) if isinstance(v, dict) else v) for key, v in full.items()}
        d["sensor"]["noise"] = k >= 1
        optics = {}
        if k >= 2:
            optics.update(psf_sigma_px=full["optics"]["psf_sigma_px"], psf_sigma_corner_px=full["optics"]["psf_sigma_corner_px"])
        if k >= 3 and any(full["optics"]["vignetting"]):
            optics["vignetting"] = full["optics"]["vignetting"]
        d["optics"] = optics
        if k < 4:
            d["sensor"].pop("jpeg_quality", None)
        if not optics:
            d.pop("optics")
        out.append((source, parse_spec(d, where=f"twin ({source})")))
    return out
