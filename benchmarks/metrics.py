"""Every metric a trial stores, once: its name, unit, label and which way is better.

A trial's scores (:func:`benchmarks.score.score_calibration`, the detection
summary, the circle-bias metrics, the bound's) and the summary's derived
ones (``abs_`` twins of the signed errors, the efficiencies) are all named
here. The study parser accepts exactly these names (:func:`known_metrics`),
the plots label their axes with :attr:`Metric.axis_label`, the comparison
table takes its units from here, and ``zhangbench regress`` reads
:attr:`Metric.better` to know which way a median gets worse.

``better``:

``"lower"``
    an error, a spread, a failure count: smaller is better;
``"higher"``
    an efficiency, a success: larger is better;
``"none"``
    a signed error (better near 0, whose size is its ``abs_`` twin), a
    reported or predicted standard deviation, a bound, a count: a description,
    not a grade.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

from benchmarks.circle_bias import METRICS as CIRCLE_METRICS
from scenes.lenses import LENSES

#: Every intrinsic of every lens model (scenes.lenses.LENSES), each once: brown_conrady's first, in its order.
PARAM_NAMES = tuple(dict.fromkeys(n for lens in LENSES.values() for n in lens.param_names))

#: The calibrators a study may name whose agreement is scored (``agree_<name>_px``).
KNOWN_CALIBRATORS = ("zhang", "opencv", "mrcal")

BETTER = ("lower", "higher", "none")


@dataclasses.dataclass(frozen=True)
class Metric:
    """One metric: ``name`` as stored, ``unit`` (``""``: dimensionless), ``label`` (plain words), ``better``."""

    name: str
    unit: str
    label: str
    better: str

    def __post_init__(self) -> None:
        if self.better not in BETTER:
            raise ValueError(f"metric {self.name}: better must be one of {BETTER}, got {self.better!r}")

    @property
    def axis_label(self) -> str:
        """``label [unit]`` (just the label when dimensionless)."""
        return f"{self.label} [{self.unit}]" if self.unit else self.label


def _param_unit(p: str) -> str:
    return "px" if p in ("fx", "fy", "cx", "cy", "skew") else ""


def _signed_and_abs(name: str, unit: str, what: str) -> list[Metric]:
    """A signed error (better near 0) and its size ``abs_<name>`` (lower is better)."""
    return [Metric(name, unit, what, "none"), Metric(f"abs_{name}", unit, f"|{what}|", "lower")]


def _base_metrics() -> list[Metric]:
    out: list[Metric] = []
    for p in PARAM_NAMES:
        u = _param_unit(p)
        out += _signed_and_abs(f"{p}_err", u, f"{p} error")
        out.append(Metric(f"{p}_std", u, f"{p} standard deviation reported", "none"))
        out.append(Metric(f"{p}_z", "", f"{p} error / reported standard deviation", "none"))
        out.append(Metric(f"crlb_{p}", u, f"{p} Cramér-Rao bound (standard deviation)", "none"))
        out.append(Metric(f"efficiency_{p}", "", f"{p} efficiency (bound variance / variance)", "higher"))
    out += _signed_and_abs("fx_rel_pct", "%", "fx (alpha) relative error")
    out += _signed_and_abs("fy_rel_pct", "%", "fy (beta) relative error")
    out += _signed_and_abs("det_bias_u_px", "px", "detection bias in u")
    out += _signed_and_abs("det_bias_v_px", "px", "detection bias in v")
    out += [
        Metric("proj_rms_px", "px", "projection error field RMS", "lower"),
        Metric("proj_max_px", "px", "projection error field max", "lower"),
        Metric("proj_aligned_rms_px", "px", "projection error field RMS, frame rotation removed", "lower"),
        Metric("proj_aligned_max_px", "px", "projection error field max, frame rotation removed", "lower"),
        Metric("frame_rot_deg", "deg", "camera-frame rotation absorbed by the poses", "lower"),
        Metric("proj_std_px", "px", "predicted projection uncertainty RMS (mean-pcam, infinity)", "none"),
        Metric("proj_meanpcam_rms_px", "px", "projection error of board-fixed points at infinity, RMS", "lower"),
        Metric("proj_z2", "", "(measured / predicted projection error)^2", "none"),
        Metric("rot_err_deg", "deg", "rotation error (RMS over views)", "lower"),
        Metric("rot_err_max_deg", "deg", "rotation error (max over views)", "lower"),
        Metric("trans_err_m", "m", "translation error (RMS over views)", "lower"),
        Metric("trans_err_max_m", "m", "translation error (max over views)", "lower"),
        Metric("views_matched", "", "views scored", "none"),
        Metric("rms_reported_px", "px", "reported RMS", "lower"),
        Metric("rms_true_px", "px", "RMS to the true corners", "lower"),
        Metric("iterations", "", "optimiser iterations", "none"),
        Metric("converged", "", "converged (fraction)", "higher"),
        Metric("det_rms_px", "px", "detection error RMS", "lower"),
        Metric("det_points", "", "corners detected", "none"),
        Metric("views_observed", "", "views with observations", "none"),
        Metric("views_dropped", "", "views dropped by detection", "lower"),
        Metric("crlb_field_rms_px", "px", "Cramér-Rao bound of the projection error field RMS", "none"),
        Metric("efficiency_field", "", "projection field efficiency (bound / measured, squared)", "higher"),
        Metric("render_error_rel_noise", "", "rendering error / sensor noise", "lower"),
        Metric("render_error_shift_std", "", "shift of an efficient estimate by the rendering error [bound stds]",
               "lower"),
    ]
    for a in "xy":  # results that fit the board's bow (--board-warp; benchmarks.score.board_scores)
        out.append(Metric(f"board_warp_{a}_m", "m", f"board bow {a}_m found", "none"))
        out += _signed_and_abs(f"board_warp_{a}_err_m", "m", f"board bow {a}_m error")
        out.append(Metric(f"board_warp_{a}_z", "", f"board bow {a}_m error / reported standard deviation", "none"))
    for name in CIRCLE_METRICS:
        unit = "px" if name.endswith("_px") else ("" if not name.endswith("_err") else _circle_err_unit(name))
        label = name.replace("_", " ")
        if name.endswith("_err"):
            out += _signed_and_abs(name, unit, label)
        else:
            out.append(Metric(name, unit, label, "lower"))
    return out


def _circle_err_unit(name: str) -> str:
    return _param_unit(name.removeprefix("bias_only_").removesuffix("_err"))


@lru_cache(maxsize=None)
def registry(calibrators: tuple[str, ...] = KNOWN_CALIBRATORS) -> dict[str, Metric]:
    """``{name: Metric}`` of every metric a trial of these calibrators can store (plus the summary's twins)."""
    out = {m.name: m for m in _base_metrics()}
    for c in calibrators:
        out[f"agree_{c}_px"] = Metric(f"agree_{c}_px", "px", f"projection field difference to {c}, RMS", "lower")
    return out


def known_metrics(calibrators=KNOWN_CALIBRATORS) -> set[str]:
    """Every metric name a trial stores (benchmarks.trial, benchmarks.score), with the summary's ``abs_`` twins."""
    return set(registry(tuple(calibrators)))


def metric(name: str) -> Metric | None:
    """The registered metric (``agree_<any calibrator>_px`` included), or None for an unknown name."""
    found = registry().get(name)
    if found is None and name.startswith("agree_") and name.endswith("_px"):
        found = registry((name[len("agree_"):-len("_px")],)).get(name)
    return found


def axis_label(name: str) -> str:
    """The axis label of a metric; its name when it is not registered."""
    m = metric(name)
    return m.axis_label if m is not None else name
