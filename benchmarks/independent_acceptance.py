"""Issue 19's acceptance checks on images from an independent renderer (benchmarks/independent_render.py).

Renders ``--views`` views of the default spec (its lens, its exact 9 x 6 board,
its sensor noise) at ``--size`` with the pure-numpy renderer, into ``--out``
(a zhangbench dataset folder), then runs on it, through the CLI a user runs:

1. ``bound``: the sharp board's Cramér-Rao bound (:func:`benchmarks.bound.bound_of_views`,
   the analytic pixel areas; the rendering error is not measured: it would be
   Mitsuba's, not this dataset's) against the independent edge-integral bound
   (:mod:`benchmarks.independent_bound`) on the same views and sensor; target
   0.7-1.6 in std.
2. ``detect --detector sb`` and ``--detector refine``: corner RMS against the
   truth (target refine <= 0.03 px) and the wall time of each.
3. ``calibrate`` zhang on SB, zhang on refined corners (weighted), and
   ``--method photometric_sharp`` on the images: the projection field against
   the truth (as is and with the frame rotation taken out), the photometric
   fit's time (target <= 5 min) and its field against zhang on SB's (target:
   closer to the truth). One draw of the noise: ``efficiency_field`` here is
   the bound's field variance over this one draw's squared field error.

Prints a table. Run:
``python -m benchmarks.independent_acceptance [--views 12] [--size 800x600] [--side 8] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import sys
import tempfile
import time
from pathlib import Path

PARAMS = ("fx", "fy", "cx", "cy")


def _cli(*args: str) -> float:
    """Run ``zhangbench ARGS`` in this process (its output kept quiet); wall seconds. Raises on a non-zero exit."""
    from benchmarks.cli import main  # noqa: PLC0415

    buf = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buf):
        code = main(list(args))
    if code != 0:
        raise RuntimeError(f"zhangbench {' '.join(args)} exited {code}: {buf.getvalue()[-500:]}")
    return time.perf_counter() - t0


def _bounds(ds: Path, side: int):
    from benchmarks.bound import bound_of_views  # noqa: PLC0415
    from benchmarks.independent_bound import edge_integral_bound  # noqa: PLC0415
    from benchmarks.independent_render import levels_of  # noqa: PLC0415
    from calib.result import DEFAULT_MODEL  # noqa: PLC0415
    from scenes.spec import load_spec  # noqa: PLC0415
    from scenes.truth import read_ground_truth  # noqa: PLC0415

    spec = load_spec(ds / "spec.toml")
    truth = read_ground_truth(ds / "ground_truth.json")
    poses = [(v.rvec, v.tvec) for v in truth.views]
    t0 = time.perf_counter()
    ours = bound_of_views(truth.camera, spec.target, poses, render=spec.render, lighting=spec.lighting,
                          sensor=spec.sensor, model=DEFAULT_MODEL, render_error=False)
    t1 = time.perf_counter()
    ind = edge_integral_bound(truth.camera, spec.target, poses, levels_of(spec), spec.sensor, DEFAULT_MODEL, side)
    t2 = time.perf_counter()
    print(f"bound: {t1 - t0:.1f} s (analytic pixel areas); independent edge-integral bound: {t2 - t1:.1f} s",
          file=sys.stderr)
    return ours, ind


def _scores(ds: Path, results: dict, observations: dict):
    from benchmarks.score import detection_errors, detection_summary, score_calibration  # noqa: PLC0415
    from calib.observations import read_observations  # noqa: PLC0415
    from calib.result import read_calibration  # noqa: PLC0415
    from scenes.truth import read_ground_truth  # noqa: PLC0415

    truth = read_ground_truth(ds / "ground_truth.json")
    det = {k: detection_summary(detection_errors(read_observations(p), truth)) for k, p in observations.items()}
    sc = {k: score_calibration(read_calibration(p), truth) for k, p in results.items()}
    return det, sc


def run(ds: Path, side: int) -> dict:
    """Every measurement on dataset ``ds`` (written already); returns the numbers the table prints."""
    work = ds / "acceptance"
    work.mkdir(exist_ok=True)
    ours, ind = _bounds(ds, side)
    obs = {d: work / f"obs_{d}.json" for d in ("sb", "refine")}
    t_det = {d: _cli("detect", str(ds), "--detector", d, "-o", str(p), "--quiet") for d, p in obs.items()}
    res = {"zhang on SB": work / "zhang_sb.json", "zhang on refine": work / "zhang_refine.json",
           "photometric_sharp": work / "photometric_sharp.json"}
    t_cal = {"zhang on SB": _cli("calibrate", str(obs["sb"]), "-o", str(res["zhang on SB"])),
             "zhang on refine": _cli("calibrate", str(obs["refine"]), "-o", str(res["zhang on refine"]))}
    t_cal["photometric_sharp"] = _cli("calibrate", str(ds), "--method", "photometric_sharp", "-o",
                                      str(res["photometric_sharp"]))
    det, sc = _scores(ds, res, {"SB": obs["sb"], "refine": obs["refine"]})
    return {"bound": ours, "independent": ind, "t_det": t_det, "t_cal": t_cal, "det": det, "scores": sc}


def table(m: dict) -> str:
    """The measurements as markdown tables."""
    b, i = m["bound"]["crlb_std"], m["independent"]["crlb_std"]
    lines = ["| bound (std) | " + " | ".join(PARAMS) + " | field RMS |", "| --- |" + " --- |" * (len(PARAMS) + 1)]
    lines.append("| `bound` (analytic pixel areas) | " + " | ".join(f"{b[p]:.4g}" for p in PARAMS)
                 + f" | {m['bound']['field_rms_px']:.4g} |")
    lines.append("| independent edge-integral | " + " | ".join(f"{i[p]:.4g}" for p in PARAMS)
                 + f" | {m['independent']['field_rms_px']:.4g} |")
    lines.append("| ratio (target 0.7-1.6) | " + " | ".join(f"{b[p] / i[p]:.3f}" for p in PARAMS)
                 + f" | {m['bound']['field_rms_px'] / m['independent']['field_rms_px']:.3f} |")
    lines += ["", "| corners | RMS vs truth (px) | bias u, v (px) | detect time (s) |", "| --- | --- | --- | --- |"]
    for name, key in (("SB", "sb"), ("refine", "refine")):
        d = m["det"][name]
        lines.append(f"| {name} | {d['det_rms_px']:.4f} | {d['det_bias_u_px']:+.4f}, {d['det_bias_v_px']:+.4f} | "
                     f"{m['t_det'][key]:.1f} |")
    lines.append(f"| refine / SB time | | | {m['t_det']['refine'] / m['t_det']['sb']:.2f} (refine includes SB) |")
    field = m["bound"]["field_rms_px"]
    lines += ["", "| calibration | field RMS vs truth (px) | aligned (px) | fx err | cx err | efficiency_field (1 draw) "
              "| time (s) |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, s in m["scores"].items():
        t = m["t_cal"][name] + (m["t_det"]["sb"] if name == "zhang on SB" else 0.0)
        t = t + (m["t_det"]["refine"] if name == "zhang on refine" else 0.0)
        lines.append(f"| {name} | {s['proj_rms_px']:.4f} | {s['proj_aligned_rms_px']:.4f} | {s['fx_err']:+.4f} | "
                     f"{s['cx_err']:+.4f} | {field ** 2 / s['proj_rms_px'] ** 2:.3g} | {t:.1f} |")
    lines.append("(times: detection + calibration for zhang; photometric_sharp: its own SB detection, "
                 "Zhang start and fit, target <= 300 s)")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--views", type=int, default=12)
    p.add_argument("--size", default="800x600")
    p.add_argument("--side", type=int, default=8, help="samples per pixel side of the renderer's edge pixels")
    p.add_argument("--seed", type=int, default=19)
    p.add_argument("--out", default=None, help="dataset folder to write (default: a temporary one)")
    args = p.parse_args(argv)
    from benchmarks.independent_render import render_independent  # noqa: PLC0415
    from scenes.spec import load_spec  # noqa: PLC0415

    w, h = (int(x) for x in args.size.lower().split("x"))
    spec = load_spec().with_overrides(views=args.views, size=(w, h), seed=args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        ds = Path(args.out) if args.out else Path(tmp) / "independent"
        t0 = time.perf_counter()
        render_independent(spec, ds, side=args.side, exr=False)
        print(f"independent render: {args.views} views {w}x{h}, {args.side}x{args.side} samples on edge pixels, "
              f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
        m = run(ds, args.side)
    print(table(m))
    ok = all(0.7 <= m["bound"]["crlb_std"][q] / m["independent"]["crlb_std"][q] <= 1.6 for q in PARAMS)
    print(f"\nbound within 0.7-1.6 of the independent one: {ok}; refine <= 0.03 px: "
          f"{m['det']['refine']['det_rms_px'] <= 0.03}; photometric <= 300 s: {m['t_cal']['photometric_sharp'] <= 300}; "
          f"photometric field closer than zhang on SB: "
          f"{m['scores']['photometric_sharp']['proj_rms_px'] < m['scores']['zhang on SB']['proj_rms_px']}")
    return 0 if math.isfinite(m["bound"]["field_rms_px"]) else 1


if __name__ == "__main__":
    sys.exit(main())
