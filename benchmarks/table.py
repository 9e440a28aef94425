"""The comparison table printed by ``zhangbench score`` and ``zhangbench demo``.

One column per calibrator (plus the truth), one row per parameter or score;
plain text, fixed width.
"""

from __future__ import annotations

import math

from benchmarks.metrics import metric
from scenes.conventions import DIST_NAMES

PARAM_ROWS = [("fx", "fx [px]"), ("fy", "fy [px]"), ("cx", "cx [px]"), ("cy", "cy [px]"), ("skew", "skew [px]")] + [
    (d, d) for d in DIST_NAMES
]
#: The score rows: (metric, row text[, unit shown]); the unit is the metric's (:mod:`benchmarks.metrics`)
#: unless another is given, which the value is converted to (:data:`_CONVERT`).
_SCORE_ROWS = [
    ("proj_rms_px", "projection error RMS"),
    ("proj_max_px", "projection error max"),
    ("proj_aligned_rms_px", "  frame rotation removed"),
    ("proj_meanpcam_rms_px", "  board-fixed points, infinity"),
    ("proj_std_px", "  predicted (covariance)"),
    ("rms_reported_px", "reported RMS"),
    ("rms_true_px", "RMS to true corners"),
    ("rot_err_deg", "rotation error RMS"),
    ("trans_err_m", "translation error RMS", "mm"),
    ("views_matched", "views"),
]
_CONVERT = {("m", "mm"): 1000.0}


def _score_rows(rows=None) -> list[tuple[str, str, float]]:
    """``(metric, label with unit, scale)`` of every score row (of ``rows``, default :data:`_SCORE_ROWS`)."""
    out = []
    for name, text, *shown in _SCORE_ROWS if rows is None else rows:
        unit = metric(name).unit
        show = shown[0] if shown else unit
        scale = 1.0 if show == unit else _CONVERT[(unit, show)]
        out.append((name, f"{text} [{show}]" if show else text, scale))
    return out


SCORE_ROWS = _score_rows()
#: Rows of the board's error, shown when a result fitted the board (``--board-warp``; benchmarks.score.board_scores).
BOARD_ROWS = _score_rows([
    ("board_warp_x_m", "board warp x", "mm"),
    ("board_warp_x_err_m", "  error", "mm"),
    ("board_warp_x_z", "  error / reported std"),
    ("board_warp_y_m", "board warp y", "mm"),
    ("board_warp_y_err_m", "  error", "mm"),
    ("board_warp_y_z", "  error / reported std"),
])


def _num(v, digits: int = 6) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    if isinstance(v, int):
        return str(v)
    a = abs(v)
    if a != 0 and (a < 1e-3 or a >= 1e5):
        return f"{v:.{digits - 2}e}"
    return f"{v:.{digits}g}" if a >= 1 else f"{v:.{digits - 1}f}".rstrip("0").rstrip(".") or "0"


def param_rows(truth_camera, cameras) -> list[tuple[str, str]]:
    """The parameter rows: :data:`PARAM_ROWS` for brown_conrady; the lens table's names of every camera's model otherwise."""
    if truth_camera.model == "brown_conrady" and all(c.model == "brown_conrady" for c in cameras):
        return PARAM_ROWS
    names = list(dict.fromkeys(n for cam in [truth_camera, *cameras] for n in cam.param_names))
    return [(n, f"{n} [px]" if n in ("fx", "fy", "cx", "cy", "skew") else n) for n in names]


def _value(camera, key: str) -> str:
    """A camera's parameter by name, '-' when its lens model has no such parameter."""
    names = camera.param_names
    return _num(camera.to_vector()[names.index(key)]) if key in names else "-"


def comparison_table(truth_camera, columns: list[dict], detection: dict | None = None, agreement: dict | None = None,
                     bound: dict | None = None) -> str:
    """Text table of every calibrator against the truth.

    Parameters
    ----------
    truth_camera : Camera
    columns : list of dict
        Per calibrator: ``{"method", "status" ("ok" | "failed" | "unavailable"),
        "error", "camera" (Camera, when ok), "scores" (benchmarks.score.score_calibration)}``.
    detection : dict, optional
        :func:`benchmarks.score.detection_summary` of the observations used.
    agreement : dict, optional
        ``{(a, b): rms_px}`` from :func:`benchmarks.score.agreement`.
    bound : dict, optional
        A ``zhangbench.bound/1`` object: a ``crlb_std`` column beside the truth
        (the projection-error row gets ``field_rms_px``).
    """
    names = ["truth"] + (["crlb_std"] if bound else []) + [c["method"] for c in columns]
    width = max(12, *(len(n) + 2 for n in names))
    label_w = 31
    lines = [f"{'':{label_w}s}" + "".join(f"{n:>{width}s}" for n in names)]
    lines.append("-" * len(lines[0]))
    for key, label in param_rows(truth_camera, [c["camera"] for c in columns if c["status"] == "ok"]):
        cells = [_value(truth_camera, key)] + ([_num(bound["crlb_std"].get(key), 3)] if bound else [])
        for c in columns:
            if c["status"] != "ok":
                cells.append(c["status"])
                continue
            cells.append(_value(c["camera"], key))
        lines.append(f"{label:{label_w}s}" + "".join(f"{x:>{width}s}" for x in cells))
    lines.append("")
    board = [r for r in BOARD_ROWS if any(c["status"] == "ok" and r[0] in c["scores"] for c in columns)]
    for key, label, scale in SCORE_ROWS + board:
        cells = ["0" if key not in ("views_matched", "board_warp_x_m", "board_warp_y_m") else "-"]
        if bound:
            cells.append(_num(bound["field_rms_px"], 3) if key == "proj_rms_px" else "")
        for c in columns:
            if c["status"] != "ok":
                cells.append(c["status"])
                continue
            v = c["scores"].get(key)
            cells.append("-" if v is None else _num(v * scale if isinstance(v, float) else v, 4))
        lines.append(f"{label:{label_w}s}" + "".join(f"{x:>{width}s}" for x in cells))
    notes = [f"{c['method']}: {c['status']}: {c['error']}" for c in columns if c["status"] != "ok"]
    if detection:
        lines.append("")
        lines.append(
            f"detection error: bias ({_num(detection['det_bias_u_px'], 3)}, {_num(detection['det_bias_v_px'], 3)}) px, "
            f"RMS {_num(detection['det_rms_px'], 4)} px over {detection['det_points']} corners"
        )
    if agreement:
        lines.append("agreement (projection-field RMS difference): " + ", ".join(
            f"{a} vs {b} {_num(v, 3)} px" for (a, b), v in agreement.items()))
    if notes:
        lines.append("")
        lines += notes
    return "\n".join(lines)
