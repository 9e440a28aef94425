"""The board's own error, seen through a calibration: each corner's residual on the board plane, averaged over views.

A calibration takes the board to be its design: a perfect grid of
``square_m`` squares. A printed board is not quite (a printer's paper feed and
raster, paper that stretched, a board not flat). Its error is the same in every
view, in the board's own frame, while the detector's noise is not; a lens
model's error is the same at one place of the image, not of the board. So:

1. calibrate the observations (``--method``, default zhang);
2. carry each detected corner onto the board plane: its pixel's ray, undistorted
   by the fitted lens, met with the plane of the view's fitted pose; the
   difference from the corner's design position is its residual in metres, on
   the board;
3. average each corner's residuals over the views that saw it.

The RMS of those means is what the board's error and the noise give together.
The noise alone would give ``sqrt(mean_c s_c^2 / n_c)`` (each corner's sample
variance over its views); the rest is the board's. The part of a board error
that a pose can follow (a shift, a turn, a scale of the whole board) is in the
poses, not here.

A board that is not flat shows too: a corner at height ``h`` off the plane
(along the board's +z) is met by its ray at ``-h (d_x, d_y) / d_z`` from where
it is, ``d`` the ray's direction in the board frame, so its apparent offset
changes from view to view. Per corner, ``offset - h * slope`` (``slope = (d_x, d_y) / d_z``)
is fitted to its residuals (3 numbers from 2 per view); the heights and the RMS left after the
offsets alone and after both are reported.

The fitted offsets and heights are a board as built, :class:`MeasuredBoard`: given to
another calibration of the same board (``ImageSet.board_shape``; zhang: :func:`built_observations`), it draws the
squares where this one measured them. Measured from one camera of a stereo pair and drawn
for the other, it tests the board's error on independent data.

With two observation files of the same board (a stereo pair's two cameras)
the two fields are compared at their common corners: one board gives one
field, whatever the lens.

    python -m benchmarks.board_residuals OBS.json [OBS2.json] [--method zhang] [--plot FIELD.png]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from calib.calibrators.registry import calibrate_observations
from calib.observations import Observations, read_observations
from calib.photometric.region import board_xy_of_pixels
from scenes.errors import InputError


def board_plane_residuals(obs: Observations, result, slopes: bool = False) -> dict:
    """Each view's corners carried onto its fitted board plane, less their design positions.

    Returns
    -------
    dict
        ``(x_m, y_m)`` design position (rounded to 0.1 um) -> (n_c, 2) ndarray of residuals, metres, one per
        view that saw the corner (views the result does not have are skipped). With ``slopes``, the value is
        ``(residuals, slopes)``, the slopes (n_c, 2) the ray's ``(d_x, d_y) / d_z`` in the board frame.
    """
    out: dict = {}
    index = {n: i for i, n in enumerate(result.view_names)}
    for v in obs.views:
        if v.name not in index:
            continue
        i = index[v.name]
        xy_m, ok, ray_board = board_xy_of_pixels(result.camera, result.rvecs[i], result.tvecs[i], v.image_points,
                                                 directions=True)
        d = xy_m - v.object_points[:, :2]
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = ray_board[:, :2] / ray_board[:, 2:3]
        for p, dd, sl, good in zip(np.round(v.object_points[:, :2], 7), d, slope, ok):
            if good:
                out.setdefault((float(p[0]), float(p[1])), []).append((dd, sl))
    if slopes:
        return {k: (np.array([a for a, _ in x]), np.array([b for _, b in x])) for k, x in out.items()}
    return {k: np.array([a for a, _ in x]) for k, x in out.items()}


def corner_shape(residuals: np.ndarray, slopes: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """One corner's in-plane offset and height from its views: ``residual = offset - h * slope`` (module docstring).

    Returns
    -------
    offset_m : (2,) ndarray
    height_m : float
    left_m : (n_c, 2) ndarray
        The residuals less the fit.
    """
    n = len(residuals)
    A = np.zeros((2 * n, 3))
    A[0::2, 0] = 1.0
    A[1::2, 1] = 1.0
    A[:, 2] = -slopes.reshape(-1)
    x = np.linalg.lstsq(A, residuals.reshape(-1), rcond=None)[0]
    return x[:2], float(x[2]), (residuals.reshape(-1) - A @ x).reshape(n, 2)


def board_error(obs: Observations, method: str = "zhang", model: dict | None = None, result=None) -> dict:
    """The per-corner mean residual on the board plane and how much of it the noise explains.

    Returns
    -------
    dict
        ``corners_m`` (N, 2) design positions, ``mean_m`` (N, 2) mean residuals, ``count`` (N,) views;
        ``rms_m`` every residual's RMS, ``mean_rms_m`` the means' RMS, ``noise_rms_m`` what noise alone
        would give the means, ``board_rms_m`` = sqrt(mean_rms^2 - noise_rms^2) (0 if negative), over the
        corners seen in at least 3 views; ``offset_m`` (N, 2) and ``height_m`` (N,) each corner's in-plane
        offset and height fitted together (:func:`corner_shape`),
        ``inplane_left_rms_m`` and ``shape_left_rms_m`` the residuals' RMS left after the means and after
        the means and heights.
    """
    if result is None:
        result = calibrate_observations(method, obs, model or {})
    with_slopes = board_plane_residuals(obs, result, slopes=True)
    res = {k: r for k, (r, _) in with_slopes.items()}
    keys = sorted(k for k, r in res.items() if len(r) >= 3)
    if len(keys) < 4:
        raise InputError(f"only {len(keys)} corners were seen in 3 views or more: no board error to measure")
    corners = np.array(keys)
    mean = np.array([res[k].mean(0) for k in keys])
    count = np.array([len(res[k]) for k in keys])
    var = np.array([res[k].var(0, ddof=1).sum() for k in keys])  # x and y together, per corner
    allr = np.concatenate([res[k] for k in keys])
    mean_rms = float(np.sqrt(np.mean(np.sum(mean * mean, axis=1))))
    noise_rms = float(np.sqrt(np.mean(var / count)))
    shapes = [corner_shape(*with_slopes[k]) for k in keys]
    offset = np.array([o for o, _, _ in shapes])
    height = np.array([h for _, h, _ in shapes])
    left = np.concatenate([r for _, _, r in shapes])
    inplane = allr - np.repeat(mean, count, axis=0)
    return {"corners_m": corners, "mean_m": mean, "count": count, "rms_m": float(np.sqrt(np.mean(np.sum(allr**2, 1)))),
            "mean_rms_m": mean_rms, "noise_rms_m": noise_rms,
            "board_rms_m": float(np.sqrt(max(mean_rms**2 - noise_rms**2, 0.0))),
            "offset_m": offset, "height_m": height, "inplane_left_rms_m": float(np.sqrt(np.mean(np.sum(inplane**2, 1)))),
            "shape_left_rms_m": float(np.sqrt(np.mean(np.sum(left**2, 1)))), "result": result}


@dataclasses.dataclass(frozen=True, eq=False)
class MeasuredBoard:
    """A board as built, measured at its inner corners (:func:`board_error`): the shape protocol of
    :class:`scenes.board_shape.BoardShape` (``is_design``, :meth:`built_points_m`).

    Between the corners the offsets and heights are bilinear; beyond the outermost corners (the outer
    squares, the border) they stay those of the nearest edge of the corner grid; a corner of the grid
    that was not measured keeps its design position.

    Attributes
    ----------
    corners_m : (N, 2) ndarray
        Design positions of the measured corners, board frame, metres (on the ``square_m`` lattice).
    offset_m : (N, 2) ndarray
        Where each is built, less its design position, in the board plane, metres.
    height_m : (N,) ndarray
        Its height along the board's +z, metres.
    """

    corners_m: np.ndarray
    offset_m: np.ndarray
    height_m: np.ndarray

    is_design = False

    @classmethod
    def from_error(cls, error: dict) -> "MeasuredBoard":
        """The board of a :func:`board_error` result."""
        return cls(np.asarray(error["corners_m"], float), np.asarray(error["offset_m"], float),
                   np.asarray(error["height_m"], float))

    @property
    def square_m(self) -> float:
        """The corners' lattice spacing, metres (the smallest step between their distinct x or y)."""
        steps = [np.diff(np.unique(np.round(self.corners_m[:, k], 7))) for k in (0, 1)]
        steps = np.concatenate([d[d > 0] for d in steps])
        if not len(steps):
            raise InputError("a measured board needs corners in 2 columns and 2 rows at least")
        return float(steps.min())

    def built_points_m(self, target, xy_m: np.ndarray) -> np.ndarray:
        """(N, 3) ndarray, metres, board frame: where the design points ``xy_m`` ((N, 2) or (N, 3)) are built.

        ``target`` is the shape protocol's (:meth:`scenes.board_shape.BoardShape.built_points_m`); the corners'
        own lattice places the points.
        """
        xy = np.asarray(xy_m, float)[..., :2].reshape(-1, 2)
        s = self.square_m
        idx = np.round(self.corners_m / s).astype(int)
        lo = idx.min(axis=0)
        n = idx.max(axis=0) - lo + 1
        if np.any(n < 2):
            raise InputError(f"a measured board needs corners in 2 columns and 2 rows at least, got {n.tolist()}")
        F = np.zeros((n[1], n[0], 3))
        F[idx[:, 1] - lo[1], idx[:, 0] - lo[0]] = np.column_stack([self.offset_m, self.height_m])
        g = np.clip(xy / s - lo, 0.0, n - 1.0)
        i0 = np.minimum(np.floor(g).astype(int), n - 2)
        f = g - i0
        fx, fy = f[:, :1], f[:, 1:]
        d = (F[i0[:, 1], i0[:, 0]] * (1 - fx) * (1 - fy) + F[i0[:, 1], i0[:, 0] + 1] * fx * (1 - fy)
             + F[i0[:, 1] + 1, i0[:, 0]] * (1 - fx) * fy + F[i0[:, 1] + 1, i0[:, 0] + 1] * fx * fy)
        return np.column_stack([xy + d[:, :2], d[:, 2]])


