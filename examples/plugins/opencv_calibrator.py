#!/usr/bin/env python3
"""An external calibrator for zhangbench: reads observations JSON, writes calibration JSON.

Run as a separate program (it imports nothing from zhangbench, only numpy and
OpenCV), the way a calibrator written elsewhere would be::

    zhangbench calibrate OBS.json --method "cmd:python examples/plugins/opencv_calibrator.py {observations} {output}"

It calibrates with ``cv2.calibrateCameraExtended`` (OpenCV's default model:
k1 k2 p1 p2 k3, no skew) and honours ``--model FILE`` (the model flags zhangbench
passes as ``{model}``) for radial terms, tangential, fixed aspect and fixed
principal point. Two options make it worse on purpose, for regression tests:
``--fix-k3`` (hold k3 = 0) and ``--noise-px S`` (add seeded Gaussian noise of S
pixels to fx, fy, cx and cy after calibrating).

File formats (zhangbench's README, "File formats"): observations
``{"format": "zhangbench.observations/1", "image_size": [w, h], "views": [{"name",
"object_points": [[x, y, z]...], "image_points": [[u, v]...]}]}``; the result
``{"format": "zhangbench.calibration/1", "method", "model", "camera": {"image_size",
"fx", "fy", "cx", "cy", "skew", "dist": [k1, k2, p1, p2, k3]}, "rms_px", "views":
[{"name", "rvec", "tvec", "rms_px"}], "stddev", "iterations", "converged"}``.
Pixels: OpenCV's (integers at pixel centres). Exit status 0 on success; on
failure a message on stderr and a non-zero status.
"""

import argparse
import json
import math
import os
import sys
import tempfile

import cv2
import numpy as np


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("observations")
    p.add_argument("output")
    p.add_argument("--model", help="JSON file of model flags (skew, radial, tangential, fix_aspect, fix_principal_point)")
    p.add_argument("--fix-k3", action="store_true", help="hold k3 = 0 (a worse calibrator, for tests)")
    p.add_argument("--noise-px", type=float, default=0.0, help="add seeded noise of this many pixels to fx fy cx cy")
    a = p.parse_args(argv)

    with open(a.observations, encoding="utf-8") as f:
        obs = json.load(f)
    if obs.get("format") != "zhangbench.observations/1":
        sys.exit(f"{a.observations}: not a zhangbench.observations/1 file")
    model = {"skew": False, "radial": 3, "tangential": True, "fix_aspect": False, "fix_principal_point": False}
    if a.model:
        with open(a.model, encoding="utf-8") as f:
            model.update(json.load(f))
    if model["skew"]:
        sys.exit("this calibrator has no skew (OpenCV's model)")

    w, h = obs["image_size"]
    names = [v["name"] for v in obs["views"]]
    objp = [np.asarray(v["object_points"], np.float32).reshape(-1, 1, 3) for v in obs["views"]]
    imgp = [np.asarray(v["image_points"], np.float32).reshape(-1, 1, 2) for v in obs["views"]]

    flags = 0
    radial = 0 if a.fix_k3 and model["radial"] >= 3 else None
    k_fixed = {1: cv2.CALIB_FIX_K1, 2: cv2.CALIB_FIX_K2, 3: cv2.CALIB_FIX_K3}
    for k in range(model["radial"] + 1, 4):
        flags |= k_fixed[k]
    if radial == 0:
        flags |= cv2.CALIB_FIX_K3
    if not model["tangential"]:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    K0 = None
    if model["fix_aspect"] or model["fix_principal_point"]:
        f0 = 0.5 * (w + h)
        K0 = np.array([[f0, 0, (w - 1) / 2], [0, f0, (h - 1) / 2], [0, 0, 1]], float)
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
        if model["fix_aspect"]:
            flags |= cv2.CALIB_FIX_ASPECT_RATIO
        if model["fix_principal_point"]:
            flags |= cv2.CALIB_FIX_PRINCIPAL_POINT
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rms, K, dist, rvecs, tvecs, std_intr, _, per_view = cv2.calibrateCameraExtended(
        objp, imgp, (w, h), K0, None, flags=flags, criteria=crit)
    dist = np.zeros(5) if dist is None else np.asarray(dist, float).ravel()[:5]
    dist = np.concatenate([dist, np.zeros(5 - len(dist))])

    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    if a.noise_px:
        nfx, nfy, ncx, ncy = np.random.default_rng(0).normal(0.0, a.noise_px, 4)
        fx, fy, cx, cy = fx + nfx, fy + nfy, cx + ncx, cy + ncy

    std_intr = np.asarray(std_intr, float).ravel()
    stddev = {}
    for i, name in enumerate(("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")):
        if i < len(std_intr) and std_intr[i] > 0 and math.isfinite(std_intr[i]):
            stddev[name] = float(std_intr[i])
    result = {
        "format": "zhangbench.calibration/1",
        "method": "opencv-example" + (" (k3 fixed)" if a.fix_k3 else "") + (f" (+{a.noise_px:g} px noise)" if a.noise_px else ""),
        "model": model,
        "camera": {"image_size": [w, h], "fx": fx, "fy": fy, "cx": cx, "cy": cy, "skew": 0.0, "dist": dist.tolist()},
        "rms_px": float(rms),
        "views": [{"name": n, "rvec": np.ravel(r).tolist(), "tvec": np.ravel(t).tolist(), "rms_px": float(e)}
                  for n, r, t, e in zip(names, rvecs, tvecs, np.ravel(per_view))],
        "stddev": stddev,
        "iterations": 0,
        "converged": True,
        "message": "cv2.calibrateCameraExtended",
    }
    # Write beside the target and rename: never a half-written file.
    folder = os.path.dirname(os.path.abspath(a.output))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".calibration-", suffix=".json")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        json.dump(result, f, indent=1, allow_nan=False)
    os.replace(tmp, a.output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
