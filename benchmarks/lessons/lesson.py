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
import functools
import html as html_mod
import io
import os
import sys
from pathlib import Path

import numpy as np

from benchmarks.lessons.messages import Messages
from benchmarks.lessons.text import Section, sections

STAGES = ("closed_form", "distortion_init", "refined")


#: Font files tried when matplotlib's font list (cached before the font was installed, perhaps) has no CJK
#: font: Debian's fonts-noto-cjk (installed by .ci/setup), then other common packages.
CJK_FONT_FILES = ("/usr/share/fonts/opentype/noto/NotoSansCJK-Regular.ttc",
                  "/usr/share/fonts/truetype/wqy/wqy-zenhei.ttc",
                  "/usr/share/fonts/truetype/wqy/wqy-microhei.ttc",
                  "/usr/share/fonts/truetype/droid/DroidSansFallbackFull.ttf",
                  "/usr/share/fonts/truetype/arphic/uming.ttc")
#: Family names, preferred first (Simplified Chinese glyph forms first).
CJK_FAMILIES = ("Noto Sans CJK SC", "Source Han Sans SC", "Noto Sans CJK", "Source Han Sans", "WenQuanYi Zen Hei",
                "WenQuanYi Micro Hei", "Droid Sans Fallback", "AR PL UMing")
_NOTED = []


def _draws(fname: str, text: str) -> bool:
    """Whether the font file has a glyph for every non-ASCII character of ``text``."""
    from matplotlib import font_manager  # noqa: PLC0415 (matplotlib: ~1 s, only when drawing)

    try:
        font = font_manager.get_font(fname)
    except (OSError, RuntimeError):
        return False
    return all(font.get_char_index(ord(ch)) for ch in set(text) if ord(ch) > 127)


@functools.lru_cache(maxsize=None)
def cjk_font(sample: str = "单应矩阵残差向量代价") -> str | None:
    """The family name of a font that draws Chinese, or None.

    Looks in matplotlib's font list; if none is there, adds the files of :data:`CJK_FONT_FILES` that exist
    (``font_manager.fontManager.addfont``) and looks again. A font counts only if it has every glyph of
    ``sample``.
    """
    from matplotlib import font_manager  # noqa: PLC0415 (matplotlib: ~1 s, only when drawing)

    def find():
        by_name = {}
        for f in font_manager.fontManager.ttflist:
            by_name.setdefault(f.name, f.fname)
        for want in CJK_FAMILIES:
            for name in sorted(by_name):
                if name.startswith(want) and _draws(by_name[name], sample):
                    return name
        return None

    found = find()
    if found is None:
        for path in CJK_FONT_FILES:
            if Path(path).is_file():
                try:
                    font_manager.fontManager.addfont(path)
                except (OSError, RuntimeError, ValueError):
                    continue
        found = find()
    return found


def figure_lang(lang: str) -> tuple[str, str | None]:
    """The language of the text inside a figure, and the font family to draw it with.

    ``(lang, family)`` when ``lang`` is English or a CJK font is installed; else ``("en", None)``, with a
    one-line note on standard error (once per process) saying which package gives the font.
    """
    if lang == "en":
        return lang, None
    family = cjk_font()
    if family is None:
        if not _NOTED:
            _NOTED.append(True)
            print(Messages(lang)("plot_no_cjk_font"), file=sys.stderr)
        return "en", None
    return lang, family


def _use_font(fig, family: str | None) -> None:
    """Draw every text of ``fig`` with ``family`` first (matplotlib falls back per glyph to the rest)."""
    if family is None:
        return
    from matplotlib.text import Text  # noqa: PLC0415 (matplotlib: ~1 s, only when drawing)

    for t in fig.findobj(Text):
        t.set_fontfamily([family, "DejaVu Sans"])


def _fig_png(fig) -> bytes:
    import matplotlib.pyplot as plt  # noqa: PLC0415 (matplotlib: ~1 s, only when drawing)

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _axes(n):
    import matplotlib  # noqa: PLC0415 (matplotlib: ~1 s, only when drawing)

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # noqa: PLC0415 (matplotlib: ~1 s, only when drawing)

    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), squeeze=False)
    return fig, axes[0]


def residual_plot(walked: dict, lang: str = "en") -> bytes | None:
    """PNG: residual vectors at the observed points after each stage (one panel per stage)."""
    fig = residual_figure(walked, lang)
    return None if fig is None else _fig_png(fig)


def field_plot(walked: dict, lang: str = "en") -> bytes | None:
    """PNG: the length of the projection error field over the image after each stage (truth known)."""
    fig = field_figure(walked, lang)
    return None if fig is None else _fig_png(fig)


def cost_plot(walked: dict, lang: str = "en") -> bytes | None:
    """PNG: the Levenberg-Marquardt cost per iteration (log scale)."""
    fig = cost_figure(walked, lang)
    return None if fig is None else _fig_png(fig)


