"""The walk-through of :func:`benchmarks.lessons.walk.walk` as text, in one language of the catalogue.

:func:`sections` turns the numbers into sections (a title, the equations it
cites, a sentence, then paragraphs and preformatted blocks); :func:`render`
prints them for a terminal, :mod:`benchmarks.lessons.lesson` as Markdown and
HTML. Numbers are formatted here, once, the same way for every language.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from benchmarks.lessons.messages import Messages
from scenes import lenses

VALUE_NAMES = lenses.LENSES[lenses.DEFAULT].param_names
#: Every parameter name of every lens model (what the refined table may show).
_ALL_VALUE_NAMES = frozenset(n for m in lenses.LENSES.values() for n in m.param_names)


def num(x) -> str:
    """One number, as every output prints it (10 significant digits)."""
    if x is None:
        return "-"
    x = float(x)
    if not math.isfinite(x):
        return "inf" if x > 0 else ("-inf" if x < 0 else "nan")
    return f"{x:.10g}"


def matrix(M, indent: str = "  ") -> list[str]:
    """A matrix (or a vector, as one row) as aligned lines."""
    M = np.atleast_2d(np.asarray(M, float))
    cells = [[num(v) for v in row] for row in M]
    width = max(len(c) for row in cells for c in row)
    return [indent + "[" + "  ".join(c.rjust(width) for c in row) + "]" for row in cells]


#: The equations of each stage, in plain text (mathematics: the same in every language).
EQUATIONS = {
    "homographies": [
        "s [u v 1]^T = H [X Y 1]^T,   H = K [r1 r2 t]",
        "[M^T 1 0 0 0 -u M^T -u; 0 0 0 M^T 1 -v M^T -v] x = 0  ->  L x = 0,  L: 2N x 9",
        "x = argmin |L x|, |x| = 1  ->  H_n;   H = T_image^-1 H_n T_board",
    ],
    "closed_form": [
        "B = K^-T K^-1,   b = [B11 B12 B22 B13 B23 B33]^T",
        "h_i^T B h_j = v_ij^T b,   v_ij = [hi1 hj1, hi1 hj2 + hi2 hj1, hi2 hj2, hi3 hj1 + hi1 hj3, hi3 hj2 + hi2 hj3, hi3 hj3]^T",
        "[v_12^T; (v_11 - v_22)^T] b = 0 per view  ->  V b = 0 (2n x 6),  b = argmin |V b| with |b| = 1",
    ],
    "extrinsics": [
        "lambda = 1 / |K^-1 h1|,  r1 = lambda K^-1 h1,  r2 = lambda K^-1 h2,  r3 = r1 x r2,  t = lambda K^-1 h3",
        "Q = [r1 r2 r3] = U S W^T  ->  R = U W^T = argmin |R - Q|_F, R^T R = I",
    ],
    "distortion_init": [
        "u_obs = u + (u - u0) (k1 r^2 + k2 r^4),   v_obs = v + (v - v0) (k1 r^2 + k2 r^4),   r^2 = x^2 + y^2",
        "D [k1 k2]^T = d  ->  k = (D^T D)^-1 D^T d",
    ],
    "refined": [
        "argmin_(K, k, R_i, t_i)  F = sum_i sum_j |m_ij - m^(K, k1, k2, p1, p2, k3, R_i, t_i, M_j)|^2",
        "(J^T J + lambda diag(J^T J)) d = J^T e,   RMS = sqrt(F / N_points)",
    ],
}


def equations(key: str, coeff_names=lenses.LENSES[lenses.DEFAULT].coeff_names) -> list[str]:
    """The equations of stage ``key``, the refinement's written with the lens's own coefficients (the table's)."""
    bc = ", ".join(lenses.LENSES[lenses.DEFAULT].coeff_names)
    return [e.replace(bc, ", ".join(coeff_names)) if key == "refined" else e for e in EQUATIONS[key]]


def _lens(walked_or_model: dict) -> lenses.LensModel:
    """The lens model of a walk's ``model`` flags (brown_conrady when they name none)."""
    model = walked_or_model.get("model", walked_or_model)
    return lenses.LENSES[model.get("lens", lenses.DEFAULT)]


@dataclasses.dataclass
class Section:
    """One stage: ``blocks`` are ``("para", str)`` or ``("pre", [lines])``."""

    title: str
    cite: str = ""
    text: str = ""
    blocks: list = dataclasses.field(default_factory=list)
    key: str = ""

    def __post_init__(self) -> None:
        if self.key in EQUATIONS and not self.blocks:
            self.pre(["  " + e for e in EQUATIONS[self.key]])

    def para(self, s: str) -> None:
        self.blocks.append(("para", s))

    def pre(self, lines) -> None:
        self.blocks.append(("pre", list(lines)))


def _table(names, rows, header) -> list[str]:
    """Rows of (name, *cells) as aligned columns."""
    out = [[""] + list(header)] + [[n] + list(r) for n, r in zip(names, rows)]
    widths = [max(len(str(r[i])) for r in out) for i in range(len(out[0]))]
    return ["  " + "  ".join(str(c).rjust(w) if j else str(c).ljust(w) for j, (c, w) in enumerate(zip(r, widths)))
            for r in out]


def _values_table(T, values: dict, names, truth=None, error=None, stddev=None, fixed_ok=False) -> list[str]:
    header = [T("col_value")]
    if stddev is not None:
        header.append(T("col_stddev"))
    if truth is not None:
        header += [T("col_truth"), T("col_error")]
    rows = []
    for n in names:
        r = [num(values.get(n))]
        if stddev is not None:
            r.append(num(stddev[n]) if n in stddev else T("fixed"))
        if truth is not None:
            r += [num(truth.get(n)), num((error or {}).get(n))]
        rows.append(r)
    return _table(names, rows, header)


def _refusal(T, sec: Section, refused: dict) -> None:
    sec.para(T("reason", reason=T(f"reason_{refused['reason']}")))
    sec.para(T("detail", message=refused["message"]))


def _appendix_b(T, s: Section, c: dict) -> None:
    """Stage 2 when the full closed form answered: b, B, Appendix B's terms, K."""
    s.para(T("s2_b"))
    s.pre(_table(["B11", "B12", "B22", "B13", "B23", "B33"], [[num(v)] for v in c["b"]], [T("col_value")]))
    s.para(T("s2_B"))
    s.pre(matrix(c["B"]))
    ab = c["appendix_b"]
    s.para(T("s2_appB"))
    s.pre([
        f"  v0     = (B12 B13 - B11 B23) / (B11 B22 - B12^2)       = {num(ab['v0'])}",
        f"  lambda = B33 - (B13^2 + v0 (B12 B13 - B11 B23)) / B11 = {num(ab['lambda'])}",
        f"  alpha  = sqrt(lambda / B11)                          = {num(ab['alpha'])}",
        f"  beta   = sqrt(lambda B11 / (B11 B22 - B12^2))        = {num(ab['beta'])}",
        f"  gamma  = -B12 alpha^2 beta / lambda                  = {num(ab['gamma'])}",
        f"  u0     = gamma v0 / beta - B13 alpha^2 / lambda      = {num(ab['u0'])}",
    ])
    s.para(T("s2_back"))
    s.pre(_values_table(T, c, ("fx", "fy", "cx", "cy", "skew"), c.get("truth"), c.get("error")))
    s.para(T("s2_rms", rms=num(c.get("rms_px"))))
    if "proj_rms_px" in c:
        s.para(T("s2_proj", proj=num(c["proj_rms_px"])))


def _constrained(T, s: Section, c: dict) -> None:
    """Stage 2 when the full closed form failed and the constrained one started the refinement."""
    s.para(T("s2_fallback", why=c["fallback"]))
    s.para(T("s2_back_constrained"))
    s.pre(_values_table(T, c, ("fx", "fy", "cx", "cy", "skew"), c.get("truth"), c.get("error")))
    s.para(T("s2_rms", rms=num(c.get("rms_px"))))
    if "proj_rms_px" in c:
        s.para(T("s2_proj", proj=num(c["proj_rms_px"])))


def sections(walked: dict, lang: str = "en", source: str = "") -> list[Section]:
    """The walk-through as sections in ``lang``: the input, then one section per stage up to a refusal."""
    T = Messages(lang)
    st = walked["stages"]
    view = walked["view"]
    lens = _lens(walked)
    if "initialisation" in st:  # a lens whose closed form does not apply (a fisheye): the pipeline's own start
        shown = []
        if "closed_form" in st:  # a wide lens: the homographies and the closed form's refusal come first
            shown = [_homographies(T, st["homographies"], view), _closed_form(T, st["closed_form"], view)[0]]
        return [_head(T, walked, source), *shown, _initialisation(T, st["initialisation"], walked["refused"], lens),
                _refined(T, st.get("refined"), walked["refused"], lens)]
    out = [_head(T, walked, source), _homographies(T, st["homographies"], view)]
    closed, done = _closed_form(T, st["closed_form"], view)
    out.append(closed)
    if done:
        return out
    out.append(_extrinsics(T, st["extrinsics"], view))
    out.append(_distortion_init(T, st["distortion_init"], lens))
    out.append(_refined(T, st.get("refined"), walked["refused"], lens))
    return out


def _head(T, walked: dict, source: str) -> Section:
    """The input: views, points, image size, model, whether the truth is known, the view shown."""
    st = walked["stages"]
    model = ", ".join(f"{k}={v}" for k, v in walked["model"].items())
    head = Section(T("title", source=source or "-"), key="head")
    head.para(T("input", n_views=walked["n_views"], n_points=walked["n_points"], width=walked["image_size"][0],
                height=walked["image_size"][1], model=model))
    if "initialisation" in st and "homographies" not in st:  # no homography or V shown; the truth beside the refined
        if "proj_rms_px" in st.get("refined", {}):
            head.para(T("truth_known"))
        return head
    if "truth" in st.get("homographies", [{}])[0] or "truth" in st.get("closed_form", {}):
        head.para(T("truth_known"))
    head.para(T("view_chosen", view=walked["view"]))
    return head


def _homographies(T, hom: list, view: str) -> Section:
    """Stage 1: the normalisation, the DLT's singular values and H of the view shown; the RMS of every view."""
    s = Section(T("s1_title"), T("s1_cite"), T("s1_text"), key="homographies")
    hv = next(h for h in hom if h["view"] == view)
    s.para(T("s1_norm", view=view))
    s.pre(["T_board ="] + matrix(hv["T_board"]) + ["T_image ="] + matrix(hv["T_image"]))
    s.para(T("s1_sv", view=view))
    s.pre(matrix(hv["dlt_singular_values"]))
    s.para(T("s1_H", view=view))
    s.pre(matrix(hv["H"]))
    if "truth" in hv:
        s.para(T("s1_H_truth"))
        s.pre(matrix(hv["truth"]["H"]))
        s.para(T("s1_H_err", err=num(hv["error"]["H_rel"])))
    s.para(T("s1_rms", view=view, rms_dlt=num(hv["rms_dlt_px"]), rms=num(hv["rms_px"])))
    s.para(T("s1_all"))
    s.pre(_table([h["view"] for h in hom], [[num(h["rms_dlt_px"]), num(h["rms_px"])] for h in hom],
                 ["DLT", "H"]))
    s.para(T("seed_typo"))
    return s


def _closed_form(T, c: dict, view: str) -> tuple[Section, bool]:
    """Stage 2: N, the view's rows of V, V and its singular values, then b and K (or the fallback, or the
    refusal: then ``True``, the walk-through ends here)."""
    s = Section(T("s2_title"), T("s2_cite"), T("s2_text"), key="closed_form")
    if "N" in c:
        s.para(T("s2_N"))
        s.pre(matrix(c["N"]))
    s.para(T("s2_rows", view=view))
    s.pre(["v_12        ="] + matrix(c["v12"]) + ["v_11 - v_22 ="] + matrix(c["v11_minus_v22"]))
    s.para(T("s2_V", rows=len(c["V"])))
    s.pre(matrix(c["V"]))
    s.para(T("s2_sv"))
    s.pre(matrix(c["V_singular_values"]))
    s.para(T("s2_unknowns", unknowns=", ".join(c["unknowns"])))
    s.pre(matrix(c["VP_singular_values"]))
    s.para(T("s2_cond", cond=num(c["condition_number"]), smallest=num(c["VP_singular_values"][-1])))
    if "refused" in c:
        s.para(T("s2_refused"))
        _refusal(T, s, c["refused"])
        return s, True
    if "fallback" in c:
        _constrained(T, s, c)
    else:
        _appendix_b(T, s, c)
    return s, False


def _extrinsics(T, ext: list, view: str) -> Section:
    """Stage 3: Q and R of the view shown; every view's orthonormality errors and pose (and its error)."""
    s = Section(T("s3_title"), T("s3_cite"), T("s3_text"), key="extrinsics")
    ev = next(e for e in ext if e["view"] == view)
    s.para(T("s3_Q", view=view))
    s.pre(["Q ="] + matrix(ev["Q"]) + ["R ="] + matrix(ev["R"]))
    s.para(T("s3_table"))
    s.pre(_table([e["view"] for e in ext],
                 [[num(e["orthonormality_error"]), num(e["orthonormality_error_after"]),
                   " ".join(num(v) for v in e["rvec"]), " ".join(num(v) for v in e["tvec"])] for e in ext],
                 ["|Q^T Q - I|", "|R^T R - I|", "rvec", "t"]))
    if "error" in ext[0]:
        s.para(T("s3_truth"))
        s.pre(_table([e["view"] for e in ext],
                     [[num(e["error"]["rotation_deg"]), num(e["error"]["translation"])] for e in ext],
                     ["deg", "|dt|"]))
    return s


def _distortion_init(T, d: dict, lens: lenses.LensModel) -> Section:
    """Stage 4: k1, k2 and the RMS they leave (a lens other than brown_conrady: which of its coefficients start at 0)."""
    s = Section(T("s4_title"), T("s4_cite"), T("s4_text"), key="distortion_init")
    s.pre(_values_table(T, d, ("k1", "k2"), d.get("truth"), d.get("error")))
    if lens.name != lenses.DEFAULT:
        estimated = ("k1", "k2")[:max(0, min(2, int(d.get("n_radial", 2))))]
        s.para(T("s4_lens", lens=lens.name, coeffs=" ".join(lens.coeff_names), estimated=" ".join(estimated) or "-",
                 zero=" ".join(n for n in lens.coeff_names if n not in estimated)))
    s.para(T("s4_rms", rms=num(d["rms_px"])))
    if "proj_rms_px" in d:
        s.para(T("s4_proj", proj=num(d["proj_rms_px"])))
    return s



def _initialisation(T, ini: dict | None, refused: dict | None, lens: lenses.LensModel) -> Section:
    """Stages 2-4 for a lens whose closed form does not apply (a fisheye, or a wide lens's raw points the closed
    form refused): the pipeline's own start."""
    if lens.family == "angle":
        s = Section(T("fe_title"), "", T("fe_text"), key="initialisation")
    else:
        s = Section(T("fe_title_refused"), "", T("fe_text_refused", lens=lens.name), key="initialisation")
    if ini is None:
        _refusal(T, s, refused)
        return s
    s.para(T("fe_method", method=ini["method"], f=num(ini["equidistant_focal_px"])))
    s.pre([f"  {k:>4} = {num(ini[k])}" for k in ("fx", "fy", "cx", "cy")]
          + [f"  {k:>4} = {num(v)}" for k, v in ini["dist_initial"].items()])
    return s


def _refined(T, r: dict | None, refused: dict | None, lens: lenses.LensModel) -> Section:
    """Stage 5: the cost per iteration, the stopping rule, the final values (or the refusal); any lens."""
    s = Section(T("s5_title"), T("s5_cite"), T("s5_text"), key="refined",
                blocks=[("pre", ["  " + e for e in equations("refined", lens.coeff_names)])])
    if r is None:
        s.para(T("s5_refused"))
        _refusal(T, s, refused)
        return s
    s.para(T("s5_cost"))
    s.pre([f"  {i:3d}  {num(cst)}" for i, cst in enumerate(r["cost_history"])])
    s.para(T("s5_stop", iterations=r["iterations"], status=T("converged") if r["converged"] else T("not_converged"),
             message=r["message"]))
    s.para(T("s5_final"))
    names = [n for n in r if n in _ALL_VALUE_NAMES]  # the camera's own parameters, in its table's order
    s.pre(_values_table(T, r, names, r.get("truth"), r.get("error"), stddev=r["stddev"]))
    if "board_warp_m" in r:
        sd = r.get("board_warp_stddev_m", [math.nan, math.nan])
        s.para(T("s5_warp", x=num(1e3 * r["board_warp_m"][0]), sx=num(1e3 * sd[0]),
                 y=num(1e3 * r["board_warp_m"][1]), sy=num(1e3 * sd[1])))
    s.para(T("s5_rms", rms=num(r["rms_px"])))
    s.para(T("s5_twin"))
    if "proj_rms_px" in r:
        s.para(T("s5_true", rms_true=num(r.get("rms_true_px")), proj=num(r["proj_rms_px"]),
                 pmax=num(r["proj_max_px"])))
    return s


def render(secs: list[Section]) -> str:
    """Sections as terminal text."""
    lines = []
    for s in secs:
        lines.append(s.title)
        lines.append("=" * min(78, max(len(s.title), 8)))
        if s.cite:
            lines.append(s.cite)
        if s.text:
            lines.append(s.text)
        for kind, body in s.blocks:
            lines.extend(body if kind == "pre" else [body])
        lines.append("")
    return "\n".join(lines)
