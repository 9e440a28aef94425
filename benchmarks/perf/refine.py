"""Cost of ``--detector refine`` against SB's detection on the same images.

Images: a dataset folder (``DATASET/images/*.png``, e.g. one rendered from an
exact-board 640 x 480 spec) or a folder of photographs with ``--board``.
Per image, alternately: ``cv2.findChessboardCornersSB`` (as
:func:`calib.detection.detect.detect_image` runs it, with the corner ordering) and the
refinement of those corners (:func:`calib.detection.corner_refine.refine_corners`, with
the dataset's sensor, or the noise estimated when there is none). Prints the
median wall-clock and CPU time per image of each and their ratios; the target
(issue 19) is refinement <= 2 x SB. The CPU-time ratio is the steadier one on
a shared machine (both single-threaded: OpenCV's threads and OpenBLAS set to 1).

Run: ``python benchmarks/perf/refine.py DATASET [--board 9x6:0.025] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", help="dataset folder or folder of images")
    parser.add_argument("--board", default=None, help="COLSxROWS:SQUARE_M for a folder of images")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    os.environ["OMP_NUM_THREADS"] = "1"

    import cv2
    import numpy as np

    from calib.detection.folders import _folder_target
    from calib.detection.corner_refine import refine_corners
    from calib.detection.detect import IMAGE_SUFFIXES, detect_image, read_image

    cv2.setNumThreads(1)
    folder, target, spec = _folder_target(Path(args.folder), args.board)
    sensor = spec.sensor if spec is not None else None
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    t_sb, c_sb, t_ref, c_ref = [], [], [], []
    for path in paths:
        img = read_image(path)
        for _ in range(args.repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            try:
                uv = detect_image(img, target, "sb", require_orientation=False)
            except Exception as exc:  # noqa: BLE001  (a view without the board: skipped, as detect drops it)
                print(f"{path.name}: SB failed ({exc}); skipped")
                break
            w1, c1 = time.perf_counter(), time.process_time()
            refine_corners(img, uv.reshape(target.rows, target.cols, 2), sensor)
            w2, c2 = time.perf_counter(), time.process_time()
            t_sb.append(w1 - w0), c_sb.append(c1 - c0), t_ref.append(w2 - w1), c_ref.append(c2 - c1)
    med = lambda x: float(np.median(x))  # noqa: E731
    print(f"{len(paths)} images of {folder} ({'sensor spec' if sensor else 'noise estimated'}), "
          f"{args.repeats} repeats; median per image:")
    print(f"  SB        wall {med(t_sb) * 1e3:8.1f} ms   cpu {med(c_sb) * 1e3:8.1f} ms")
    print(f"  refine    wall {med(t_ref) * 1e3:8.1f} ms   cpu {med(c_ref) * 1e3:8.1f} ms")
    print(f"  refine / SB: wall {med(t_ref) / med(t_sb):.2f}, cpu {med(c_ref) / med(c_sb):.2f}  (target <= 2)")
    print(f"  (SB + refine) / SB: wall {(med(t_ref) + med(t_sb)) / med(t_sb):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