def built_observations(obs: Observations, board) -> Observations:
    """``obs`` with every view's object points where ``board`` (:class:`MeasuredBoard`) has them built: (N, 3),
    for a calibrator that takes a built board's heights (zhang: :data:`calib.zhang.inputs.BUILT_TOL`)."""
    views = [dataclasses.replace(v, object_points=board.built_points_m(None, v.object_points)) for v in obs.views]
    return dataclasses.replace(obs, views=views)


def field_agreement(a: dict, b: dict) -> dict:
    """Two :func:`board_error` fields at their common corners: correlation of x, of y and of the heights, RMS difference (metres)."""
    ka = {tuple(c): i for i, c in enumerate(a["corners_m"])}
    common = [(ka[tuple(c)], j) for j, c in enumerate(b["corners_m"]) if tuple(c) in ka]
    if len(common) < 4:
        raise InputError(f"the two files share only {len(common)} corners seen in 3 views or more")
    ia, ib = np.array(common).T
    ma, mb = a["mean_m"][ia], b["mean_m"][ib]
    return {"n": len(common), "corr_x": float(np.corrcoef(ma[:, 0], mb[:, 0])[0, 1]),
            "corr_y": float(np.corrcoef(ma[:, 1], mb[:, 1])[0, 1]),
            "corr_height": float(np.corrcoef(a["height_m"][ia], b["height_m"][ib])[0, 1]),
            "rms_difference_m": float(np.sqrt(np.mean(np.sum((ma - mb) ** 2, axis=1))))}


