"""``zhangbench export RESULT.json --to opencv|ros|mrcal|colmap|kalibr [-o FILE] [--drop-skew]``.

Writes the calibration in the file format another tool reads
(:mod:`calib.formats`): to ``-o FILE`` through the atomic writer, or to
standard output without ``-o`` (or with ``-o -``). ``-o`` is checked before
anything is read (:func:`scenes.io.output_target`): a folder, a FIFO, a
device, a socket or the result itself is refused.
"""

from __future__ import annotations

import argparse
import sys

from calib.formats import FORMATS
from calib.formats import export_text, read_calibration_any
from scenes.io import STDOUT, atomic_write_text, check_output_file


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("result", help="calibration result (zhangbench.calibration/1 JSON, or any format export reads)")
    parser.add_argument("--to", required=True, choices=sorted(FORMATS), help="the format to write")
    parser.add_argument("-o", "--output", metavar="FILE", default="-", help="write here (default, or '-': standard output)")
    parser.add_argument("--drop-skew", action="store_true",
                        help="export a calibration with a non-zero skew without it (no format has a skew term)")
    parser.add_argument("--camera-name", default="camera", help="camera name for ROS (camera_name) and Kalibr (rostopic)")


def run(args: argparse.Namespace) -> int:
    # Before the work: a folder, a FIFO (it would block with no reader), a device, a name too long, or
    # the result itself is refused here, by the check every writer uses.
    check_output_file(args.output, "-o", inputs=[args.result])
    result = read_calibration_any(args.result)
    text = export_text(result, args.to, drop_skew=args.drop_skew, camera_name=args.camera_name, where=args.result)
    if args.output == STDOUT:
        sys.stdout.write(text)
        sys.stdout.flush()
    else:
        atomic_write_text(args.output, text)
        print(f"wrote {args.output} ({args.to})", file=sys.stderr)
    return 0
