#!/usr/bin/env python3
"""A test detector run as an external program: ``zb_detector.py IMAGE OUTPUT COLS ROWS [--partial N] [--bad MODE]``.

Uses zhangbench's own SB detector on the image and writes a ``zhangbench.corners/1``
file, so a test can compare the protocol's result with the built-in detector's.
``--partial N`` keeps only the first N corners (with ``ids``); ``--bad`` writes a
broken file (``nan``, ``format``, ``count``, ``bool``, ``str``, ``far``) or exits non-zero (``exit``).
"""

import argparse
import json
import sys

import cv2


def main():
    p = argparse.ArgumentParser()
    p.add_argument("image")
    p.add_argument("output")
    p.add_argument("cols", type=int)
    p.add_argument("rows", type=int)
    p.add_argument("--partial", type=int, default=0)
    p.add_argument("--bad", default="")
    a = p.parse_args()
    from calib.detection.detect import DetectionError, detect_image
    from scenes.target import Chessboard

    if a.bad == "exit":
        print("zb_detector: cannot open the camera driver", file=sys.stderr)
        return 4
    img = cv2.imread(a.image, cv2.IMREAD_UNCHANGED)
    try:
        uv = detect_image(img, Chessboard(a.cols, a.rows, 0.025), "sb").tolist()
    except DetectionError as exc:
        obj = {"format": "zhangbench.corners/1", "found": False, "reason": str(exc)}
    else:
        obj = {"format": "zhangbench.corners/1", "image_points": uv}
        if a.partial:
            obj = {**obj, "image_points": uv[: a.partial], "ids": list(range(a.partial))}
        if a.bad == "nan":
            obj["image_points"][3][0] = float("nan")
        elif a.bad == "format":
            obj["format"] = "corners"
        elif a.bad == "count":
            obj["image_points"] = uv[:-1]
        elif a.bad == "bool":
            obj["image_points"][2] = [True, False]
        elif a.bad == "str":
            obj["image_points"][4][1] = "12.5"
        elif a.bad == "far":
            obj["image_points"][5] = [1e9, 100.0]
    with open(a.output, "w") as f:
        json.dump(obj, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