def plot(fields: list, labels: list, path: str) -> None:
    """The in-plane fields as arrows on the board (magnified), one colour per file; the first file's heights beside."""
    import matplotlib  # noqa: PLC0415 (measured cost: ~0.5 s to import; only the figure needs it)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(14, 5.5))
    span = float(np.ptp(fields[0]["corners_m"][:, 0])) or 1.0
    big = max(float(np.max(np.abs(f["mean_m"]))) for f in fields) or 1.0
    scale = 0.08 * span / big
    labels = [Path(x).name for x in labels]
    for f, lab, col in zip(fields, labels, ("C0", "C3", "C2", "C1")):
        c, m = f["corners_m"] * 1e3, f["mean_m"] * scale * 1e3
        ax.quiver(c[:, 0], c[:, 1], m[:, 0], m[:, 1], angles="xy", scale_units="xy", scale=1.0, color=col,
                  label=f"{lab}: {f['board_rms_m'] * 1e3:.3f} mm RMS beyond noise", width=0.004)
    ax.set_title(f"each corner's mean residual on the board plane (arrows x {scale:.0f})")
    ax.legend(loc="upper right", fontsize=8)
    c = fields[0]["corners_m"] * 1e3
    h = fields[0]["height_m"] * 1e3
    lim = float(np.max(np.abs(h))) or 1.0
    sc = bx.scatter(c[:, 0], c[:, 1], c=h, cmap="coolwarm", vmin=-lim, vmax=lim, s=140)
    fig.colorbar(sc, ax=bx, label="height, mm (board +z)")
    title = f"{labels[0]}: each corner's height"
    if len(fields) > 1:
        title += f" (correlation with {labels[1]}: {field_agreement(fields[0], fields[1])['corr_height']:.2f})"
    bx.set_title(title, fontsize=9)
    for a in (ax, bx):
        a.set_aspect("equal")
        a.invert_yaxis()
        a.set_xlabel("board x, mm")
        a.set_ylabel("board y, mm")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("observations", nargs="+")
    parser.add_argument("--method", default="zhang")
    parser.add_argument("--plot", metavar="FILE.png", help="draw the fields as arrows on the board")
    args = parser.parse_args(argv)
    try:
        if args.plot and not args.plot.lower().endswith(".png"):
            raise InputError(f"--plot {args.plot}: the figure is written as PNG (name it .png)")
        if args.plot:  # the output checked before the work
            folder = Path(args.plot).resolve().parent
            if not folder.is_dir():
                raise InputError(f"--plot {args.plot}: the folder {folder} does not exist")
            if Path(args.plot).is_dir():
                raise InputError(f"--plot {args.plot}: is a folder, not a file name")
        fields = []
        for path in args.observations:
            f = board_error(read_observations(path), args.method)
            fields.append(f)
            print(f"{path}: {len(f['count'])} corners, {int(f['count'].sum())} residuals: RMS {f['rms_m'] * 1e3:.4f} mm; "
                  f"per-corner means {f['mean_rms_m'] * 1e3:.4f} mm RMS, of which noise {f['noise_rms_m'] * 1e3:.4f}, "
                  f"the board {f['board_rms_m'] * 1e3:.4f} mm; left after the means {f['inplane_left_rms_m'] * 1e3:.4f} mm, "
                  f"after the means and a height per corner {f['shape_left_rms_m'] * 1e3:.4f} mm (heights "
                  f"{np.sqrt(np.mean(f['height_m'] ** 2)) * 1e3:.4f} mm RMS)")
        for i in range(1, len(fields)):
            g = field_agreement(fields[0], fields[i])
            print(f"{args.observations[0]} vs {args.observations[i]}: {g['n']} common corners, correlation x "
                  f"{g['corr_x']:.3f}, y {g['corr_y']:.3f}, heights {g['corr_height']:.3f}, RMS difference "
                  f"{g['rms_difference_m'] * 1e3:.4f} mm")
        if args.plot:
            plot(fields, args.observations, args.plot)
            print(f"wrote {args.plot}")
    except (InputError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
