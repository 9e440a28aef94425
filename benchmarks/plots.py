"""Plots of a study, as PNG files (matplotlib, Agg backend; no display needed).

- :func:`plot_metric` — a metric's median against the swept factor, with its
  16-84 percentile band, one line per calibrator (and detector);
- :func:`plot_fields` — the projection error field over the image, one panel per calibrator;
- :func:`plot_residuals` — residual vectors at the observed corners, one panel per calibrator.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.metrics import axis_label  # noqa: E402
from scenes.io import atomic_write_bytes  # noqa: E402


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def _x_value(v):
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def plot_metric(summary: list[dict], x: str | None, metric: str, path: str | Path, title: str = "",
                log: bool | None = None) -> Path | None:
    """Median of ``metric`` against factor ``x`` with a 16-84 percentile band per series.

    A series is one calibrator and detector (and one value of every other
    factor). Non-numeric factor values (ranges like ``[0, 10]``) are placed
    at equal spacing and labelled. Returns ``None`` when no row has the metric.
    """
    series: dict[str, list[tuple]] = {}
    xs_all = []
    for s in summary:
        xv = s["factors"].get(x) if x else None
        others = ", ".join(f"{k}={v}" for k, v in s["factors"].items() if k != x)
        label = s["calibrator"] + (f" ({s['detector']})" if s["detector"] != "oracle" or others else "")
        label += f" [{others}]" if others else ""
        series.setdefault(label, [])  # legend in the study's calibrator order, even if a series starts late
        st = s["metrics"].get(metric)
        if st is None or st["n"] == 0:
            continue
        series[label].append((xv, st))
        if xv not in xs_all:
            xs_all.append(xv)
    series = {k: v for k, v in series.items() if v}
    if not series:
        return None
    numeric = all(_x_value(v) is not None for v in xs_all)
    pos = {json_key(v): (_x_value(v) if numeric else i) for i, v in enumerate(xs_all)}
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    styles = [("-", "o", 2.8), ("--", "s", 2.0), (":", "^", 1.6), ("-.", "D", 1.2)]
    for k, (label, pts) in enumerate(series.items()):
        ls, mk, lw = styles[k % len(styles)]
        pts = sorted(pts, key=lambda p: pos[json_key(p[0])])
        X = np.array([pos[json_key(p[0])] for p in pts], float)
        med = np.array([p[1]["median"] for p in pts])
        lo = np.array([p[1]["p16"] for p in pts])
        hi = np.array([p[1]["p84"] for p in pts])
        # Distinct line styles and widths: calibrators that agree draw on top of each other and stay visible.
        (line,) = ax.plot(X, med, linestyle=ls, marker=mk, ms=3.5 + lw, linewidth=lw, label=label, alpha=0.9)
        ax.fill_between(X, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
    bound_styles = ["--", ":", "-.", (0, (5, 1, 1, 1))]
    for k, (others, pts) in enumerate(_bound_points(summary, x, metric, pos).items()):
        bx, by = zip(*sorted(pts))
        ax.plot(bx, by, color="black", linestyle=bound_styles[k % len(bound_styles)], linewidth=1.5,
                label="Cramér–Rao bound (std)" + (f" [{others}]" if others else ""))
    if not numeric:
        ax.set_xticks(range(len(xs_all)), [str(v) for v in xs_all], rotation=30)
    # per-cell statistics (efficiency_*) have no percentiles: their median is the value
    lows = [p[1]["p16"] if finite(p[1]["p16"]) else p[1]["median"] for pts in series.values() for p in pts]
    highs = [p[1]["p84"] if finite(p[1]["p84"]) else p[1]["median"] for pts in series.values() for p in pts]
    lows = [v for v in lows if finite(v)] or [math.nan]
    highs = [v for v in highs if finite(v)] or [math.nan]
    xs = [pos[json_key(v)] for v in xs_all]
    x_log_ok = numeric and min(xs) > 0 and max(xs) > 10 * min(xs)
    if log is None:
        log = min(lows) > 0 and max(highs) > 30 * min(lows)
    if log and min(lows) > 0:
        ax.set_yscale("log")
        if x_log_ok:
            ax.set_xscale("log")
    ax.set_xlabel(x or "")
    ax.set_ylabel(axis_label(metric))
    ax.set_title(title or f"{metric} (median, band: 16-84 percentiles)", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, Path(path))


def _bound_points(summary: list[dict], x: str | None, metric: str, pos: dict) -> dict[str, list]:
    """``{other factors: [(x, bound), ...]}``: the metric's Cramér–Rao line(s).

    ``crlb_<p>`` for ``abs_<p>_err``, ``crlb_field_rms_px`` for ``proj_rms_px``;
    one point per cell (the median over its trials, from its first summary row
    that has it: the bound depends on the cell's images, not on the calibrator).
    """
    if metric == "proj_rms_px":
        key = "crlb_field_rms_px"
    elif metric.startswith("abs_") and metric.endswith("_err"):
        key = f"crlb_{metric[4:-4]}"
    else:
        return {}
    lines: dict[str, dict] = {}
    for s in summary:
        st = s["metrics"].get(key)
        xv = s["factors"].get(x) if x else None
        if not st or not st["n"] or json_key(xv) not in pos:
            continue
        others = ", ".join(f"{k}={v}" for k, v in s["factors"].items() if k != x)
        lines.setdefault(others, {}).setdefault(json_key(xv), (pos[json_key(xv)], st["median"]))
    return {k: list(v.values()) for k, v in lines.items()}


def json_key(v) -> str:
    return repr(v)


def plot_fields(fields: dict, image_size: tuple[int, int], path: str | Path, title: str = "") -> Path | None:
    """The projection error field of each calibrator: colour = error length, arrows = direction.

    Parameters
    ----------
    fields : dict of method -> :class:`benchmarks.score.ProjectionField`
    image_size : (width, height), pixels
    """
    if not fields:
        return None
    n = len(fields)
    w, h = image_size
    fig, axes = plt.subplots(1, n, figsize=(4.8 * n, 4.2 * h / w + 1.0), squeeze=False, layout="constrained")
    for ax, (method, f) in zip(axes[0], fields.items()):
        rows, cols = f.grid_shape
        norm = f.norm_px.reshape(rows, cols)
        im = ax.imshow(norm, extent=(0, w - 1, h - 1, 0), origin="upper", cmap="viridis", interpolation="nearest")
        step = max(1, cols // 16)
        uv = f.uv_px.reshape(rows, cols, 2)[::step, ::step].reshape(-1, 2)
        e = f.error_px.reshape(rows, cols, 2)[::step, ::step].reshape(-1, 2)
        good = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(uv), axis=1)
        if np.any(good):
            ax.quiver(uv[good, 0], uv[good, 1], e[good, 0], -e[good, 1], color="white", alpha=0.8, width=0.004)
        ax.set_title(f"{method}: RMS {f.rms_px:.3g} px, max {f.max_px:.3g} px", fontsize=9)
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
        fig.colorbar(im, ax=ax, shrink=0.8, label="error [px]")
    fig.suptitle(title or "projection error field (true ray of each pixel, projected by the estimate)", fontsize=10)
    return _save(fig, Path(path))


def plot_residuals(residuals: dict, points: dict, image_size: tuple[int, int], path: str | Path, title: str = "") -> Path | None:
    """Residual vectors at the observed corners, one panel per calibrator, all views together.

    Parameters
    ----------
    residuals : dict of method -> dict of view -> (N, 2) ndarray, pixels
    points : dict of view -> (N, 2) ndarray, pixels (where to draw each vector)
    image_size : (width, height), pixels
    """
    if not residuals:
        return None
    n = len(residuals)
    w, h = image_size
    fig, axes = plt.subplots(1, n, figsize=(4.8 * n, 4.2 * h / w + 1.0), squeeze=False, layout="constrained")
    for ax, (method, per_view) in zip(axes[0], residuals.items()):
        uv = [points[v] for v in per_view if v in points]
        e = [per_view[v] for v in per_view if v in points]
        if not uv:
            continue
        uv = np.concatenate(uv)
        e = np.concatenate(e)
        length = np.linalg.norm(e, axis=1)
        rms = float(np.sqrt(np.mean(length**2)))
        scale = 0.05 * w / max(rms, 1e-12)  # an RMS-long vector is drawn 5% of the image width long
        ax.quiver(uv[:, 0], uv[:, 1], e[:, 0] * scale, e[:, 1] * scale, length, angles="xy", scale_units="xy",
                  scale=1.0, cmap="plasma", width=0.003)
        ax.set_xlim(0, w - 1)
        ax.set_ylim(h - 1, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{method}: RMS {rms:.3g} px (arrows x{scale:.3g})", fontsize=9)
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
    fig.suptitle(title or "residual vectors (projection minus observation)", fontsize=10)
    return _save(fig, Path(path))


def finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)
