"""The one safe writer (scenes/io.py): never renames over what is not a regular file, OS errors as one line.

Issue 11, items 4 and 18. Special files are made in tmp_path (never /dev, /sys, /proc).
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys

import pytest

from scenes.errors import InputError, MissingFileError, OutputError
from scenes.io import (atomic_write_bytes, check_output_file, is_stale, make_dir, owner_tag, read_json,
                       sweep_stale, write_json)


def test_a_fifo_is_refused_and_left_a_fifo(tmp_path):
    """Item 18: the old writer renamed its temporary file over a FIFO (or a device node, as root)."""
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(OutputError, match="not a regular file") as e:
        write_json(fifo, {"a": 1})
    assert str(fifo) in str(e.value) and "'-'" in str(e.value)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert sorted(os.listdir(tmp_path)) == ["pipe"]  # no temporary file left beside it


def test_a_folder_a_path_under_a_file_and_a_missing_permission_are_one_line_errors(tmp_path):
    """Item 4: IsADirectoryError / NotADirectoryError / PermissionError escaped as tracebacks."""
    (tmp_path / "dir").mkdir()
    with pytest.raises(OutputError, match="is a folder"):
        write_json(tmp_path / "dir", {})
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="is a file, not a folder") as e:
        write_json(tmp_path / "file" / "out.json", {})
    assert str(tmp_path / "file") in str(e.value)
    with pytest.raises(OutputError, match="exists and is not a folder"):
        make_dir(tmp_path / "file")
    assert (tmp_path / "file").read_text() == "x"


def test_a_symbolic_link_is_followed_and_kept(tmp_path):
    real = tmp_path / "real.json"
    real.write_text("{}")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    write_json(link, {"b": 2})
    assert link.is_symlink() and json.loads(real.read_text()) == {"b": 2}


def test_dash_is_standard_output(tmp_path, capsys):
    write_json("-", {"c": 3})
    assert json.loads(capsys.readouterr().out) == {"c": 3}
    check_output_file("-")
    assert os.listdir(tmp_path) == []


def test_a_regular_file_is_replaced_atomically(tmp_path):
    p = tmp_path / "x.json"
    p.write_text("old")
    write_json(p, [1])
    assert json.loads(p.read_text()) == [1] and sorted(os.listdir(tmp_path)) == ["x.json"]


def test_read_json_errors_are_input_errors(tmp_path):
    """Item 10's cause: a malformed file raised a bare ValueError, which the CLI printed as a traceback."""
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        read_json(bad)
    with pytest.raises(MissingFileError):
        read_json(tmp_path / "absent.json")
    with pytest.raises(InputError, match="is a folder"):
        read_json(tmp_path)
    nan = tmp_path / "nan.json"
    nan.write_text('{"x": NaN}')
    with pytest.raises(InputError, match="NaN"):
        read_json(nan)


def test_temporary_files_of_dead_processes_are_swept(tmp_path):
    """Item 13's cause: temporary names now carry <host>-<pid>; those of dead processes go at the next write."""
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    host = owner_tag().rsplit("-", 1)[0]
    stale = tmp_path / f".x.json.{host}-{pid}.abc.tmp"
    live = tmp_path / f".x.json.{owner_tag()}.def.tmp"
    other = tmp_path / f".x.json.otherhost-{pid}.ghi.tmp"
    for p in (stale, live, other):
        p.write_text("")
    assert is_stale(stale.name) and not is_stale(live.name) and not is_stale(other.name)
    write_json(tmp_path / "x.json", {})
    assert not stale.exists() and live.exists() and other.exists()
    assert sweep_stale(tmp_path, ".x.json.", ".tmp") == []


def test_an_os_refusal_while_writing_names_the_path_and_reason(tmp_path, monkeypatch):
    """What `-o /sys/...` meets (tested without touching /sys): the OS refuses the temporary file."""
    import tempfile

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(OutputError, match=r"cannot write .*out\.json: Permission denied"):
        write_json(tmp_path / "out.json", {})
    assert os.listdir(tmp_path) == []


def test_a_device_node_is_refused_and_kept(tmp_path):
    """Item 18 as reported: `detect DS -o /dev/full` (as root) replaced the device node with a JSON file.

    The node is made in tmp_path (major 1, minor 7 is /dev/full's); it is never opened.
    """
    node = tmp_path / "full"
    try:
        os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, 7))
    except (PermissionError, OSError) as exc:
        pytest.skip(f"cannot make a device node here (needs root): {exc}")
    with pytest.raises(OutputError, match="not a regular file"):
        write_json(node, {"a": 1})
    assert stat.S_ISCHR(os.lstat(node).st_mode) and os.listdir(tmp_path) == ["full"]
