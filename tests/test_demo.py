"""``zhangbench demo`` on a tiny render: every calibrator in one table; an unavailable one is reported, not dropped."""

from __future__ import annotations

import re

import pytest

from benchmarks.cli import main

TINY = ["--views", "5", "--size", "320x240", "--spp", "4"]


@pytest.fixture(scope="module")
def demo_out(tmp_path_factory):
    return tmp_path_factory.mktemp("demo")


def test_demo_prints_one_table_for_every_calibrator(demo_out, capsys):
    assert main(["demo", "--out", str(demo_out)] + TINY) == 0
    text = capsys.readouterr().out
    header = next(line for line in text.splitlines() if "truth" in line)
    assert header.split() == ["truth", "zhang", "opencv", "mrcal"]
    fx = next(line for line in text.splitlines() if line.startswith("fx [px]")).split()[2:]
    # 5 views at 320 x 240 (fx = 250 px), sub-pixel corners: every focal length within 2 % of the
    # truth (the calibrators' own stddev is ~0.3 % here; a wrong pipeline is off by tens of percent).
    for v in fx:
        if v not in ("unavailable", "failed"):
            assert abs(float(v) - 250.0) < 5.0
    assert (demo_out / "observations.json").is_file()
    assert (demo_out / "calibration_zhang.json").is_file() and (demo_out / "calibration_opencv.json").is_file()
    assert re.search(r"detection error: bias \(.*\) px, RMS [0-9.e-]+ px over \d+ corners", text)


def test_demo_reports_an_unavailable_calibrator(demo_out, capsys, monkeypatch):
    import calib.calibrators.registry

    real = calib.calibrators.registry.available_methods
    monkeypatch.setattr(calib.calibrators.registry, "available_methods",
                        lambda: {**real(), "mrcal": "mrcal-calibrate-cameras not found (test)"})
    assert main(["demo", "--out", str(demo_out)] + TINY) == 0  # the render is cached by now
    text = capsys.readouterr().out
    assert "mrcal: unavailable: mrcal-calibrate-cameras not found (test)" in text
    assert "unavailable" in next(line for line in text.splitlines() if line.startswith("fx [px]"))


def test_demo_bound_prints_the_bound_as_a_column(demo_out, capsys):
    assert main(["demo", "--out", str(demo_out), "--bound"] + TINY) == 0  # the render is cached by now
    text = capsys.readouterr().out
    header = next(line for line in text.splitlines() if "truth" in line)
    assert header.split()[:2] == ["truth", "crlb_std"]
    crlb_fx = float(next(line for line in text.splitlines() if line.startswith("fx [px]")).split()[3])
    assert 0 < crlb_fx < 1.0  # a bound on fx of 5 views at 250 px: hundredths of a pixel
    assert re.search(r"rendering error / sensor noise [0-9.e+-]+, moving an efficient estimate by up to "
                     r"[0-9.e+-]+ crlb_std", text)


def test_demo_bad_size(capsys):
    assert main(["demo", "--size", "big"]) == 2
    assert "--size must be WxH" in capsys.readouterr().err
