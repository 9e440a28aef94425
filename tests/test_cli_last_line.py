"""Issue 21 item 19: an error (or an interruption) is the last line on stderr, on its own, after every progress
bar was closed; also for the program itself, where a bar left open would be redrawn by its finaliser at exit."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

#: A subcommand that opens a progress bar (and a nested one), warns, and fails inside them without closing them.
FAKE = textwrap.dedent("""
    import sys, types, warnings
    from benchmarks import cli
    from scenes.errors import InputError

    mod = types.ModuleType("zb_fake_command")
    mod.configure = lambda parser: None

    def run(args):
        from tqdm import tqdm
        outer = tqdm(total=10, desc="outer work", file=sys.stderr)
        outer.update(3)
        inner = tqdm(total=5, desc="inner work", file=sys.stderr, leave=False)
        inner.update(1)
        warnings.warn("something looks odd")
        globals()["_keep"] = (outer, inner)  # alive until the interpreter exits
        raise {exc}

    mod.run = run
    sys.modules["zb_fake_command"] = mod
    cli.COMMANDS["fake"] = ("zb_fake_command", "a test command")
    sys.argv = ["zhangbench", "fake"]
    sys.exit(cli.main())
""")


@pytest.mark.parametrize("exc, status, last", [
    ('InputError("the input is bad:\\nsee line 3")', 2, "zhangbench fake: error: the input is bad: see line 3"),
    ("KeyboardInterrupt()", 130, "zhangbench fake: interrupted"),
    ('FileNotFoundError(2, "No such file", "/nowhere/x.json")', 2, "zhangbench fake: error:"),
], ids=["input-error", "interrupt", "missing-file"])
def test_error_is_the_last_line_on_its_own_after_the_bars(exc, status, last):
    proc = subprocess.run([sys.executable, "-c", FAKE.format(exc=exc)], cwd=REPO, capture_output=True, text=True,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert proc.returncode == status, proc.stderr
    err = proc.stderr
    assert err.endswith("\n"), repr(err[-200:])
    lines = err.rstrip("\n").split("\n")
    # The last line is the error alone: no bar drawn onto it (bars redraw with \r) and nothing after it.
    assert lines[-1].startswith(last) and "\r" not in lines[-1] and "%|" not in lines[-1], repr(err[-400:])
    assert "outer work" in err and err.rindex("outer work") < err.rindex(last)  # the bar was closed first
    # The warning before it is kept, as one line of its own (not glued to a bar, no source line).
    assert "zhangbench fake: warning: something looks odd" in _screen_lines(err), repr(err)


def _screen_lines(err: str) -> list[str]:
    """The lines as a terminal shows them: what follows the last carriage return, without ANSI cursor moves."""
    return [re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", ln.split("\r")[-1]).strip() for ln in err.split("\n")]


def test_warnings_during_a_bar_are_lines_of_their_own(tmp_path):
    """calibrate on a folder without boards: each dropped view's warning on its own line, the error last."""
    import cv2
    import numpy as np

    for i in range(3):
        cv2.imwrite(str(tmp_path / f"im{i}.png"), np.full((240, 320), 128, np.uint8))
    code = ("import sys; from benchmarks import cli; "
            f"sys.argv = ['zhangbench', 'calibrate', {str(tmp_path)!r}, '--board', '9x6:0.025']; sys.exit(cli.main())")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert proc.returncode == 2
    lines = [ln for ln in _screen_lines(proc.stderr) if ln]
    warned = [ln for ln in lines if "dropped" in ln and "error" not in ln]
    assert len(warned) == 3 and all(ln.startswith("zhangbench calibrate: warning: ") for ln in warned), proc.stderr
    assert "return detect_image_folder" not in proc.stderr  # no source line of Python's warning format
    assert lines[-1].startswith("zhangbench calibrate: error: ") and "no 9x6 chessboard found" in lines[-1]


@pytest.mark.parametrize("wrapper", ["RuntimeError", "ImportError"])
def test_an_interruption_wrapped_in_another_error_is_still_an_interruption(wrapper):
    """SIGTERM during a C extension's import (OpenEXR's, in a render) came out as ImportError with a traceback."""
    boom = textwrap.dedent(f"""
        def _boom():
            try:
                raise cli.Terminated()
            except cli.Terminated as t:
                raise {wrapper}("initialization failed") from t
    """)
    code = FAKE.format(exc="_boom()").replace("mod.run = run\n", "mod.run = run\n" + boom)
    assert "def _boom" in code
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert proc.returncode == 143 and "Traceback" not in proc.stderr, proc.stderr
    assert _screen_lines(proc.stderr.rstrip("\n"))[-1] == "zhangbench fake: terminated"
