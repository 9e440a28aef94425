"""Issue 21 item 19: an error (or an interruption) is the last line on stderr, on its own, after every progress
bar was closed; also for the program itself, where a bar left open would be redrawn by its finaliser at exit."""

from __future__ import annotations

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
    assert "something looks odd" in err  # the warning before it is kept
