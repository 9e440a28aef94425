"""Calibrators and detectors from outside the repository: Python entry points and external programs.

Two ways in, for calibrators and for detectors alike.

Python entry points
    A package declares, in its ``pyproject.toml``::

        [project.entry-points."zhangbench.calibrators"]
        mycal = "mypkg.calib:calibrate"          # f(observations, model) -> CalibrationResult

        [project.entry-points."zhangbench.detectors"]
        mydet = "mypkg.corners:detect"           # f(image, target) -> (N, 2) ndarray or (uv, ids)

    and ``mycal`` / ``mydet`` are then accepted wherever a calibrator or
    detector name is (``--method``, ``--detector``, a study's lists). The
    calibrator's signature is the built-ins' (:data:`calib.calibrators.registry.METHODS`):
    it receives :class:`calib.observations.Observations` and the model flags
    (a dict of :data:`calib.result.DEFAULT_MODEL`) and returns a
    :class:`calib.result.CalibrationResult` (or the ``zhangbench.calibration/1``
    JSON object as a dict). The detector's is :func:`calib.detection.detect.detect_image`'s
    without the detector name: ``(image (H, W[, 3]) ndarray, target
    scenes.target.Chessboard)`` returning the image points, pixels, in the
    board's object-point order (or ``(uv (M, 2), ids (M,))`` for the corners
    it saw, ids indexing ``target.object_points()``); it raises
    :class:`calib.detection.detect.DetectionError` when the board is not in the image.

External programs (``cmd:``)
    ``cmd:PROGRAM ARGS...`` with placeholders, split with :func:`shlex.split`
    and run without a shell. Calibrators::

        cmd:python mycal.py {observations} {output}

    reads our observations JSON (``zhangbench.observations/1``) and writes our
    calibration JSON (``zhangbench.calibration/1``). Detectors::

        cmd:python mydet.py {image} {output} {cols} {rows}

    reads one image and writes a corners JSON (:data:`CORNERS_FORMAT`)::

        {"format": "zhangbench.corners/1", "image_points": [[u, v], ...]}

    ``image_points`` in pixels (:mod:`scenes.conventions`: integers at pixel
    centres), in the board's object-point order (x fastest, index
    ``r * cols + c``); with ``"ids": [i, ...]`` (indices into that order, one
    per point) for a partial board. A board that is not in the image is
    ``{"format": "zhangbench.corners/1", "found": false, "reason": "..."}``:
    that view is dropped, as with the built-in detectors.

    Placeholders: ``{observations}``, ``{output}`` (calibrators); ``{image}``,
    ``{output}``, ``{target}`` (a JSON file with the target object), ``{cols}``,
    ``{rows}``, ``{square}`` (detectors); ``{model}`` (a JSON file with the model flags,
    calibrators); ``{python}`` (this Python) for both. ``{output}`` is
    a path in a fresh temporary folder; the program must write it. The time
    limit is :data:`DEFAULT_TIMEOUT_S`, or ``cmd[timeout=SECONDS]:...``.

The calibrator side is :mod:`calib.calibrators.plugins`, the detector side
:mod:`calib.detection.plugins`; this module holds what they share.

A broken plug-in (it cannot be imported, exits non-zero, runs out of time,
writes no file or a wrong one, or puts NaN in it) raises :class:`PluginError`
with the reason, which a study records as that trial's failure.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.metadata
import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from scenes.errors import InputError
from calib.errors import PluginError  # noqa: F401 (defined with every error class)

CALIBRATOR_GROUP = "zhangbench.calibrators"
DETECTOR_GROUP = "zhangbench.detectors"
CORNERS_FORMAT = "zhangbench.corners/1"
#: Time limit of an external program, seconds (``cmd[timeout=S]:...`` sets another).
DEFAULT_TIMEOUT_S = 120.0
#: Lines of the program's stderr quoted in an error.
STDERR_LINES = 12
#: Characters of those lines quoted at most (the middle of a longer quote is cut, saying how much).
STDERR_CHARS = 1200
#: Bytes read from the end of the program's stderr (the rest is never held in memory).
STDERR_BYTES = 64 * 1024
#: Environment variable marking every process a plug-in run started (:func:`_kill_descendants`).
_RUN_TOKEN = "ZHANGBENCH_PLUGIN_RUN"

CALIBRATOR_PLACEHOLDERS = ("observations", "output", "model", "python")
DETECTOR_PLACEHOLDERS = ("image", "output", "target", "cols", "rows", "square", "python")

#: ``{name}``; other braces (a JSON argument, Python code) are left as they are.
_PLACEHOLDER = re.compile(r"\{([A-Za-z_]\w*)\}")
_CMD = re.compile(r"cmd(?:\[timeout=(?P<timeout>[0-9.eE+-]+)\])?:(?P<command>.*)", re.S)


# ----------------------------------------------------------------- entry points


def entry_points(group: str) -> dict[str, Any]:
    """``{name: EntryPoint}`` of an entry-point group (:data:`CALIBRATOR_GROUP`, :data:`DETECTOR_GROUP`)."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=group)}


