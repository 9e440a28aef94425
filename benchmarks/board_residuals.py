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

With two observation files of the same board (a stereo pair's two cameras)
the two fields are compared at their common corners: one board gives one
field, whatever the lens.

    python -m benchmarks.board_residuals OBS.json [OBS2.json] [--method zhang] [--plot FIELD.png]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from calib.calibrators.registry import calibrate_observations
from calib.observations import Observations, read_observations
from scenes.camera import pixel_rays
from scenes.errors import InputError
from scenes.rotation import rvec_to_matrix


def board_plane_residuals(obs: Observations, result) -> dict:
    """Each view's corners carried onto its fitted board plane, less their design positions.

    Returns
    -------
    dict
        ``(x_m, y_m)`` design position (rounded to 0.1 um) -> (n_c, 2) ndarray of residuals, metres, one per
        view that saw the corner (views the result does not have are skipped).
    """
    out: dict = {}
    index = {n: i for i, n in enumerate(result.view_names)}
    for v in obs.views:
        if v.name not in index:
            continue
        i = index[v.name]
        R = rvec_to_matrix(np.asarray(result.rvecs[i], float))
        t = np.asarray(result.tvecs[i], float).reshape(3)
        xy, ok = pixel_rays(v.image_points, result.camera)
        rays = np.c_[xy, np.ones(len(xy))]
        n = R[:, 2]  # the board's normal in the camera frame; its plane holds t
        s = (n @ t) / (rays @ n)
        X_board = (rays * s[:, None] - t) @ R  # camera -> board frame: R^T (X - t)
        d = X_board[:, :2] - v.object_points[:, :2]
        for p, dd, good in zip(np.round(v.object_points[:, :2], 7), d, ok & np.isfinite(s)):
            if good:
                out.setdefault((float(p[0]), float(p[1])), []).append(dd)
    return {k: np.array(x) for k, x in out.items()}


def board_error(obs: Observations, method: str = "zhang", model: dict | None = None, result=None) -> dict:
    """The per-corner mean residual on the board plane and how much of it the noise explains.

    Returns
    -------
    dict
        ``corners_m`` (N, 2) design positions, ``mean_m`` (N, 2) mean residuals, ``count`` (N,) views;
        ``rms_m`` every residual's RMS, ``mean_rms_m`` the means' RMS, ``noise_rms_m`` what noise alone
        would give the means, ``board_rms_m`` = sqrt(mean_rms^2 - noise_rms^2) (0 if negative), over the
        corners seen in at least 3 views.
    """
    if result is None:
        result = calibrate_observations(method, obs, model or {})
    res = board_plane_residuals(obs, result)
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
    return {"corners_m": corners, "mean_m": mean, "count": count, "rms_m": float(np.sqrt(np.mean(np.sum(allr**2, 1)))),
            "mean_rms_m": mean_rms, "noise_rms_m": noise_rms,
            "board_rms_m": float(np.sqrt(max(mean_rms**2 - noise_rms**2, 0.0))), "result": result}


def field_agreement(a: dict, b: dict) -> dict:
    """Two :func:`board_error` fields at their common corners: correlation of x and of y, RMS difference (metres)."""
    ka = {tuple(c): i for i, c in enumerate(a["corners_m"])}
    common = [(ka[tuple(c)], j) for j, c in enumerate(b["corners_m"]) if tuple(c) in ka]
    if len(common) < 4:
        raise InputError(f"the two files share only {len(common)} corners seen in 3 views or more")
    ia, ib = np.array(common).T
    ma, mb = a["mean_m"][ia], b["mean_m"][ib]
    return {"n": len(common), "corr_x": float(np.corrcoef(ma[:, 0], mb[:, 0])[0, 1]),
            "corr_y": float(np.corrcoef(ma[:, 1], mb[:, 1])[0, 1]),
            "rms_difference_m": float(np.sqrt(np.mean(np.sum((ma - mb) ** 2, axis=1))))}


def plot(fields: list, labels: list, path: str) -> None:
    """The fields as arrows on the board (magnified), one colour per file."""
    import matplotlib  # noqa: PLC0415 (measured cost: ~0.5 s to import; only the figure needs it)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, ax = plt.subplots(figsize=(8, 6))
    span = float(np.ptp(fields[0]["corners_m"][:, 0])) or 1.0
    big = max(float(np.max(np.abs(f["mean_m"]))) for f in fields) or 1.0
    scale = 0.08 * span / big
    for f, lab, col in zip(fields, labels, ("C0", "C3", "C2", "C1")):
        c, m = f["corners_m"] * 1e3, f["mean_m"] * scale * 1e3
        ax.quiver(c[:, 0], c[:, 1], m[:, 0], m[:, 1], angles="xy", scale_units="xy", scale=1.0, color=col,
                  label=f"{lab}: {f['board_rms_m'] * 1e3:.3f} mm RMS beyond noise", width=0.004)
    ax.set_aspect("equal")
    ax.invert_yaxis()
    ax.set_xlabel("board x, mm")
    ax.set_ylabel("board y, mm")
    ax.set_title(f"each corner's mean residual on the board plane (arrows x {scale:.0f})")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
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
        fields = []
        for path in args.observations:
            f = board_error(read_observations(path), args.method)
            fields.append(f)
            print(f"{path}: {len(f['count'])} corners, {int(f['count'].sum())} residuals: RMS {f['rms_m'] * 1e3:.4f} mm; "
                  f"per-corner means {f['mean_rms_m'] * 1e3:.4f} mm RMS, of which noise {f['noise_rms_m'] * 1e3:.4f}, "
                  f"the board {f['board_rms_m'] * 1e3:.4f} mm")
        for i in range(1, len(fields)):
            g = field_agreement(fields[0], fields[i])
            print(f"{args.observations[0]} vs {args.observations[i]}: {g['n']} common corners, correlation x "
                  f"{g['corr_x']:.3f}, y {g['corr_y']:.3f}, RMS difference {g['rms_difference_m'] * 1e3:.4f} mm")
        if args.plot:
            plot(fields, args.observations, args.plot)
            print(f"wrote {args.plot}")
    except (InputError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
