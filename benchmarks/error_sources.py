"""The error sources of real calibrations as one study factor, ``error_source``, and its report table.

Each source is one entry of :data:`SOURCES`: three levels in physical units
and the spec keys a level sets. A study sweeps them
with::

    [factors]
    error_source = ["none", "all"]          # the clean board, then every source alone at its three levels

(or ``["none", "board_bow", ...]``, names of :data:`SOURCES`). A cell's value
is ``"none"`` or ``"<source>=<level>"`` (the level in the source's unit), and
the cell's dataset spec is the base spec with that source's keys set
(:func:`apply`): each source alone, everything else as in the base spec.

The report of such a study starts with :func:`first_table`: per source, level,
calibrator and detector, against the ``none`` cell of the same calibrator and
detector, the projection error it costs (median ``proj_rms_px`` minus that of
``none``), how much it raises the reported RMS (median ``rms_reported_px``
minus that of ``none``), and how far it moves fx, cx and k1 in the reported
standard deviations (mean ``<param>_z``: the mean error over the reported
standard deviation, minus that of ``none``). The trials of all cells share
their poses and noise draws (common random numbers, :func:`benchmarks.study.trial_seed`),
so the differences are the source's.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

#: The factor's name.
FACTOR = "error_source"
#: The clean cell.
NONE = "none"
#: Parameters whose shift (in reported standard deviations) the first table shows.
SHIFT_PARAMS = ("fx", "cx", "k1")


@dataclasses.dataclass(frozen=True)
class ErrorSource:
    """One physical error source.

    Attributes
    ----------
    unit : str
        The unit of the levels ("" for named levels).
    levels : tuple of float or str
        Three levels, weak to strong, in ``unit``.
    settings : callable
        ``level -> {"<section>.<key>": value, ...}``: the spec keys it sets, in the spec's units.
    about : str
        What it is, in a few words.
    """

    unit: str
    levels: tuple
    settings: Callable[[Any], dict]
    about: str


#: A hand-held board's motion (camera frame): each view draws its own velocities from these ranges.
HAND_MOTION = {"motion.velocity_mps": [[-0.1, 0.1], [-0.1, 0.1], 0.0],
               "motion.angular_velocity_radps": [0.0, [-0.3, 0.3], 0.0]}
#: A lamp beside the camera (camera frame, metres), for the lamp and gloss sources.
LAMP = {"lighting.preset": "point", "lighting.position_m": [0.15, -0.15, 0.0]}

#: Every source; adding one is one entry (its keys must be dataset spec keys, each off by default).
SOURCES: dict[str, ErrorSource] = {
    "board_bow": ErrorSource("mm", (0.5, 1.0, 2.0),
                             lambda mm: {"target.warp": {"model": "mrcal", "x_m": mm * 1e-3, "y_m": 0.5 * mm * 1e-3}},
                             "the board bowed as mrcal models it (x_m; y_m half of it)"),
    "board_twist": ErrorSource("mm", (0.25, 0.5, 1.0),
                               lambda mm: {"target.warp": {"model": "grid", "heights_m": [[mm * 1e-3, -mm * 1e-3],
                                                                                          [-mm * 1e-3, mm * 1e-3]]}},
                               "the board twisted (opposite corners up and down by the level), which mrcal's bow "
                               "cannot express"),
    "board_scale": ErrorSource("%", (0.1, 0.3, 1.0), lambda pct: {"target.scale": [1.0 + pct / 100.0, 1.0]},
                               "the board printed too large along x only"),
    "psf": ErrorSource("px", (0.5, 1.0, 2.0), lambda px: {"optics.psf_sigma_px": px},
                       "a Gaussian PSF of this sigma over the whole image"),
    "vignetting": ErrorSource("a2", (-0.2, -0.4, -0.6), lambda a2: {"optics.vignetting": [a2, 0.0, 0.0]},
                              "relative illumination 1 + a2 rho^2 (rho = 1 at the image corners)"),
    "lamp": ErrorSource("m", (0.05, 0.15, 0.3),
                        lambda m: {"lighting.preset": "point", "lighting.position_m": [m, -m, 0.0]},
                        "a point lamp this far right and up of the camera, instead of an even light"),
    "gloss": ErrorSource("roughness", (0.3, 0.1, 0.05), lambda a: {**LAMP, "lighting.roughness": a},
                         "a glossy board (roughplastic, alpha = the level) under the lamp at 0.15 m"),
    "bayer": ErrorSource("demosaic", ("ea", "vng", "bilinear"),
                         lambda how: {"sensor.bayer": "RGGB", "sensor.demosaic": how},
                         "an RGGB colour sensor, demosaiced by OpenCV, then grey"),
    "jpeg": ErrorSource("quality", (90, 75, 50), lambda q: {"sensor.jpeg_quality": int(q)},
                        "the images stored as JPEG of this quality"),
    "rolling_shutter": ErrorSource("ms", (10.0, 20.0, 30.0),
                                   lambda ms: {**HAND_MOTION, "motion.rolling_shutter_s": ms * 1e-3},
                                   "a rolling shutter of this readout time, the board hand-held (0.1 m/s, 0.3 rad/s)"),
    "motion_blur": ErrorSource("ms", (4.0, 8.0, 16.0), lambda ms: {**HAND_MOTION, "motion.exposure_s": ms * 1e-3},
                               "a global shutter exposing this long, the board hand-held"),
}


def _level_text(level: Any) -> str:
    return f"{level:g}" if isinstance(level, (int, float)) else str(level)


def level_name(source: str, level: Any) -> str:
    """The factor value of ``source`` at ``level``: ``"board_bow=0.5"``, ``"bayer=ea"``."""
    return f"{source}={_level_text(level)}"


def expand(values: list) -> list[str]:
    """A study's ``error_source`` list with ``"all"`` and bare source names expanded to their three levels.

    Raises
    ------
    ValueError
        A value that is not ``"none"``, ``"all"``, a source name or a ``source=level``.
    """
    out: list[str] = []
    for v in values:
        if v == NONE:
            out.append(NONE)
        elif v == "all":
            out += [level_name(s, lv) for s, src in SOURCES.items() for lv in src.levels]
        elif isinstance(v, str) and v in SOURCES:
            out += [level_name(v, lv) for lv in SOURCES[v].levels]
        else:
            parse(v)
            out.append(v)
    return list(dict.fromkeys(out))


def parse(value: Any) -> tuple[str, Any] | None:
    """``"board_bow=0.5"`` -> ``("board_bow", 0.5)``; ``"none"`` -> None; anything else: ValueError.

    A source with numeric levels takes any number; one with named levels (``bayer``) one of its names.
    """
    if value == NONE:
        return None
    name, sep, level = str(value).partition("=")
    if not sep or name not in SOURCES:
        raise ValueError(f"{value!r} is not 'none', 'all', a source ({', '.join(SOURCES)}) or 'source=level'")
    src = SOURCES[name]
    if all(isinstance(lv, str) for lv in src.levels):
        if level not in src.levels:
            raise ValueError(f"{value!r}: the level after '=' must be one of {list(src.levels)}")
        return name, level
    try:
        return name, float(level)
    except ValueError:
        raise ValueError(f"{value!r}: the level after '=' must be a number in {src.unit}") from None


def apply(d: dict, value: Any) -> None:
    """Set the cell's source in a spec dict (``DatasetSpec.to_dict()`` layout)."""
    parsed = parse(value)
    if parsed is None:
        return
    name, level = parsed
    for dotted, v in SOURCES[name].settings(level).items():
        section, _, key = dotted.partition(".")
        d.setdefault(section, {})[key] = v