def load_entry_point(group: str, name: str) -> Callable:
    """The callable an entry point names; a missing or broken one raises :class:`PluginError`."""
    eps = entry_points(group)
    if name not in eps:
        raise PluginError(f"no entry point {name!r} in group {group!r}")
    ep = eps[name]
    try:
        obj = ep.load()
    except Exception as exc:  # noqa: BLE001 (any import failure of a user's package is a plug-in error)
        raise PluginError(f"entry point {name!r} ({ep.value}) cannot be loaded: {type(exc).__name__}: {exc}") from None
    if not callable(obj):
        raise PluginError(f"entry point {name!r} ({ep.value}) is not callable")
    return obj


# -------------------------------------------------------------------- commands


def is_command(name: str) -> bool:
    """Whether ``name`` is a ``cmd:`` external program."""
    return isinstance(name, str) and (name.startswith("cmd:") or name.startswith("cmd["))


def parse_command(name: str, placeholders: tuple[str, ...], required: tuple[str, ...]) -> tuple[list[str], float]:
    """Split ``cmd[timeout=S]:PROGRAM ARGS`` into an argument list (placeholders still in it) and a time limit.

    Raises
    ------
    PluginError
        Empty command, unbalanced quotes, an unknown or missing placeholder, a bad time limit.
    """
    m = _CMD.fullmatch(name)
    if m is None:
        raise PluginError(f"{short_name(name)!r} is not an external program (expected cmd:'PROGRAM ARGS')")
    timeout = DEFAULT_TIMEOUT_S
    if m.group("timeout") is not None:
        try:
            timeout = float(m.group("timeout"))
        except ValueError:
            timeout = math.nan
        if not math.isfinite(timeout) or timeout <= 0:
            raise PluginError(f"{short_name(name)!r}: timeout must be a positive number of seconds, got {m.group('timeout')!r}")
    try:
        argv = shlex.split(m.group("command"))
    except ValueError as exc:
        raise PluginError(f"{short_name(name)!r}: cannot split the command line ({exc})") from None
    if not argv:
        raise PluginError(f"{short_name(name)!r}: empty command")
    used = set()
    for arg in argv:
        for field in _PLACEHOLDER.findall(arg):
            if field not in placeholders:
                raise PluginError(f"{short_name(name)!r}: unknown placeholder {{{field}}} (known: {', '.join('{' + p + '}' for p in placeholders)})")
            used.add(field)
    missing = [p for p in required if p not in used]
    if missing:
        raise PluginError(f"{short_name(name)!r}: the command must contain {', '.join('{' + p + '}' for p in missing)}")
    return argv, timeout


def _substitute(argv: list[str], values: dict[str, str]) -> list[str]:
    return [_PLACEHOLDER.sub(lambda m: values[m.group(1)], a) for a in argv]


def _stderr_tail(text: str, skipped: int = 0) -> str:
    """The end of a program's stderr for a message: its last :data:`STDERR_LINES` lines on one line.

    At most :data:`STDERR_CHARS` characters are quoted, the end kept (where
    a traceback ends with the error); a cut says how much it left out, so a
    10 MB line stays a readable error and still says there was more.
    ``skipped`` is how much of the start of ``text`` was never read
    (:func:`_read_tail`; bytes, counted as characters).
    """
    lines = [ln.strip() for ln in (text or "").strip().splitlines() if ln.strip()]
    if not lines:
        return "(no stderr)"
    quoted = lines[-STDERR_LINES:]
    tail = " | ".join(quoted)
    omitted = skipped if len(quoted) == len(lines) else 0  # the unread part belongs to the first line
    if len(tail) > STDERR_CHARS:
        omitted += len(tail) - STDERR_CHARS
        tail = tail[-STDERR_CHARS:]
    return f"stderr: [... {omitted:,} characters cut] {tail}" if omitted else f"stderr: {tail}"


def _read_tail(f, limit: int) -> tuple[str, int]:
    """The last ``limit`` bytes of the open binary file ``f`` as text, and how many bytes before them were skipped."""
    size = f.seek(0, os.SEEK_END)
    f.seek(max(0, size - limit))
    return f.read().decode("utf-8", errors="replace"), max(0, size - limit)


