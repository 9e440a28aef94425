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


def _stderr_tail(text: str) -> str:
    lines = [ln for ln in (text or "").strip().splitlines() if ln.strip()]
    if not lines:
        return "(no stderr)"
    tail = lines[-STDERR_LINES:]
    return "stderr: " + " | ".join(tail)


def short_name(name: str, width: int = 72) -> str:
    """``name`` cut to ``width`` characters for messages (a cmd: line can be long)."""
    name = " ".join(name.split())
    return name if len(name) <= width else name[: width - 3] + "..."


def run_command(name: str, argv: list[str], timeout_s: float, output: Path) -> Any:
    """Run an external program (no shell) and read the JSON it wrote to ``output``.

    Raises
    ------
    PluginError
        The program is not found, exits non-zero or is killed, exceeds
        ``timeout_s``, writes nothing or no valid JSON; the message quotes the
        end of its stderr.
    """
    try:
        # Its own session, so a time-out kills whatever the program started too.
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, errors="replace", start_new_session=True)
    except FileNotFoundError:
        raise PluginError(f"{name}: program not found: {argv[0]!r}") from None
    except PermissionError:
        raise PluginError(f"{name}: program is not executable: {argv[0]!r}") from None
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        _, err = proc.communicate()
        raise PluginError(f"{name}: timed out after {timeout_s:g} s (killed); {_stderr_tail(err)}") from None
    except BaseException:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
        raise
    if proc.returncode != 0:
        how = f"killed by signal {-proc.returncode}" if proc.returncode < 0 else f"exit status {proc.returncode}"
        raise PluginError(f"{name}: failed ({how}); {_stderr_tail(err)}")
    if not output.is_file():
        raise PluginError(f"{name}: exited 0 but wrote no output file ({{output}}); {_stderr_tail(err)}")
    try:
        return json.loads(output.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PluginError(f"{name}: the output file is not valid JSON ({exc})") from None
