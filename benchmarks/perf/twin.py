"""Time of ``zhangbench twin`` on 13 views at 640 x 480 against the 3-minute target (2 cores).

Renders a stand-in folder (13 views, 640 x 480, PSF, noise, vignetting, JPEG;
not timed) unless ``--images`` names a folder of real ones (e.g. OpenCV's
left01..14.jpg from Debian's opencv-doc), then times the whole twin (calibrate,
measure, six renders with detection and calibration) and, as the reference,
``calibrate IMAGES/ --board`` on the same folder; prints both, their ratio and
the twin's time over the 180 s target.

Run: ``python benchmarks/perf/twin.py [--images DIR --board 9x6:0.025] [--spp 16]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import shutil
import tempfile
import time

from benchmarks.cli import main as zhangbench
from renderer.dataset import render_dataset
from scenes.spec import parse_spec

TARGET_S = 180.0
STAND_IN = {
    "name": "perf_twin", "seed": 3,
    "camera": {"image_size": [640, 480], "fx": 530.0, "fy": 530.0, "cx": 322.0, "cy": 237.0, "skew": 0.0,
               "dist": [-0.3, 0.15, 0.0008, 0.0003, 0.0]},
    "target": {"type": "chessboard", "cols": 9, "rows": 6, "square": 0.025, "dark": 0.02, "light": 0.85},
    "poses": {"views": 13},
    "render": {"spp": 16},
    "sensor": {"noise": True, "exposure": 1.0, "full_well_e": 3000.0, "read_noise_e": 10.0, "bits": 8, "jpeg_quality": 50},
    "optics": {"psf_sigma_px": 0.6, "psf_sigma_corner_px": 0.9, "vignetting": [-0.4, 0.0, 0.0]},
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=Path, default=None)
    parser.add_argument("--board", default="9x6:0.025")
    parser.add_argument("--spp", type=int, default=16)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        images = args.images
        if images is None:
            render_dataset(parse_spec(STAND_IN), tmp / "ds", progress=True, exr=False)
            images = tmp / "photos"
            shutil.copytree(tmp / "ds" / "images", images)
        t = time.perf_counter()
        assert zhangbench(["calibrate", str(images), "--board", args.board]) in (0, 1)
        calibrate_s = time.perf_counter() - t
        t = time.perf_counter()
        assert zhangbench(["twin", str(images), "--board", args.board, "--spp", str(args.spp), "-o", str(tmp / "TWIN")]) == 0
        twin_s = time.perf_counter() - t
    print(f"calibrate {calibrate_s:.1f} s, twin {twin_s:.1f} s: {twin_s / calibrate_s:.1f} x calibrate; "
          f"{twin_s / TARGET_S:.2f} of the {TARGET_S:.0f} s target ({'met' if twin_s <= TARGET_S else 'MISSED'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