def short_name(name: str, width: int = 72) -> str:
    """``name`` cut to ``width`` characters for messages (a cmd: line can be long)."""
    name = " ".join(name.split())
    return name if len(name) <= width else name[: width - 3] + "..."


def run_command(name: str, argv: list[str], timeout_s: float, output: Path) -> Any:
    """Run an external program (no shell) and read the JSON it wrote to ``output``.

    The program runs in its own session with its stderr in an anonymous file,
    never a pipe: the time limit bounds the wait for the program itself, and a
    child it leaves behind holding the file open (even one that escaped into a
    session of its own with ``setsid``) cannot keep the command waiting. When
    the program ends or its time is up, its whole process group is killed, and
    so is every process carrying this run's token in its environment
    (:func:`_kill_descendants`), which is how an escaped child is found.

    Raises
    ------
    PluginError
        The program cannot be started, exits non-zero or is killed, exceeds
        ``timeout_s``, writes nothing or no valid JSON; the message quotes the
        end of its stderr, cut (:func:`_stderr_tail`).
    """
    token = f"{os.getpid()}-{os.urandom(8).hex()}"
    env = {**os.environ, _RUN_TOKEN: token}
    with tempfile.TemporaryFile() as err_file:
        try:
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err_file,
                                    env=env, start_new_session=True)
        except FileNotFoundError:
            raise PluginError(f"{name}: program not found: {argv[0]!r}") from None
        except PermissionError:
            raise PluginError(f"{name}: program is not executable: {argv[0]!r}") from None
        except OSError as exc:  # E2BIG (argument list too long), ENOEXEC (not a program) ...
            raise PluginError(f"{name}: cannot start {argv[0]!r}: {exc.strerror or exc}") from None
        try:
            timed_out = not _wait_unreaped(proc.pid, timeout_s)
        finally:  # also on Ctrl-C: nothing the program started outlives the command
            _kill_descendants(proc, token)
        err, skipped = _read_tail(err_file, STDERR_BYTES)
    if timed_out:
        raise PluginError(f"{name}: timed out after {timeout_s:g} s (killed); {_stderr_tail(err, skipped)}")
    if proc.returncode != 0:
        how = f"killed by signal {-proc.returncode}" if proc.returncode < 0 else f"exit status {proc.returncode}"
        raise PluginError(f"{name}: failed ({how}); {_stderr_tail(err, skipped)}")
    if not output.is_file():
        raise PluginError(f"{name}: exited 0 but wrote no output file ({{output}}); {_stderr_tail(err, skipped)}")
    return read_output_json(output, name)


def read_output_json(path: Path, name: str) -> Any:
    """The JSON object a plug-in wrote to ``path``; anything unreadable raises :class:`PluginError` with the reason.

    Python's own limits are reasons like any other: an integer of more than
    4,300 digits (ValueError) and nesting deeper than the interpreter's stack
    (RecursionError).
    """
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError, so is the digit limit
        raise PluginError(f"{name}: the output file is not valid JSON ({_cut(str(exc))})") from None
    except RecursionError:
        raise PluginError(f"{name}: the output file is not valid JSON (nested too deeply to read)") from None
    except OSError as exc:
        raise PluginError(f"{name}: cannot read the output file: {exc.strerror or exc}") from None


def _cut(text: str, width: int = 200) -> str:
    return text if len(text) <= width else text[:width] + f" [... {len(text) - width:,} characters cut]"


def _wait_unreaped(pid: int, timeout_s: float) -> bool:
    """Wait up to ``timeout_s`` for the child ``pid`` to end, leaving it a zombie; whether it ended.

    Not reaping keeps its process-group id from being reused by another
    program before :func:`_kill_descendants` signals the group.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        if os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None:
            return True
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        time.sleep(min(0.02, left))


def _kill_descendants(proc: subprocess.Popen, token: str) -> None:
    """SIGKILL ``proc``'s process group and every process whose environment carries ``token``; reap ``proc``.

    A child that called ``setsid`` left the group, but not the environment it
    inherited; ``/proc/PID/environ`` is readable for our own processes (Linux).
    """
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    needle = f"{_RUN_TOKEN}={token}".encode()
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            if needle in (entry / "environ").read_bytes().split(b"\0"):
                os.kill(int(entry.name), signal.SIGKILL)
        except (OSError, ValueError):  # gone, not ours, or not a process
            continue
    proc.wait()
