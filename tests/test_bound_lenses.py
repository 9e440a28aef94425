"""The image-level bound for every lens model of the table (scenes.lenses): rational, thin_prism, fisheye.

The sharp board's analytic Jacobian (calib.photometric.coverage) takes its layout and its lens
derivatives from the table; these checks hold it to central differences of the area and to the
independent clipping bound of tests/test_sharp_bound.py, per lens, and drive ``zhangbench bound`` on
rendered non-Brown-Conrady datasets.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from calib.photometric.coverage import all_names, sharp_board
from calib.result import DEFAULT_MODEL
from calib.uncertainty.bound import free_intrinsics
from scenes.camera import Camera, project
from tests.test_sharp_bound import LEVELS, POSES, TARGET, WINDOW, _step, analytic_over_clipping_crlb_std

# The cameras of tests/test_sharp_bound.py's Brown-Conrady one, with each other lens: the coefficients
# of benchmarks/model_mismatch.py's wide rational lens (its k4 0.62 makes the denominator matter) and
# library fisheye's; at these views (theta up to ~0.5 rad) each term moves the edges by 0.1-5 px.
_K = dict(image_size=(200, 150), fx=160.0, fy=161.0, cx=101.3, cy=74.2, skew=0.0)
_RATIONAL = (0.3, -0.05, 0.0012, -0.0009, 0.002, 0.62, 0.02, 0.004)
CAMERAS = {
    "rational": Camera(**_K, dist=_RATIONAL, model="rational"),
    "thin_prism": Camera(**_K, dist=_RATIONAL + (0.0015, -0.0004, -0.0011, 0.0003), model="thin_prism"),
    "fisheye": Camera(**_K, dist=(-0.013, -0.0054, 0.0012, -0.0005), model="fisheye"),
}


@pytest.mark.parametrize("lens,name,h", [
    ("rational", "k1", 1e-7), ("rational", "k4", 1e-7), ("rational", "k6", 1e-7), ("rational", "fx", 1e-5),
    ("thin_prism", "s1", 1e-7), ("thin_prism", "s4", 1e-7), ("thin_prism", "k5", 1e-7),
    ("fisheye", "k1", 1e-7), ("fisheye", "k4", 1e-7), ("fisheye", "cx", 1e-5), ("fisheye", "rvec_y", 1e-7),
    ("fisheye", "tvec_z_m", 1e-8),
])
def test_analytic_derivative_is_the_derivative_of_the_area(lens, name, h):
    # As tests/test_sharp_bound.py's Brown-Conrady check (the same steps, moving the edges by <= 1e-5 px,
    # the same 2e-5 of the norm: kinks on a few pixels err by ~ the step's motion, a wrong term is O(1)).
    camera = CAMERAS[lens]
    rvec, tvec = POSES[1]
    _, jac, _ = sharp_board(camera, TARGET, rvec, tvec, levels=LEVELS, window=WINDOW)
    a = jac[..., all_names(camera).index(name)]

    def ev(d):
        c, r, t = _step(camera, rvec, tvec, name, d)
        return sharp_board(c, TARGET, r, t, levels=LEVELS, window=WINDOW)[0]

    fd = (ev(h) - ev(-h)) / (2 * h)
    assert np.linalg.norm(a) > 0
    assert np.linalg.norm(fd - a) <= 2e-5 * np.linalg.norm(a)


@pytest.mark.parametrize("lens,flags", [
    ("fisheye", {"radial": 2}),                              # k1 k2 of Kannala-Brandt
    ("thin_prism", {"radial": 2, "tangential": False}),     # k1 k2 through the rational denominator, s1..s4
])
def test_sharp_bound_matches_an_independent_clipping_bound(lens, flags):
    # tests/test_sharp_bound.py's independent bound (each edge pixel's radiance by clipping the projected
    # squares, 8 chords a side, by the pixel; derivatives by central differences moving the image by
    # 1e-3 px), with the lens's own projection (scenes.camera.project -> the table). Its error budget is
    # that test's (chords 0.6-2 % on the outer columns, kinks, the probe's missed 0.5 %), so the same
    # 0.9-1.1; a lens column of the wrong layout or a wrong lens derivative is off by far more (a
    # swapped coefficient moves the edges by a different pattern: the Schur complement changes by O(1)).
    camera = CAMERAS[lens]
    model = {**DEFAULT_MODEL, "lens": lens, "tangential": bool(camera.lens.tangential), **flags}
    names = free_intrinsics(model)
    assert set(names) - {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"} == set(camera.lens.prism)
    ratios = analytic_over_clipping_crlb_std(camera, model)
    print(f"{lens}: analytic / clipping crlb_std:", {n: round(r, 3) for n, r in ratios.items()})
    assert all(0.9 < r < 1.1 for r in ratios.values()), ratios


@pytest.fixture(scope="module")
def fisheye_dataset(tmp_path_factory):
    """The library fisheye (scenes/library/fisheye.toml) at 320 x 256, 4 views, 4 spp."""
    from benchmarks.cli import main  # noqa: PLC0415

    out = tmp_path_factory.mktemp("fish") / "ds"
    assert main(["render", "fisheye", "--out", str(out), "--views", "4", "--size", "320x256", "--spp", "4",
                 "--no-exr", "--quiet"]) == 0
    return out


def test_bound_cli_takes_the_datasets_lens(fisheye_dataset, tmp_path, capsys):
    from benchmarks.cli import main  # noqa: PLC0415

    out = tmp_path / "bound.json"
    assert main(["bound", str(fisheye_dataset), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    b = json.loads(out.read_text())
    assert b["model"]["lens"] == "fisheye"
    assert list(b["crlb_std"]) == ["fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"]
    assert all(v > 0 and np.isfinite(v) for v in b["crlb_std"].values())
    assert "k4" in text and "-0.000500" in text  # the table prints the true k4 beside its bound
    # --radial takes the fisheye's own radial terms; the fixed ones are absent
    out2 = tmp_path / "bound2.json"
    assert main(["bound", str(fisheye_dataset), "--radial", "2", "-o", str(out2)]) == 0
    assert list(json.loads(out2.read_text())["crlb_std"]) == ["fx", "fy", "cx", "cy", "k1", "k2"]


def _assert_refused(argv, needle, capsys, after_progress: bool = False):
    """One line on stderr naming ``needle``, exit 2, no traceback (``after_progress``: besides the progress bar
    of work that had to be done to find the problem)."""
    from benchmarks.cli import main  # noqa: PLC0415

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    if after_progress:
        err = [e for e in err if not e.startswith(f"{argv[0]}:")]
    assert len(err) == 1 and err[0].startswith(f"zhangbench {argv[0]}: error: ") and needle in err[0], err


def test_bound_refuses_another_lens(fisheye_dataset, capsys):
    _assert_refused(["bound", str(fisheye_dataset), "--lens", "rational"], "camera.model = fisheye", capsys)


def test_a_fisheye_bilinear_boards_bound_is_looser_than_the_sharp_boards(fisheye_dataset, tmp_path, capsys):
    # the bilinear board's Jacobians are the sensor's AD of the fisheye (tests/test_jacobian_lenses.py checks
    # them against central differences); a ramp one texel wide carries less information than a sharp edge
    # (benchmarks/bound.py: 2-4x the sharp board's std on the default spec), so every std is larger
    from benchmarks.cli import main  # noqa: PLC0415

    bil = tmp_path / "bil"
    bil.mkdir()
    spec = (fisheye_dataset / "spec.toml").read_text().replace("[target]\n", '[target]\nmodel = "bilinear"\n')
    assert 'model = "bilinear"' in spec
    (bil / "spec.toml").write_text(spec)
    (bil / "ground_truth.json").write_text((fisheye_dataset / "ground_truth.json").read_text())
    outs = {}
    for name, ds in (("sharp", fisheye_dataset), ("bilinear", bil)):
        outs[name] = tmp_path / f"{name}.json"
        assert main(["bound", str(ds), "-o", str(outs[name])]) == 0
    sharp, bilinear = (json.loads(outs[n].read_text()) for n in ("sharp", "bilinear"))
    assert bilinear["board_model"] == "bilinear" and bilinear["jacobian_spp"] == 4
    assert list(bilinear["crlb_std"]) == list(sharp["crlb_std"]) == ["fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"]
    ratios = {n: bilinear["crlb_std"][n] / sharp["crlb_std"][n] for n in sharp["crlb_std"]}
    assert all(1.2 < r < 6 for r in ratios.values()), ratios


def test_rendered_jacobian_params_follow_the_lens():
    # renderer.jacobian names a camera's columns from the table: a rational camera has k4..k6, and the
    # brown_conrady list is the default lens's layout
    from renderer import jacobian as J  # noqa: PLC0415 (Mitsuba)

    cam = CAMERAS["rational"]
    assert J.all_params(cam)[:13] == cam.param_names
    assert J.INTRINSIC_PARAMS == ("fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3")
    stepped, _, _ = J.apply_step(cam, (0, 0, 0), (0, 0, 0.3), "k5", 0.01)
    assert stepped.dist[6] == pytest.approx(_RATIONAL[6] + 0.01) and stepped.dist[:6] == cam.dist[:6]
    with pytest.raises(J.JacobianError, match="of a fisheye camera"):
        J.check_params(("p1",), CAMERAS["fisheye"])
    assert J.check_params(("k4", "rvec_x"), CAMERAS["fisheye"]) == ("k4", "rvec_x")


def test_dataset_with_another_lens_in_the_model_dict_is_refused():
    from benchmarks.bound import lens_flags  # noqa: PLC0415
    from scenes.errors import InputError  # noqa: PLC0415

    cam = CAMERAS["fisheye"]
    assert lens_flags(cam, {}) == {"lens": "fisheye", "radial": 4, "tangential": False}
    assert lens_flags(cam, {"lens": "fisheye", "radial": 2}) == {"lens": "fisheye", "radial": 2}
    with pytest.raises(InputError, match="camera.model = fisheye"):
        lens_flags(cam, {"lens": "brown_conrady"})
    bc = dataclasses.replace(cam, model="brown_conrady", dist=(0.0,) * 5)
    assert lens_flags(bc, {"radial": 3}) == {"radial": 3, "lens": "brown_conrady"}


def test_a_rational_datasets_bound(tmp_path, capsys):
    # scenes/library/default.toml with a rational lens (k4..k6 small), 320 x 240, 5 views: all six radial
    # terms are not determined (numerator and denominator trade off on this field): one line that says
    # so and how to hold some; with k4..k6 held the bound has every other column
    from benchmarks.cli import main  # noqa: PLC0415

    text = (Path(__file__).resolve().parents[1] / "scenes" / "library" / "default.toml").read_text()
    text, n = re.subn(r"\ndist = \[[^]]*\]", '\nmodel = "rational"\ndist = [-0.25, 0.08, 0.0006, -0.0004, -0.01, '
                      '0.02, -0.01, 0.003]', text, count=1)
    assert n == 1
    spec = tmp_path / "rational.toml"
    spec.write_text(text)
    ds = tmp_path / "ds"
    assert main(["render", str(spec), "--out", str(ds), "--views", "5", "--size", "320x240", "--spp", "4",
                 "--no-exr", "--quiet"]) == 0
    _assert_refused(["bound", str(ds)], "hold some with --radial N", capsys, after_progress=True)
    out = tmp_path / "b.json"
    assert main(["bound", str(ds), "--radial", "3", "-o", str(out)]) == 0
    b = json.loads(out.read_text())
    assert b["model"]["lens"] == "rational" and b["model"]["radial"] == 3
    assert list(b["crlb_std"]) == ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"]