# ------------------------------------------------------------------------------------------- report
def _stat(s: dict, metric: str, kind: str) -> float:
    st = s["metrics"].get(metric)
    return float("nan") if st is None or not st["n"] else float(st[kind])


def first_table_rows(summary: list[dict]) -> list[dict]:
    """Per non-clean cell, calibrator and detector: the source's cost against the ``none`` cell (module docstring)."""
    ref = {(s["detector"], s["calibrator"]): s for s in summary if s["factors"].get(FACTOR) == NONE}
    rows = []
    for s in summary:
        value = s["factors"].get(FACTOR)
        r = ref.get((s["detector"], s["calibrator"]))
        if value in (None, NONE) or r is None or not s["ok"]:
            continue
        name, level = parse(value)
        row = {"source": name, "level": level, "unit": SOURCES[name].unit, "detector": s["detector"],
               "calibrator": s["calibrator"],
               "proj_cost_px": _stat(s, "proj_rms_px", "median") - _stat(r, "proj_rms_px", "median"),
               "proj_rms_px": _stat(s, "proj_rms_px", "median"),
               "rms_rise_px": _stat(s, "rms_reported_px", "median") - _stat(r, "rms_reported_px", "median")}
        for p in SHIFT_PARAMS:
            row[f"{p}_shift_sd"] = _stat(s, f"{p}_z", "mean") - _stat(r, f"{p}_z", "mean")
        rows.append(row)
    return rows