def residual_figure(walked: dict, lang: str = "en"):
    """The figure of :func:`residual_plot` (a matplotlib Figure, or None without residuals)."""
    flang, family = figure_lang(lang)
    T = Messages(flang)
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
    _use_font(fig, family)
    return fig


def field_figure(walked: dict, lang: str = "en"):
    """The figure of :func:`field_plot` (None without the truth)."""
    flang, family = figure_lang(lang)
    T = Messages(flang)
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
    _use_font(fig, family)
    return fig


def cost_figure(walked: dict, lang: str = "en"):
    """The figure of :func:`cost_plot` (None without the refinement)."""
    flang, family = figure_lang(lang)
    T = Messages(flang)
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
    _use_font(fig, family)
    return fig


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
    return (f"<!DOCTYPE html>\n{LESSON_MARK}\n<html lang='{lang}'><head><meta charset='utf-8'><title>{e(secs[0].title)}</title>"
            f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


#: The first line of every lesson.md and a comment in every lesson.html we write: how a folder is told to be ours.
LESSON_MARK = "<!-- written by zhangbench explain -->"
#: Every file a lesson folder may hold (the plots are there only when they could be drawn).
LESSON_FILES = ("lesson.md", "lesson.html", "residuals.png", "field.png", "cost.png")


def not_our_lesson(folder) -> str:
    """Why ``folder`` is not provably a lesson written by :func:`write_lesson`; ``""`` when it is.

    Provably ours: only :data:`LESSON_FILES`, all regular files (no symbolic
    links), with ``lesson.md`` and ``lesson.html`` both there and both carrying
    :data:`LESSON_MARK`. Anything else (a user's ``notes.txt``, their own
    ``field.png`` next to no lesson) makes it not ours to replace.
    """
    folder = Path(folder)
    try:
        names = sorted(os.listdir(folder))
    except OSError as exc:
        return f"cannot list it ({exc.strerror or exc})"
    extra = [n for n in names if n not in LESSON_FILES or (folder / n).is_symlink() or not (folder / n).is_file()]
    if extra:
        more = f" and {len(extra) - 3} more" if len(extra) > 3 else ""
        return f"it holds {', '.join(extra[:3])}{more}, which a lesson does not"
    for name in ("lesson.md", "lesson.html"):
        if name not in names:
            return f"it has no {name}"
        try:
            with open(folder / name, encoding="utf-8", errors="replace") as f:
                head = f.read(4096)
        except OSError as exc:
            return f"cannot read its {name} ({exc.strerror or exc})"
        if LESSON_MARK not in head:
            return f"its {name} was not written by zhangbench explain"
    return ""


def check_lesson_folder(folder) -> None:
    """Refuse, before the work, a lesson folder whose replacement could lose a file of the user's.

    Accepted: a new folder, an empty one, or a lesson of ours (:func:`not_our_lesson`); the rule of
    ``render --out`` (:func:`renderer.writers.check_output_folder`).
    """
    from renderer.writers import check_output_folder  # noqa: PLC0415 (renderer.writers imports OpenCV)

    check_output_folder(folder, not_ours=not_our_lesson, kind="a lesson of ours")


def write_lesson(folder, walked: dict, lang: str = "en", source: str = "") -> tuple[Path, Path]:
    """Write ``lesson.md``, its PNGs and ``lesson.html`` as the folder ``folder``.

    The folder is built beside ``folder`` and moved into place at the end
    (:class:`renderer.writers.StagedFolder`): it must be new, empty or a lesson of
    ours (:func:`check_lesson_folder`), which is replaced whole.

    Returns
    -------
    (lesson.md, lesson.html) paths

    Raises
    ------
    OutputError
        ``folder`` is a file, or a folder holding anything but a lesson of ours.
    """
    from renderer.writers import StagedFolder  # noqa: PLC0415

    folder = Path(folder)
    T = Messages(lang)
    secs = sections(walked, lang, source)
    plots = [("plot_residuals", "residuals.png", residual_plot(walked, lang)),
             ("plot_field", "field.png", field_plot(walked, lang)),
             ("plot_cost", "cost.png", cost_plot(walked, lang))]
    plots = [(T(k), f, png) for k, f, png in plots if png is not None]
    with StagedFolder(folder, not_ours=not_our_lesson, kind="a lesson of ours") as stage:
        for _, fname, png in plots:
            stage.write_bytes(fname, png)
        stage.write_text("lesson.md", LESSON_MARK + "\n" + _md(secs, [(t, f) for t, f, _ in plots]))
        stage.write_text("lesson.html", _html(secs, [(t, p) for t, _, p in plots], lang))
    return folder / "lesson.md", folder / "lesson.html"
