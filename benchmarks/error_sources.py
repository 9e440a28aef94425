"""The error sources of real calibrations as one study factor, ``error_source``, and its report table.

Each source is one entry of :data:`SOURCES`: a spec key, three levels in
physical units, and how a level becomes the key's value. A study sweeps them
with::

    [factors]
    error_source = ["none", "all"]          # the clean board, then every source alone at its three levels

(or ``["none", "board_bow", ...]``, names of :data:`SOURCES`). A cell's value
is ``"none"`` or ``"<source>=<level>"`` (the level in the source's unit), and
the cell's dataset spec is the base spec with that one key set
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
    key : str
        The spec key it sets, ``"<section>.<key>"``.
    unit : str
        The unit of the levels.
    levels : tuple of float
        Three levels, weak to strong, in ``unit``.
    value : callable
        ``level -> the key's value`` in the spec's units.
    about : str
        What it is, in a few words.
    """

    key: str
    unit: str
    levels: tuple
    value: Callable[[float], Any]
    about: str


#: Every source; adding one is one entry (its key must be a dataset spec key, off by default).
SOURCES: dict[str, ErrorSource] = {
    "board_bow": ErrorSource("target.warp", "mm", (0.5, 1.0, 2.0),
                             lambda mm: {"model": "mrcal", "x_m": mm * 1e-3, "y_m": 0.5 * mm * 1e-3},
                             "the board bowed as mrcal models it (x_m; y_m half of it)"),
    "board_twist": ErrorSource("target.warp", "mm", (0.25, 0.5, 1.0),
                               lambda mm: {"model": "grid", "heights_m": [[mm * 1e-3, -mm * 1e-3],
                                                                          [-mm * 1e-3, mm * 1e-3]]},
                               "the board twisted (opposite corners up and down by the level), which mrcal's bow "
                               "cannot express"),
    "board_scale": ErrorSource("target.scale", "%", (0.1, 0.3, 1.0),
                               lambda pct: [1.0 + pct / 100.0, 1.0],
                               "the board printed too large along x only"),
}


def level_name(source: str, level: float) -> str:
    """The factor value of ``source`` at ``level``: ``"board_bow=0.5"``."""
    return f"{source}={level:g}"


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


def parse(value: Any) -> tuple[str, float] | None:
    """``"board_bow=0.5"`` -> ``("board_bow", 0.5)``; ``"none"`` -> None; anything else: ValueError."""
    if value == NONE:
        return None
    name, sep, level = str(value).partition("=")
    if not sep or name not in SOURCES:
        raise ValueError(f"{value!r} is not 'none', 'all', a source ({', '.join(SOURCES)}) or 'source=level'")
    try:
        return name, float(level)
    except ValueError:
        raise ValueError(f"{value!r}: the level after '=' must be a number in {SOURCES[name].unit}") from None


def apply(d: dict, value: Any) -> None:
    """Set the cell's source in a spec dict (``DatasetSpec.to_dict()`` layout)."""
    parsed = parse(value)
    if parsed is None:
        return
    name, level = parsed
    section, _, key = SOURCES[name].key.partition(".")
    d.setdefault(section, {})[key] = SOURCES[name].value(level)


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
        lines.append(f"| {r['source']} | {r['level']:g} {r['unit']} | {r['detector']} | {r['calibrator']} | "
                     f"{r['proj_rms_px']:.3g} ({_f(r['proj_cost_px'])}) | {_f(r['rms_rise_px'])} | "
                     + " | ".join(_f(r[f"{p}_shift_sd"], 2) for p in SHIFT_PARAMS) + " |")
    lines += ["", "Clean board (`none`), median projection error: "
              + ", ".join(f"{cal} ({det}) {v:.3g} px" for (det, cal), v in clean.items()) + ".", "",
              "Sources: " + "; ".join(f"`{n}`: {s.about} (`{s.key}`, levels {', '.join(f'{lv:g}' for lv in s.levels)} "
                                      f"{s.unit})" for n, s in SOURCES.items()) + ".", ""]
    return lines


def plot_first_table(summary: list[dict], path: str | Path) -> Path | None:
    """The first table as a figure: projection error, reported-RMS rise and fx shift per source level."""
    import matplotlib  # noqa: PLC0415 (plots only)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    rows = first_table_rows(summary)
    if not rows:
        return None
    def cell(r):
        return f"{r['source'].replace('_', ' ')}\n{r['level']:g} {r['unit']}"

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
