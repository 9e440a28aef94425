"""Safe file writing and reading, used by every writer and reader in zhangbench.

Writing (:func:`atomic_write_bytes` and the text/JSON variants on top of it):

- ``"-"`` writes to standard output;
- otherwise the data goes to a temporary file in the destination folder, which
  is renamed over the target, so a crash never leaves a half-written file;
- only a regular file or nothing is ever renamed over: a folder, a device, a
  FIFO or a socket is refused (:class:`scenes.errors.OutputError`); a symbolic
  link is followed, so the file it points to is replaced and the link kept;
- every OS error (no permission, a read-only file system, a path under a
  file, a full disk) becomes an :class:`OutputError` naming the path and the
  reason, never a traceback.

Temporary files and staging folders carry their owner (``<host>-<pid>``) in
their name (:func:`owner_tag`), so a later run can tell the leftovers of a
killed process (:func:`is_stale`) from those of one still running, and sweeps
them (:func:`sweep_stale`).
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import socket
import stat
import sys
import tempfile
from pathlib import Path
from typing import Any

from scenes.errors import InputError, MissingFileError, OutputError

#: The file name that means standard output.
STDOUT = "-"


# --------------------------------------------------------------------- owners


def owner_tag() -> str:
    """``<host>-<pid>`` of this process, for the names of temporary files and folders."""
    host = re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname()) or "host"
    return f"{host}-{os.getpid()}"


_TAG = re.compile(r"\.(?P<host>[A-Za-z0-9_]+)-(?P<pid>\d+)\.")


def is_stale(name: str) -> bool:
    """Whether a temporary file or folder named with :func:`owner_tag` belongs to a dead process of this host.

    Names of other hosts (a shared file system) and names without a tag are
    never stale: their owner cannot be checked from here.
    """
    host = owner_tag().rsplit("-", 1)[0]
    for m in _TAG.finditer(name):
        if m.group("host") != host:
            continue
        pid = int(m.group("pid"))
        if pid == os.getpid():
            return False
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except (PermissionError, OverflowError):
            return False
        return False
    return False


def sweep_stale(folder: str | os.PathLike, prefix: str, suffix: str) -> list[Path]:
    """Delete ``folder/<prefix>*<suffix>`` files and folders left by dead processes of this host (:func:`is_stale`).

    Returns the paths removed. Errors (a vanished entry, no permission) are ignored:
    sweeping is a courtesy, never a reason to fail.
    """
    removed = []
    try:
        entries = os.listdir(folder)
    except OSError:
        return removed
    for name in entries:
        if not (name.startswith(prefix) and name.endswith(suffix)) or not is_stale(name):
            continue
        p = Path(folder) / name
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
        except OSError:
            pass
    return removed


# --------------------------------------------------------------------- errors


def os_error(path: str | os.PathLike, exc: OSError, doing: str = "write") -> OutputError:
    """An :class:`OutputError` for ``exc``, naming ``path`` and the reason in words."""
    path = Path(path)
    if isinstance(exc, NotADirectoryError) or exc.errno == errno.ENOTDIR:
        for parent in [path, *path.parents]:
            if parent.exists() and not parent.is_dir():
                return OutputError(f"cannot {doing} {path}: {parent} is a file, not a folder")
    if isinstance(exc, IsADirectoryError):
        return OutputError(f"cannot {doing} {path}: it is a folder")
    reason = exc.strerror or str(exc)
    return OutputError(f"cannot {doing} {path}: {reason}")


def make_dir(path: str | os.PathLike, what: str = "output folder") -> Path:
    """Create the folder ``path`` (and its parents) if needed; refuse a path that is not a folder.

    Raises
    ------
    OutputError
        ``path`` (or a parent) exists and is not a folder, or the OS refuses (naming the reason).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{what} {path} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"{what} {path} exists and is not a folder") from None
    except OSError as exc:
        raise os_error(path, exc, "create the folder") from None
    return path


