"""Speed of our Zhang calibrator against ``cv2.calibrateCamera`` on identical synthetic input.

A 10 x 7 board, 10, 25, 100 and 400 views, 0.2 px Gaussian noise
(``tests/synthetic.py``, seeded), OpenCV's default model (zero skew, k1 k2
p1 p2 k3) for both, float64 points for both. Prints, per size, the median
wall-clock and CPU (``time.process_time``) time of ``--repeats`` runs of each
(the two alternate, so a busy machine slows both alike), their ratios and
both final RMS values. The target is ours <= 0.5 x OpenCV at every size with
the same RMS. On a shared machine the CPU-time ratio is the steadier one
(both run single-threaded, so CPU time is the work each does).

Threads: both run single-threaded, so the comparison is like for like.
OpenCV's calibration is sequential code; its idle worker pool, though,
competes with numpy on a small machine, so the script measures OpenCV with
its default thread count (in a separate phase, after ours) *and* with
``cv2.setNumThreads(1)`` (alternating with ours), and divides by the faster. OpenBLAS is limited to one thread (set before numpy is
imported; ``--blas-threads`` to change).

``--lens rational`` and ``--lens fisheye`` time the richer lens models on a
wide lens (rational, k4 denominator) and a fisheye: ours with ``lens=...``
against ``cv2.calibrateCamera(..., CALIB_RATIONAL_MODEL)`` and
``cv2.fisheye.calibrate`` on the same observations, each run to its minimum
(OpenCV's criteria as :mod:`calib.calibrators.opencv` uses them:
``RICH_CRITERIA`` / ``FISHEYE_CRITERIA``; OpenCV's 30 default iterations stop
the rational fit far above the minimum); the RMS columns compare both
solutions by our projection.

Run: ``python benchmarks/perf/calibrate.py [--repeats 7] [--sizes 10,25,100,400] [--lens brown_conrady]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def _cameras() -> dict:
    """The camera of each ``--lens``: None for tests/synthetic.py's DEFAULT_CAMERA."""
    from scenes.camera import Camera  # after main() limits the BLAS threads (numpy)

    return {
        "brown_conrady": None,  # tests/synthetic.py's DEFAULT_CAMERA
        "rational": Camera((1280, 960), 700.0, 702.0, 641.3, 478.9, 0.0,
                           (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004), "rational"),
        "fisheye": Camera((1280, 1024), 420.0, 421.0, 641.2, 509.7, 0.0, (0.03, -0.01, 0.002, -0.0005), "fisheye"),
    }


def _opencv_call(lens: str, obj: list, img: list, image_size: tuple):
    """OpenCV's calibration of ``lens`` on these points, as a function of no arguments.

    ``obj`` (N, 3) board points (m) and ``img`` (N, 2) image points (px) per
    view, float64; ``image_size`` (width, height) px.
    """
    import cv2  # after main() limits the BLAS threads
    import numpy as np

    from calib.calibrators.opencv import FISHEYE_CRITERIA, RICH_CRITERIA

    if lens == "fisheye":
        obj_f = [o.reshape(-1, 1, 3) for o in obj]
        img_f = [i.reshape(-1, 1, 2) for i in img]
        fe_flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW

        def opencv():
            return cv2.fisheye.calibrate(obj_f, img_f, image_size, np.zeros((3, 3)), np.zeros(4),
                                         flags=fe_flags, criteria=FISHEYE_CRITERIA)
    elif lens == "rational":
        def opencv():
            return cv2.calibrateCamera(obj, img, image_size, None, None, flags=cv2.CALIB_RATIONAL_MODEL,
                                       criteria=RICH_CRITERIA)
    else:
        def opencv():
            return cv2.calibrateCamera(obj, img, image_size, None, None)
    return opencv


def _opencv_rms(out, lens: str, obj: list, img: list, image_size: tuple) -> float:
    """OpenCV's solution's RMS (px) by our projection (cv2.fisheye reports another quantity)."""
    import numpy as np  # after main() limits the BLAS threads

    from calib.zhang.jacobians import project_views
    from scenes.camera import Camera

    _, K, D, rv, tv = out[:5]
    n_d = {"brown_conrady": 5, "rational": 8, "fisheye": 4}[lens]
    cam = Camera(image_size, K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], tuple(np.ravel(D)[:n_d]),
                 "brown_conrady" if lens == "brown_conrady" else lens)
    board = np.stack([o[:, :2] for o in obj])
    uv = project_views(board, cam.to_vector(), np.array(rv).reshape(-1, 3), np.array(tv).reshape(-1, 3),
                       lens=cam.lens)
    e = uv.transpose(0, 2, 1) - np.stack(img)
    return float(np.sqrt(np.sum(e * e) / (e.shape[0] * e.shape[1])))


