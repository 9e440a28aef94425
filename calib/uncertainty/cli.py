"""``zhangbench uncertainty``: how uncertain a calibration's projection is, over the whole image.

::

    zhangbench uncertainty RESULT.json [--distance M] [--method mean-pcam|intrinsics] [--cols N] [-o MAP.png]

Reads a calibration result with a covariance (every ``zhang`` result has one;
:mod:`calib.covariance`), computes the worst-direction standard deviation of
the projection (:func:`calib.uncertainty.projection.projection_stdev`) on a grid of
pixels over the image, prints a one-line summary (median and max) and, with
``-o``, writes a heat map with the observed corners drawn, like
``mrcal-show-projection-uncertainty``.
"""

from __future__ import annotations

import argparse
import io
import math
from pathlib import Path

import numpy as np

from calib.result import read_calibration
from calib.uncertainty.projection import METHODS, UncertaintyError, pixel_grid, projection_stdev
from scenes.errors import InputError
from scenes.io import atomic_write_bytes
from scenes.io import check_output_file


#: The nearest --distance taken, metres: no camera lens focuses closer than a millimetre, and far below it
#: the propagation overflows (1e-300 m gave inf, reported as "no pixel has a ray").
MIN_DISTANCE_M = 1e-3


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("result", help="calibration result (zhangbench.calibration/1 JSON) with a covariance")
    parser.add_argument("--distance", type=float, default=None, metavar="M",
                        help="distance of the points along each pixel's ray, metres (default: at infinity)")
    parser.add_argument("--method", choices=METHODS, default="mean-pcam",
                        help="mean-pcam: the point fixed in the board frames, as mrcal 2.x (default); "
                             "intrinsics: fixed in the camera frame")
    parser.add_argument("--cols", type=int, default=64, help="grid points across the image (default 64)")
    parser.add_argument("-o", "--output", metavar="MAP.png", help="write the heat map here")


def uncertainty_map(result, *, distance_m=None, method="mean-pcam", cols: int = 64):
    """The worst-direction stddev on a pixel grid.

    Returns
    -------
    grid_shape : (rows, cols)
    uv_px : (rows * cols, 2) ndarray
    stdev_px : (rows * cols,) ndarray, NaN where a pixel has no ray
    """
    shape, uv = pixel_grid(result.camera.image_size, cols)
    stdev, _ = projection_stdev(result, uv, distance_m=distance_m, method=method)
    return shape, uv, stdev


def summary_line(result, stdev, *, distance_m=None, method="mean-pcam", grid_shape=None) -> str:
    finite = stdev[np.isfinite(stdev)]
    where = "at infinity" if distance_m is None else f"at {distance_m:g} m"
    grid = f" ({grid_shape[1]} x {grid_shape[0]} grid)" if grid_shape else ""
    if finite.size == 0:
        return f"projection uncertainty of {result.method} ({method}, {where}): no pixel has a ray in the model"
    return (f"projection uncertainty of {result.method} ({method}, {where}, worst direction): median "
            f"{np.median(finite):.4g} px, max {finite.max():.4g} px over the image{grid}; "
            f"noise sigma {result.covariance.sigma_px:.4g} px")


def plot_map(result, grid_shape, uv, stdev, path, *, distance_m=None, method="mean-pcam") -> Path:
    """Heat map of the worst-direction stddev over the image, observed corners as dots, contours labelled."""
    import matplotlib  # noqa: PLC0415 (measured cost: matplotlib takes ~2.5 s to import; only for the map)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    from matplotlib.colors import LogNorm  # noqa: PLC0415

    w, h = result.camera.image_size
    rows, cols = grid_shape
    Z = stdev.reshape(rows, cols)
    U = uv[:, 0].reshape(rows, cols)
    Vv = uv[:, 1].reshape(rows, cols)
    finite = Z[np.isfinite(Z)]
    fig, ax = plt.subplots(figsize=(8, 8 * h / w + 0.6))
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        norm = LogNorm(vmin=lo, vmax=hi) if hi > 3 * lo > 0 else None
        im = ax.pcolormesh(U, Vv, Z, shading="gouraud", cmap="viridis", norm=norm)
        fig.colorbar(im, ax=ax, label="worst-direction standard deviation [px]", shrink=0.85)
        if hi > lo:  # a constant map (noise-free data: 0 px everywhere) has no contours to draw
            levels = np.geomspace(lo, hi, 8)[1:-1] if norm is not None else np.linspace(lo, hi, 8)[1:-1]
            cs = ax.contour(U, Vv, Z, levels=levels, colors="white", linewidths=0.6)
            ax.clabel(cs, fmt=lambda v: f"{v:.2g}", fontsize=7)
    obs = result.covariance.observed_px
    if obs is not None and len(obs):
        ax.plot(obs[:, 0], obs[:, 1], ".", color="red", markersize=1.5, alpha=0.6, label="observed corners")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    where = "at infinity" if distance_m is None else f"at {distance_m:g} m"
    ax.set_title(f"projection uncertainty of {result.method} ({method}, {where})", fontsize=10)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def run(args: argparse.Namespace) -> int:
    if args.cols < 2 or args.cols > 1024:
        raise InputError(f"--cols must be between 2 and 1024, got {args.cols}")
    if args.distance is not None and not (math.isfinite(args.distance) and args.distance >= MIN_DISTANCE_M):
        raise InputError(f"--distance must be a number of metres >= {MIN_DISTANCE_M:g} (no lens focuses closer; "
                         f"far ones tend to the default, infinity), got {args.distance:g}")

    check_output_file(args.output, "-o", inputs=[args.result])  # before the work, not after it
    result = read_calibration(args.result)
    if result.covariance is None:
        raise UncertaintyError(
            f"{args.result}: the {result.method} result has no covariance (no 'covariance' field), so its "
            "projection uncertainty cannot be computed; calibrate with --method zhang")
    shape, uv, stdev = uncertainty_map(result, distance_m=args.distance, method=args.method, cols=args.cols)
    print(summary_line(result, stdev, distance_m=args.distance, method=args.method, grid_shape=shape))
    if args.output:
        try:
            plot_map(result, shape, uv, stdev, args.output, distance_m=args.distance, method=args.method)
        except OSError as exc:
            raise InputError(f"cannot write {args.output}: {exc.strerror or exc}") from None
        print(f"wrote {args.output}")
    return 0
