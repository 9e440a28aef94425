"""The calibrator side of plug-ins: entry-point calibrators and ``cmd:`` calibrator programs.

How a plug-in is declared, the placeholders and how it fails: :mod:`calib.plugins`
(the machinery both sides share: entry points, running a program, :class:`PluginError`).
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from calib.errors import CalibrationFileError, PluginError
from calib.observations import write_observations
from calib.plugins import (CALIBRATOR_GROUP, CALIBRATOR_PLACEHOLDERS, _cut, _substitute, entry_points, is_command,
                           load_entry_point, parse_command, run_command, short_name)
from calib.result import CalibrationResult
from scenes.errors import InputError


# ------------------------------------------------------------------ validation


def check_result(result: Any, name: str, n_views: int | None = None):
    """A :class:`CalibrationResult` from whatever a plug-in returned, checked for finiteness.

    Raises
    ------
    PluginError
        Not a result (or its JSON), a field missing or not finite (NaN, inf).
    """
    if isinstance(result, dict):
        try:
            result = CalibrationResult.from_json(_no_nan_constants(result, name), where=f"{name}: output")
        except CalibrationFileError as exc:
            raise PluginError(str(exc)) from None
        except (ValueError, TypeError, OverflowError, KeyError, IndexError, AttributeError, RecursionError) as exc:
            # The reader names the field when it knows it; whatever else it trips over is still this output's fault.
            raise PluginError(f"{name}: output is not a valid calibration ({type(exc).__name__}: {_cut(str(exc))})") from None
    if not isinstance(result, CalibrationResult):
        raise PluginError(f"{name}: returned {type(result).__name__}, expected a CalibrationResult (or its JSON)")
    try:
        rms = float(result.rms)
    except (TypeError, ValueError, OverflowError):
        raise PluginError(f"{name}: rms_px is not a number ({_cut(repr(result.rms))})") from None
    if not math.isfinite(rms):
        raise PluginError(f"{name}: rms_px is not finite ({result.rms})")
    for i, (r, t) in enumerate(zip(result.rvecs, result.tvecs)):
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
            raise PluginError(f"{name}: view {i} ({result.view_names[i]!r}): rvec/tvec not finite")
    if n_views is not None and len(result.view_names) != n_views:
        raise PluginError(f"{name}: returned {len(result.view_names)} views, the observations have {n_views}")
    return result


def _named(result, method: str):
    """``result`` under the name it was called by (scores and agreements key on it); its own name goes to ``message``."""
    if result.method != method:
        result.message = f"[{result.method}] {result.message}".strip()
        result.method = method
    return result


def _no_nan_constants(obj: Any, name: str) -> Any:
    """``obj`` unchanged; raises when a number in it is NaN or infinite (JSON's ``NaN`` extension)."""
    def walk(x, path):
        if isinstance(x, float) and not math.isfinite(x):
            raise PluginError(f"{name}: output field {path} is {x} (not a finite number)")
        if isinstance(x, dict):
            for k, v in x.items():
                walk(v, f"{path}.{k}" if path else str(k))
        elif isinstance(x, list):
            for i, v in enumerate(x):
                walk(v, f"{path}[{i}]")
    walk(obj, "")
    return obj


# ----------------------------------------------------------------- calibrators


def calibrator_names() -> list[str]:
    """Names of the calibrators installed as entry points."""
    try:
        return sorted(entry_points(CALIBRATOR_GROUP))
    except Exception:  # noqa: BLE001 (broken metadata must not break the built-ins)
        return []


def is_external_calibrator(method: str) -> bool:
    return is_command(method) or method in calibrator_names()


def calibrate_external(method: str, observations, model: dict):
    """Calibrate with an entry-point calibrator or a ``cmd:`` program.

    Parameters
    ----------
    method : str
        An entry-point name of :data:`CALIBRATOR_GROUP`, or ``cmd:...``.
    observations : calib.observations.Observations
    model : dict
        Complete model flags (:func:`calib.calibrators.registry.check_model`).

    Returns
    -------
    CalibrationResult
        Checked by :func:`check_result`; its ``method`` is ``method`` (the
        plug-in's own name, if another, starts ``message``).
    """
    if is_command(method):
        return _calibrate_command(method, observations, model)
    fn = load_entry_point(CALIBRATOR_GROUP, method)
    try:
        result = fn(observations, dict(model))
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise PluginError(f"calibrator {method!r} raised {type(exc).__name__}: {exc}") from None
    return _named(check_result(result, f"calibrator {method!r}", len(observations.views)), method)


def _calibrate_command(method: str, observations, model: dict):
    argv, timeout = parse_command(method, CALIBRATOR_PLACEHOLDERS, ("observations", "output"))
    with tempfile.TemporaryDirectory(prefix="zhangbench-cmd-") as tmp:
        tmp = Path(tmp)
        obs_path = write_observations(tmp / "observations.json", observations)
        model_path = tmp / "model.json"
        model_path.write_text(json.dumps(dict(model)), encoding="utf-8")
        out = tmp / "calibration.json"
        values = {"observations": str(obs_path), "output": str(out), "model": str(model_path), "python": sys.executable}
        obj = run_command(short_name(method), _substitute(argv, values), timeout, out)
    return _named(check_result(obj, short_name(method), len(observations.views)), method)
