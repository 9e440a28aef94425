"""The ``zhangbench`` command: one dispatcher, each subcommand in the package that owns it.

A subcommand module exposes ``configure(parser)`` and ``run(args) -> int``.
Errors of bad input (:class:`scenes.errors.InputError`, a missing file, an OS
error naming a file) are printed as one line and exit with status 2; set
``ZHANGBENCH_DEBUG=1`` for the traceback. SIGTERM is handled like Ctrl-C
(SIGINT): it raises :class:`Terminated` (a ``KeyboardInterrupt``) where the
program is, so staging folders and temporary files are cleaned up on the way
out; exit status 130 for SIGINT, 143 for SIGTERM.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading

from scenes.errors import InputError

#: subcommand -> (module, one-line help)
COMMANDS = {
    "render": ("renderer.cli", "render a dataset (images + ground truth) from a TOML spec"),
    "detect": ("calib.detection.cli", "detect corners in a dataset's images, write observations"),
    "calibrate": ("calib.cli", "calibrate from observations (or a folder of images)"),
    "uncertainty": ("calib.uncertainty.cli", "projection uncertainty of a calibration over the image (heat map)"),
    "score": ("benchmarks.score_cli", "score calibration results against a dataset's truth"),
    "export": ("calib.formats.cli", "write a calibration for OpenCV, ROS, mrcal, COLMAP or Kalibr"),
    "study": ("benchmarks.study_cli", "run a study: factors x seeded trials -> results/"),
    "regress": ("benchmarks.regress", "rerun the baseline study, fail on accuracy regressions"),
    "bound": ("benchmarks.bound", "the Cramér–Rao bound of a dataset (renders its image Jacobians)"),
    "demo": ("benchmarks.demo", "render, detect, calibrate with every calibrator, compare"),
    "explain": ("benchmarks.lessons.cli", "Zhang's method stage by stage on your numbers; the degeneracy gallery"),
}


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is so that it cleans up as for Ctrl-C."""


def _on_sigterm(signum, frame):
    raise Terminated()


def _interrupt_cause(exc: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt (or :class:`Terminated`) in ``exc``'s chain of causes, if any."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def _interrupted(command: str, exc: KeyboardInterrupt) -> int:
    term = isinstance(exc, Terminated)
    print(f"zhangbench {command}: {'terminated' if term else 'interrupted'}", file=sys.stderr)
    return 143 if term else 130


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
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return int(args._module.run(args) or 0)
    except (InputError, FileNotFoundError) as exc:
        if os.environ.get("ZHANGBENCH_DEBUG"):
            raise
        print(f"zhangbench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the last resort: the writers and readers turn OS errors into InputError
        if os.environ.get("ZHANGBENCH_DEBUG") or not exc.filename:
            raise
        print(f"zhangbench {args.command}: error: {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        return _interrupted(args.command, exc)
    except Exception as exc:
        # Dr.Jit re-raises an exception from inside a render (mi.render's custom op) as a RuntimeError
        # whose cause is the original, and an extension module interrupted while it initialises raises
        # ImportError from it: Ctrl-C or SIGTERM caught in such a chain is still an interruption.
        cause = _interrupt_cause(exc)
        if cause is None:
            raise
        return _interrupted(args.command, cause)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
