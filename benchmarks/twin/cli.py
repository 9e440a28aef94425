"""``zhangbench twin IMAGES/ --board 9x6:0.025 [model flags] [--detector sb|classic|refine|...] -o TWIN/``.

Calibrates a folder of real images, measures their levels, noise, edge blur,
light falloff and JPEG quality (:mod:`benchmarks.twin.measure`), renders the
same camera at the same poses with those measurements (``TWIN/`` is an
ordinary dataset), detects and calibrates it the same way, and reports what
the twin explains of the real RMS, source by source, and what it does not.
"""

from __future__ import annotations

import argparse

from pathlib import Path

from benchmarks.twin.lens import describe as describe_lens
from benchmarks.twin.motion import NAME as MOTION, describe as describe_motion
from benchmarks.twin.run import run_twin
from calib.cli import add_detector_flag, add_model_flags, model_from_args, parse_board
from scenes.errors import InputError


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", help="folder of your calibration images")
    parser.add_argument("--board", required=True, metavar="COLSxROWS:SQUARE_M", help="inner corners and square size, e.g. 9x6:0.025")
    add_model_flags(parser)
    add_detector_flag(parser)
    parser.add_argument("--spp", type=int, default=16, help="samples per pixel of the twins' renders (a perfect square; default 16)")
    parser.add_argument("-o", "--output", required=True, metavar="TWIN/",
                        help="output folder (created; replaced only when it is a twin folder of ours with nothing else in it)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def format_report(r: dict) -> str:
    """The report for standard output."""
    lines = [f"real RMS {r['real_rms_px']:.4f} px, twin RMS {r['twin_rms_px']:.4f} px, "
             f"unexplained {r['unexplained_rms_px']:.4f} px"]
    for d in r["dropped_views"]:
        lines.append(f"  dropped view {d['name']}: {d['reason']}")
    m = r["measured"]["median"]
    lines.append("measured (medians over the views):")
    lines.append(f"  black {m['black_code']:.1f}, white {m['white_code']:.1f} (codes); noise std at white "
                 f"{m['noise_std_white_code']:.2f} codes; PSF sigma centre {m['psf_centre_px']:.2f} px, corner "
                 f"{m['psf_corner_px']:.2f} px; vignetting a2 {m['vignetting'][0]:+.3f} a4 {m['vignetting'][1]:+.3f}; "
                 f"JPEG quality {m['jpeg_quality'] if m['jpeg_quality'] else 'none (not JPEG)'}")
    lines.append("budget (sources added one at a time):")
    for b in r["budget"]:
        lines.append(f"  {b['source']:<38} {b['rms_px']:.4f} px" if b["rms_px"] is not None else f"  {b['source']:<38} failed: {b['error']}")
    lines.append(f"{'parameter':>9} {'real':>14} {'+-':>10} {'twin':>14} {'+-':>10}")
    for k in r["parameters"]["real"]:
        a, t = r["parameters"]["real"][k], r["parameters"]["twin"][k]
        sd = lambda x: f"{x:10.4g}" if x is not None else f"{'fixed':>10}"  # noqa: E731
        lines.append(f"{k:>9} {a['value']:14.6g} {sd(a['std'])} {t['value']:14.6g} {sd(t['std'])}")
    for h in r["hypotheses"]:
        if h["tested"] and h["name"] == "detector":
            lines.append(f"hypothesis {h['name']}: twin detection error {h['twin_detection_rms_px']:.4f} px RMS")
        elif h["tested"] and h["name"] == "board warp":
            tw = f"{h['twin_rms_px']:.4f} px" if h["twin_rms_px"] is not None else "failed"
            lines.append(f"hypothesis board warp: fitted bow {1e3 * h['fitted_warp_m'][0]:+.3f}, {1e3 * h['fitted_warp_m'][1]:+.3f} mm; "
                         f"real RMS with it {h['real_rms_with_warp_px']:.4f} px ({100 * h['real_rms_drop_fraction']:.1f} % lower); "
                         f"a twin of that bowed board calibrated as flat: {tw}")
        elif h["tested"] and h["name"] == "richer lens model":
            lines.append(f"hypothesis richer lens model: {describe_lens(h).split(': ', 1)[1]}")
        elif h["tested"] and h["name"] == MOTION:
            lines.append(f"hypothesis {MOTION}: {describe_motion(h)}; real RMS with it {h['real_rms_with_motion_px']:.4f} px"
                         + (f" (its twin failed: {h['error']})" if h.get("error") else ""))
        else:
            lines.append(f"hypothesis {h['name']}: not tested ({h['why']})")
    p = r["twin_projection_error_px"]
    lines.append(f"twin projection error against its truth: RMS {p['rms']:.3f} px, max {p['max']:.3f} px "
                 f"(reported std {p['reported_std_twin_px']:.3f} px; the real calibration's {p['reported_std_real_px']:.3f} px)")
    lines.append(f"verdict: {r['verdict']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    board = parse_board(args.board)
    images = Path(args.images)
    if not images.is_dir():
        raise InputError(f"{images} is not a folder of images")
    root = int(round(args.spp ** 0.5))
    if args.spp < 1 or root * root != args.spp:
        raise InputError(f"--spp must be a perfect square (the stratified sampler), got {args.spp}")
    report = run_twin(images, board, model_from_args(args), args.detector, Path(args.output), spp=args.spp,
                      progress=not args.quiet)
    print(format_report(report))
    print(f"wrote {args.output} (twin dataset, twin_report.json)")
    return 0



