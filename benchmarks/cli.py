"""The ``zhangbench`` command: one dispatcher, each subcommand in the package that owns it.

A subcommand module exposes ``configure(parser)`` and ``run(args) -> int``.
Errors of bad input (:class:`scenes.errors.InputError`, a missing file) are
printed as one line and exit with status 2; set ``ZHANGBENCH_DEBUG=1`` for
the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from scenes.errors import InputError

#: subcommand -> (module, one-line help)
COMMANDS = {
    "render": ("renderer.cli", "render a dataset (images + ground truth) from a TOML spec"),
    "detect": ("calib.detect_cli", "detect corners in a dataset's images, write observations"),
    "calibrate": ("calib.cli", "calibrate from observations (or a folder of images)"),
    "score": ("benchmarks.score_cli", "score calibration results against a dataset's truth"),
    "study": ("benchmarks.study_cli", "run a study: factors x seeded trials -> results/"),
    "regress": ("benchmarks.regress", "rerun the baseline study, fail on accuracy regressions"),
    "bound": ("benchmarks.bound", "the Cramér–Rao bound of a dataset (renders its image Jacobians)"),
    "demo": ("benchmarks.demo", "render, detect, calibrate with every calibrator, compare"),
}


def build_parser(available: dict[str, object]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="zhangbench",
        description="A synthetic benchmark for camera calibration: render, detect, calibrate, score, study.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, module in available.items():
        p = sub.add_parser(name, help=COMMANDS[name][1], description=COMMANDS[name][1])
        module.configure(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    available = {}
    for name, (modname, _) in COMMANDS.items():
        try:
            available[name] = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name != modname:
                raise
    parser = build_parser(available)
    args = parser.parse_args(argv)
    try:
        return int(args._module.run(args) or 0)
    except (InputError, FileNotFoundError) as exc:
        if os.environ.get("ZHANGBENCH_DEBUG"):
            raise
        print(f"zhangbench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"zhangbench {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