def _time_size(n: int, lens: str, camera, repeats: int, default_threads: int):
    """Time ours and OpenCV on ``n`` seeded views.

    Returns
    -------
    med, cmed : dict
        Median wall time (ms) of "ours", "cv", "cv1" and CPU time (ms) of "ours", "cv1".
    res : CalibrationResult
        Our last result.
    ref_rms : float
        Single-threaded OpenCV's RMS (px) by our projection.
    """
    import cv2  # after main() limits the BLAS threads
    import numpy as np

    from synthetic import make_views  # tests/synthetic.py: seeded views (main() puts tests/ on the path)

    from calib.zhang import calibrate as calibrate_zhang

    extra = {} if camera is None else {"camera": camera}
    s = make_views(n, cols=10, rows=7, noise_px=0.2, seed=n, **extra)
    obj = [np.ascontiguousarray(o, dtype=np.float64) for o in s.object_points]
    img = [np.ascontiguousarray(i, dtype=np.float64) for i in s.image_points]
    times = {"ours": [], "cv": [], "cv1": []}
    cpu = {"ours": [], "cv1": []}
    results = {}

    def run(key, fn):
        t0, c0 = time.perf_counter(), time.process_time()
        results[key] = fn()
        times[key].append(time.perf_counter() - t0)
        if key in cpu:
            cpu[key].append(time.process_time() - c0)

    def ours():
        return calibrate_zhang(obj, img, s.image_size, lens=lens)

    opencv = _opencv_call(lens, obj, img, s.image_size)
    cv2.setNumThreads(1)
    ours(), opencv()  # warm up
    repeats = repeats if n >= 100 else 3 * repeats  # small sizes are cheap and noisier
    for _ in range(repeats):  # ours and single-threaded OpenCV, alternating
        run("ours", ours)
        run("cv1", opencv)
    cv2.setNumThreads(default_threads)  # then OpenCV's default threads (its pool would
    opencv()  # compete with numpy if it ran between our runs)
    for _ in range(repeats):
        run("cv", opencv)
    med = {k: 1e3 * float(np.median(v)) for k, v in times.items()}
    cmed = {k: 1e3 * float(np.median(v)) for k, v in cpu.items()}
    return med, cmed, results["ours"], _opencv_rms(results["cv1"], lens, obj, img, s.image_size)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--sizes", default="10,25,100,400")
    parser.add_argument("--blas-threads", default="1")
    parser.add_argument("--lens", choices=("brown_conrady", "rational", "fisheye"), default="brown_conrady")
    args = parser.parse_args(argv)
    os.environ["OPENBLAS_NUM_THREADS"] = args.blas_threads
    os.environ["OMP_NUM_THREADS"] = args.blas_threads

    import cv2
    import numpy as np

    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "tests"))

    cameras = _cameras()
    lens = args.lens

    default_threads = cv2.getNumThreads()
    sizes = [int(s) for s in args.sizes.split(",")]
    print(f"lens {lens}; cv2 {cv2.__version__}, numpy {np.__version__}; OpenCV threads: default {default_threads} and 1; "
          f"OpenBLAS threads {args.blas_threads}; median of {args.repeats} (x3 below 100 views)")
    print("wall: ours, OpenCV default threads (cv), OpenCV 1 thread (cv1); cpu: process time")
    print(f"{'views':>5} {'ours ms':>9} {'cv ms':>8} {'cv1 ms':>8} {'ratio':>6} {'cpu ours':>8} {'cpu cv1':>8} "
          f"{'ratio':>6} {'iters':>5} {'ours RMS px':>14} {'opencv RMS px':>14} {'rel dRMS':>9}")
    worst = worst_cpu = 0.0
    for n in sizes:
        med, cmed, res, ref_rms = _time_size(n, lens, cameras[lens], args.repeats, default_threads)
        ratio = med["ours"] / min(med["cv"], med["cv1"])
        cratio = cmed["ours"] / cmed["cv1"]
        worst = max(worst, ratio)
        worst_cpu = max(worst_cpu, cratio)
        print(f"{n:5d} {med['ours']:9.2f} {med['cv']:8.2f} {med['cv1']:8.2f} {ratio:6.2f} "
              f"{cmed['ours']:8.2f} {cmed['cv1']:8.2f} {cratio:6.2f} {res.iterations:5d} "
              f"{res.rms:14.10f} {ref_rms:14.10f} {abs(res.rms - ref_rms) / ref_rms:9.1e}")
    cv2.setNumThreads(default_threads)
    print(f"worst ratio ours / OpenCV: wall {worst:.2f}, cpu {worst_cpu:.2f} (target <= 0.50)")
    return 0

if __name__ == "__main__":
    sys.exit(main())
