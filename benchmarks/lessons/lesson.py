"""``zhangbench explain -o LESSON_DIR``: the walk-through as ``lesson.md`` and a self-contained ``lesson.html``.

The lesson holds the sections of :func:`benchmarks.lessons.text.sections`
(equations, numbers) and three plots: the residual vectors after each stage
(closed form, after the linear radial estimate, after Levenberg-Marquardt),
the projection error field after each stage when the truth is known, and the
cost per iteration. ``lesson.md`` links the PNGs written beside it;
``lesson.html`` embeds them as base64, so it is one file to mail or open.
Every file is written atomically (:mod:`scenes.io`).
"""

from __future__ import annotations

import base64
import html as html_mod
import io
from pathlib import Path

import numpy as np

from benchmarks.lessons.messages import Messages
from benchmarks.lessons.text import Section, sections
from scenes.errors import InputError
from scenes.io import atomic_write_bytes, atomic_write_text

STAGES = ("closed_form", "distortion_init", "refined")


def _figure_lang(lang: str) -> str:
    """The language of the text inside a figure: ``lang`` if a font can draw it, else English."""
    if lang == "en":
        return lang
    from matplotlib import font_manager  # noqa: PLC0415

    names = {f.name for f in font_manager.fontManager.ttflist}
    cjk = [n for n in names if any(k in n for k in ("CJK", "WenQuanYi", "Droid Sans Fallback", "AR PL", "Heiti"))]
    if not cjk:
        return "en"
    import matplotlib  # noqa: PLC0415

    matplotlib.rcParams["font.sans-serif"] = sorted(cjk) + list(matplotlib.rcParams["font.sans-serif"])
    return lang


def _fig_png(fig) -> bytes:
    import matplotlib.pyplot as plt  # noqa: PLC0415

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _axes(n):
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), squeeze=False)
    return fig, axes[0]


def residual_plot(walked: dict, lang: str = "en") -> bytes | None:
    """PNG: residual vectors at the observed points after each stage (one panel per stage)."""
    T = Messages(_figure_lang(lang))
    arrays = walked["_arrays"]
    res = {k: v for k, v in arrays["residuals"].items() if v is not None}
    if not res:
        return None
    pts = arrays.get("image_points")
    w, h = walked["image_size"]
    fig, axes = _axes(len(res))
    uv = np.concatenate(pts)
    # one magnification for all panels (from the largest stage's residuals), so the stages compare
    big = max(float(np.percentile(np.linalg.norm(np.concatenate(r), axis=1), 95)) for r in res.values())
    target = 0.06 * w / big if big > 0 else 1.0  # the 95th-percentile arrow about 6 % of the image width
    decade = 10 ** np.floor(np.log10(target))
    scale = float(max(m * decade for m in (1, 2, 5) if m * decade <= target))
    for ax, (stage, r) in zip(axes, res.items()):
        e = np.concatenate(r)
        ax.quiver(uv[:, 0], uv[:, 1], e[:, 0] * scale, e[:, 1] * scale, angles="xy", scale_units="xy", scale=1,
                  width=0.004, color="tab:red")
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{T('plot_stage_' + stage)}\n{T('plot_scale', scale=f'{scale:g}')}", fontsize=9)
    fig.suptitle(T("plot_residuals"), fontsize=10)
    return _fig_png(fig)


def field_plot(walked: dict, lang: str = "en") -> bytes | None:
    """PNG: the length of the projection error field over the image after each stage (truth known)."""
    T = Messages(_figure_lang(lang))
    fields = {k: f for k, f in walked["_arrays"]["fields"].items() if f is not None}
    if not fields:
        return None
    w, h = walked["image_size"]
    fig, axes = _axes(len(fields))
    for ax, (stage, f) in zip(axes, fields.items()):
        norm = f.norm_px.reshape(f.grid_shape)
        im = ax.imshow(norm, extent=(0, w, h, 0), cmap="viridis")
        fig.colorbar(im, ax=ax, shrink=0.8, label="px")
        ax.set_title(f"{T('plot_stage_' + stage)}: RMS {f.rms_px:.3g} px", fontsize=9)
    fig.suptitle(T("plot_field"), fontsize=10)
    return _fig_png(fig)


