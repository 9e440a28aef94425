"""The ``zhangbench`` command: one dispatcher, each subcommand in the package that owns it.

A subcommand module exposes ``configure(parser)`` and ``run(args) -> int``.
Errors of bad input (:class:`scenes.errors.InputError`, a missing file, an OS
error naming a file) are printed as one line and exit with status 2; set
``ZHANGBENCH_DEBUG=1`` for the traceback. That line (and "interrupted") is the
last one on stderr, on its own: progress bars are closed first
(:func:`_last_line`); warnings are one line each, printed above the bars
(:func:`_warning_printer`). SIGTERM is handled like Ctrl-C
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
import warnings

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
    "twin": ("benchmarks.twin.cli", "a digital twin of your own calibration: what limits its RMS"),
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


def _interrupted(command: str, exc: KeyboardInterrupt, program: bool) -> int:
    term = isinstance(exc, Terminated)
    _last_line(f"zhangbench {command}: {'terminated' if term else 'interrupted'}", program)
    return 143 if term else 130


def _close_progress_bars() -> None:
    """Close every live tqdm bar, so none is left mid-line or redrawn (by its finaliser) after the last line."""
    try:
        from tqdm import tqdm  # noqa: PLC0415 (only when a bar may exist: it is imported already then)
    except ImportError:
        return
    bars = sorted(getattr(tqdm, "_instances", ()), key=lambda b: -abs(getattr(b, "pos", 0)))  # inner ones first
    for bar in bars:
        try:
            bar.leave = True  # its last state and a newline: a bar that clears itself leaves the cursor mid-screen
            bar.close()
        except Exception:  # noqa: BLE001 (a broken bar must not hide the error)
            pass


def _last_line(text: str, program: bool) -> None:
    """Print ``text`` as the last line on stderr, on a line of its own.

    Every path that ends a command with an error or an interruption comes
    here: progress bars are closed first (each ends its own line), standard
    output is flushed so nothing of it comes after, the text is made one line
    (an exception's message may hold newlines), and, when this is the
    program (not a caller of :func:`main`), warnings are silenced from here
    on: one raised while the interpreter shuts down would otherwise follow it.
    """
    _close_progress_bars()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (e.g. | head): the error still goes to stderr
            pass
    print(" ".join(str(text).split()), file=sys.stderr, flush=True)
    if program:
        warnings.simplefilter("ignore")


def _warning_printer(command: str):
    """A :func:`warnings.showwarning` that prints one line, ``zhangbench COMMAND: warning: ...``, above any bar.

    Python's own format (file, line number, the source line) glued onto a
    half-drawn progress bar is what a user saw; tqdm's ``write`` clears the
    bars, prints the line and redraws them.
    """
    def show(message, category, filename, lineno, file=None, line=None):
        text = f"zhangbench {command}: warning: {' '.join(str(message).split())}"
        try:
            from tqdm import tqdm  # noqa: PLC0415
        except ImportError:
            print(text, file=sys.stderr, flush=True)
        else:
            tqdm.write(text, file=sys.stderr)

    return show


def _error(command: str, text: str, program: bool) -> int:
    _last_line(f"zhangbench {command}: error: {text}", program)
    return 2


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
    program = argv is None  # run as the zhangbench program (a caller of main() passes its argv)
    previous_show = warnings.showwarning
    warnings.showwarning = _warning_printer(args.command)
    try:
        return int(args._module.run(args) or 0)
    except (InputError, FileNotFoundError) as exc:
        if os.environ.get("ZHANGBENCH_DEBUG"):
            raise
        return _error(args.command, str(exc), program)
    except OSError as exc:  # the last resort: the writers and readers turn OS errors into InputError
        if os.environ.get("ZHANGBENCH_DEBUG") or not exc.filename:
            raise
        return _error(args.command, f"{exc.filename}: {exc.strerror or exc}", program)
    except KeyboardInterrupt as exc:
        return _interrupted(args.command, exc, program)
    except Exception as exc:  # noqa: BLE001 (re-raised unless an interruption caused it)
        # Dr.Jit re-raises an exception from inside a render (mi.render's custom op) as a RuntimeError
        # whose cause is the original, and a signal during a C extension's import surfaces as
        # "ImportError: initialization failed" caused by it: Ctrl-C or SIGTERM is still an interruption.
        cause = _interrupt_cause(exc)
        if cause is None:
            raise
        return _interrupted(args.command, cause, program)
    finally:
        warnings.showwarning = previous_show
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