def _lstat(p: Path):
    """``os.lstat(p)``, None when nothing is there; any other OS error as an :class:`OutputError` naming ``p``."""
    try:
        return os.lstat(p)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise os_error(p, exc) from None


def output_target(path: str | os.PathLike, what: str = "output") -> Path:
    """The file a write to ``path`` will replace, checked before any work is done.

    A symbolic link is followed (its target is written, the link kept). The
    target must be absent or a regular file; its folder must exist or be
    creatable (nothing is created here).

    Raises
    ------
    OutputError
        ``path`` is a folder, a device, a FIFO or a socket, or lies under a file
        or somewhere the OS refuses; the message names the path and the reason.
    """
    p = Path(path)
    if str(path) == "":
        raise OutputError(f"{what}: empty file name")
    st = _lstat(p)
    if st is not None and stat.S_ISLNK(st.st_mode):  # a symbolic link: its target is what gets written
        p = Path(os.path.realpath(p))
        st = _lstat(p)
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise OutputError(f"{what} {path} is a folder; give a file name")
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(
                f"{what} {path} is not a regular file (a device, FIFO or socket); refusing to replace it"
                f" (use '{STDOUT}' for standard output)"
            )
    for parent in p.parents:  # the first ancestor that exists must be a folder
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"cannot write {path}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK) and parent == p.parent:
                raise OutputError(f"cannot write {path}: no permission to write in {parent}")
            break
    return p


def check_output_file(path: str | os.PathLike | None, what: str = "output") -> None:
    """Refuse an unusable ``-o``/``--json`` target up front (``None`` and ``"-"`` are fine)."""
    if path is None or str(path) == STDOUT:
        return
    output_target(path, what)


# -------------------------------------------------------------------- writing


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file + rename); ``"-"`` is standard output.

    Raises
    ------
    OutputError
        See :func:`output_target`; also any OS error while writing, naming the path.
    """
    if str(path) == STDOUT:
        out = sys.stdout
        out.flush()
        buf = getattr(out, "buffer", None)
        if buf is not None:
            buf.write(data)
            buf.flush()
        else:  # e.g. pytest's captured text stream
            out.write(data.decode("utf-8", errors="replace"))
            out.flush()
        return Path(STDOUT)
    target = output_target(path)
    make_dir(target.parent, "output folder")
    sweep_stale(target.parent, f".{target.name}.", ".tmp")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.{owner_tag()}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise os_error(target, exc) from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; give the file the usual mode
        target = output_target(path)  # checked again: the target may have changed meanwhile
        os.replace(tmp, target)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):
            raise os_error(target, exc) from None
        raise
    return target


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def json_default(obj: Any) -> Any:
    """``json.dumps``'s ``default``: a read-only mapping (e.g. :class:`calib.model.Model`) is written as its dict."""
    from collections.abc import Mapping  # noqa: PLC0415

    if isinstance(obj, Mapping):
        return dict(obj)
    raise TypeError(f"Object of type {obj.__class__.__name__} is not JSON serializable")


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented JSON, atomically. Floats keep full precision (repr)."""
    return atomic_write_text(path, json.dumps(obj, indent=1, allow_nan=False, default=json_default) + "\n")


# -------------------------------------------------------------------- reading


def read_json(path: str | os.PathLike, what: str = "file") -> Any:
    """Read JSON from ``path``.

    Raises
    ------
    MissingFileError
        The file does not exist (also a ``FileNotFoundError``).
    InputError
        A folder, an unreadable file or malformed JSON, naming the file.
        Non-standard ``NaN``/``Infinity`` tokens are refused too.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{what} {path} is a folder, not a file")
    if not path.exists():
        raise MissingFileError(f"{what} not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not valid JSON (not UTF-8 text: {exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise InputError(f"{what} {path}: cannot read ({exc.strerror or exc})") from None
    try:
        return json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    except ValueError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")
