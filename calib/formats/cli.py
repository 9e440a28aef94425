"""``zhangbench export RESULT.json --to opencv|ros|mrcal|colmap|kalibr [-o FILE] [--drop-skew]``.

Writes the calibration in the file format another tool reads
(:mod:`calib.formats`): to ``-o FILE`` through the atomic writer, or to
standard output without ``-o`` (or with ``-o -``).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import stat
import sys

from calib.formats import FORMATS
from calib.formats import export_text, read_calibration_any
from scenes.errors import InputError
from scenes.io import atomic_write_text


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("result", help="calibration result (zhangbench.calibration/1 JSON, or any format export reads)")
    parser.add_argument("--to", required=True, choices=sorted(FORMATS), help="the format to write")
    parser.add_argument("-o", "--output", metavar="FILE", default="-", help="write here (default, or '-': standard output)")
    parser.add_argument("--drop-skew", action="store_true",
                        help="export a calibration with a non-zero skew without it (no format has a skew term)")
    parser.add_argument("--camera-name", default="camera", help="camera name for ROS (camera_name) and Kalibr (rostopic)")


def run(args: argparse.Namespace) -> int:
    result = read_calibration_any(args.result)
    text = export_text(result, args.to, drop_skew=args.drop_skew, camera_name=args.camera_name, where=args.result)
    if args.output == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
    else:
        write_output(args.output, text)
        print(f"wrote {args.output} ({args.to})", file=sys.stderr)
    return 0


def write_output(path: str, text: str) -> None:
    """Write ``text`` to ``path``: atomically for a regular file (or a new one), in place for a FIFO or device.

    Never renames over something that is not a regular file (a FIFO, a device,
    a folder); a symlink is followed and its target replaced.
    """
    target = Path(path)
    try:
        mode = os.stat(target).st_mode
    except FileNotFoundError:
        mode = None
    if mode is not None and stat.S_ISDIR(mode):
        raise InputError(f"-o {path}: is a folder; give a file name")
    if mode is not None and (stat.S_ISFIFO(mode) or stat.S_ISCHR(mode)):
        with open(target, "w", encoding="utf-8") as f:
            f.write(text)
        return
    if mode is not None and not stat.S_ISREG(mode):
        raise InputError(f"-o {path}: not a regular file, a FIFO or a character device; refusing to replace it")
    atomic_write_text(target.resolve() if target.is_symlink() else target, text)
