"""A pytest plugin (registered as the ``pytest11`` entry point ``zhangbench``): the ``zhangbench_regress`` fixture.

A project that depends on zhangbench writes one test::

    def test_accuracy(zhangbench_regress):
        zhangbench_regress("mycal", baseline="tests/zb_baseline.json")

``mycal`` is anything ``zhangbench regress --calibrator`` takes (a registered
name, a ``zhangbench.calibrators`` entry point, ``cmd:'PROG {observations}
{output}'``). The test fails with the same ``REGRESSION:`` lines as the
command. ``pytest --zhangbench-update`` (or ``ZHANGBENCH_UPDATE=1``) writes
the baseline instead, creating it the first time. Keyword arguments:
``studies`` (default ``("regress_oracle",)``: no rendering), ``detector``,
``label``, ``workers``, ``junit``, ``summary``.

This module is imported by every pytest run in an environment where
zhangbench is installed, so it imports nothing heavy until the fixture runs.
"""

from __future__ import annotations

import os

import pytest

from scenes.errors import InputError


def pytest_addoption(parser):
    group = parser.getgroup("zhangbench")
    group.addoption("--zhangbench-update", action="store_true", default=False,
                    help="zhangbench_regress: write the baselines instead of checking against them")


@pytest.fixture
def zhangbench_regress(request, tmp_path):
    """Call ``zhangbench_regress(calibrator, baseline=FILE, **options)``; fails the test on any regression.

    Returns
    -------
    benchmarks.regress.Outcome
        ``status``, ``checks`` (every comparison), ``regressions`` (the lines).
    """
    update_all = request.config.getoption("--zhangbench-update") or os.environ.get("ZHANGBENCH_UPDATE", "") not in ("", "0")

    def check(calibrator: str, baseline, studies=("regress_oracle",), detector=None, label=None, workers=None,
              junit=None, summary=None, update=None):
        from benchmarks.regress import regress_calibrator  # noqa: PLC0415 (a pytest plug-in: loaded by every pytest run, ~0.7 s)

        if isinstance(studies, str):
            studies = tuple(s.strip() for s in studies.split(",") if s.strip())
        try:
            out = regress_calibrator(calibrator, baseline, studies, detector=detector, label=label,
                                     update=update_all if update is None else update, workers=workers,
                                     cache_dir=tmp_path / "render-cache", out=tmp_path / "runs",
                                     junit=junit, summary=summary, progress=False)
        except InputError as exc:
            pytest.fail(f"zhangbench regress: error: {exc}", pytrace=False)
        if out.status != 0:
            pytest.fail("\n".join(f"REGRESSION: {line}" for line in out.regressions)
                        + f"\nzhangbench regress: {len(out.regressions)} regression(s) against {baseline}", pytrace=False)
        return out

    return check