def cost_plot(walked: dict, lang: str = "en") -> bytes | None:
    """PNG: the Levenberg-Marquardt cost per iteration (log scale)."""
    T = Messages(_figure_lang(lang))
    r = walked["stages"].get("refined")
    if not r:
        return None
    fig, axes = _axes(1)
    ax = axes[0]
    c = np.maximum(np.asarray(r["cost_history"], float), 1e-300)
    ax.semilogy(np.arange(len(c)), c, "o-")
    ax.set_xlabel(T("plot_iteration"))
    ax.set_ylabel(T("plot_cost_axis"))
    ax.set_title(T("plot_cost"), fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    return _fig_png(fig)


def _md(secs: list[Section], images: list[tuple[str, str]]) -> str:
    out = []
    for i, s in enumerate(secs):
        out.append(("# " if i == 0 else "## ") + s.title)
        if s.cite:
            out.append(f"*{s.cite}*")
        if s.text:
            out.append(s.text)
        for kind, body in s.blocks:
            out.append("```\n" + "\n".join(body) + "\n```" if kind == "pre" else body)
    for title, fname in images:
        out.append(f"## {title}\n\n![{title}]({fname})")
    return "\n\n".join(out) + "\n"


def _html(secs: list[Section], images: list[tuple[str, bytes]], lang: str) -> str:
    e = html_mod.escape
    body = []
    for i, s in enumerate(secs):
        body.append(f"<h{1 if i == 0 else 2}>{e(s.title)}</h{1 if i == 0 else 2}>")
        if s.cite:
            body.append(f"<p class='cite'>{e(s.cite)}</p>")
        if s.text:
            body.append(f"<p>{e(s.text)}</p>")
        for kind, b in s.blocks:
            body.append("<pre>" + e("\n".join(b)) + "</pre>" if kind == "pre" else f"<p>{e(b)}</p>")
    for title, png in images:
        b64 = base64.b64encode(png).decode("ascii")
        body.append(f"<h2>{e(title)}</h2><img alt='{e(title)}' src='data:image/png;base64,{b64}'>")
    style = ("body{font-family:sans-serif;max-width:60em;margin:auto;padding:1em;line-height:1.4}"
             "pre{background:#f4f4f4;padding:.5em;overflow-x:auto}.cite{color:#555;font-style:italic}"
             "img{max-width:100%}")
    return (f"<!DOCTYPE html>\n<html lang='{lang}'><head><meta charset='utf-8'><title>{e(secs[0].title)}</title>"
            f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def write_lesson(folder, walked: dict, lang: str = "en", source: str = "") -> tuple[Path, Path]:
    """Write ``lesson.md``, its PNGs and ``lesson.html`` into ``folder`` (created if missing).

    Returns
    -------
    (lesson.md, lesson.html) paths

    Raises
    ------
    InputError
        ``folder`` exists and is not a folder.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"-o {folder}: exists and is not a folder")
    folder.mkdir(parents=True, exist_ok=True)
    T = Messages(lang)
    secs = sections(walked, lang, source)
    plots = [("plot_residuals", "residuals.png", residual_plot(walked, lang)),
             ("plot_field", "field.png", field_plot(walked, lang)),
             ("plot_cost", "cost.png", cost_plot(walked, lang))]
    plots = [(T(k), f, png) for k, f, png in plots if png is not None]
    for _, fname, png in plots:
        atomic_write_bytes(folder / fname, png)
    md = atomic_write_text(folder / "lesson.md", _md(secs, [(t, f) for t, f, _ in plots]))
    html = atomic_write_text(folder / "lesson.html", _html(secs, [(t, p) for t, _, p in plots], lang))
    return md, html