def _f(v: float, digits: int = 3) -> str:
    return "nan" if v != v else f"{v:+.{digits}g}"


def first_table(summary: list[dict]) -> list[str]:
    """The report's first table (Markdown lines), or none when the study has no ``none`` cell."""
    rows = first_table_rows(summary)
    if not rows:
        return []
    clean = {(s["detector"], s["calibrator"]): _stat(s, "proj_rms_px", "median")
             for s in summary if s["factors"].get(FACTOR) == NONE}
    lines = ["## What each error source costs", "",
             "Each source alone, against the clean board (`none`) with the same calibrator, detector, poses and noise. "
             "Projection error: the median RMS of the projection error field (the true ray of every pixel projected by "
             "the estimate), its rise over the clean board's; reported RMS: the rise of the median RMS the calibrator "
             "reports; shifts: mean (error / reported standard deviation), minus the clean board's.", "",
             "| source | level | detector | calibrator | projection error [px] (rise) | reported RMS rise [px] | "
             + " | ".join(f"{p} shift [std]" for p in SHIFT_PARAMS) + " |",
             "| --- | --- | --- | --- | --- | --- |" + " --- |" * len(SHIFT_PARAMS)]
    for r in rows:
        lines.append(f"| {r['source']} | {_level_text(r['level'])} {r['unit']} | {r['detector']} | {r['calibrator']} | "
                     f"{r['proj_rms_px']:.3g} ({_f(r['proj_cost_px'])}) | {_f(r['rms_rise_px'])} | "
                     + " | ".join(_f(r[f"{p}_shift_sd"], 2) for p in SHIFT_PARAMS) + " |")
    lines += ["", "Clean board (`none`), median projection error: "
              + ", ".join(f"{cal} ({det}) {v:.3g} px" for (det, cal), v in clean.items()) + ".", "",
              "Sources: " + "; ".join(f"`{n}`: {s.about} (`{'`, `'.join(s.settings(s.levels[0]))}`, levels "
                                      f"{', '.join(_level_text(lv) for lv in s.levels)} {s.unit})"
                                      for n, s in SOURCES.items()) + ".", ""]
    return lines


def plot_first_table(summary: list[dict], path: str | Path) -> Path | None:
    """The first table as a figure: projection error, reported-RMS rise and fx shift per source level."""
    import matplotlib  # noqa: PLC0415 (measured cost: matplotlib takes ~0.5 s to import; only the figure needs it)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    rows = first_table_rows(summary)
    if not rows:
        return None
    def cell(r):
        return f"{r['source'].replace('_', ' ')}\n{_level_text(r['level'])} {r['unit']}"

    cells = list(dict.fromkeys(cell(r) for r in rows))
    series = list(dict.fromkeys((r["calibrator"], r["detector"]) for r in rows))
    panels = [("proj_rms_px", "projection error RMS [px]"), ("rms_rise_px", "rise of the reported RMS [px]"),
              ("fx_shift_sd", "shift of fx [reported std]")]
    fig, axes = plt.subplots(1, len(panels), figsize=(16, 5.2))
    width = 0.8 / max(len(series), 1)
    for ax, (key, label) in zip(axes, panels):
        for k, (cal, det) in enumerate(series):
            vals = {cell(r): r[key] for r in rows
                    if r["calibrator"] == cal and r["detector"] == det}
            xs = [i + (k - (len(series) - 1) / 2) * width for i in range(len(cells))]
            ax.bar(xs, [vals.get(c, float("nan")) for c in cells], width, label=f"{cal} ({det})")
        ax.set_xticks(range(len(cells)), cells, fontsize=7, rotation=60)
        ax.set_title(label, fontsize=10)
        ax.axhline(0.0, color="black", linewidth=0.6)
        if key == "proj_rms_px":
            ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.suptitle("error sources, each alone: what it costs against the clean board")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
