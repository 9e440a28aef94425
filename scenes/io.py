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

Reading (:func:`read_json`, :func:`load_yaml`, :func:`load_toml`) turns every
parse failure, nesting too deep for the parser included, into an
:class:`scenes.errors.InputError` naming the file; the values in what was read
go through the one set of checks every reader uses (:func:`number`,
:func:`integer`, :func:`flag`, :func:`numbers`), which name the key and say
what was expected (a 400-digit integer, ``1e999``, ``true`` or ``"2"`` where a
number belongs are refused, never converted).

Temporary files and staging folders carry their owner (``<host>-<pid>``) in
their name (:func:`owner_tag`), so a later run can tell the leftovers of a
killed process (:func:`is_stale`) from those of one still running, and sweeps
them (:func:`sweep_stale`).
"""

from __future__ import annotations

import errno
import json
import math
import numbers as _numbers
import os
import re
import shutil
import socket
import stat
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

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


def output_target(path: str | os.PathLike, what: str = "output", inputs=()) -> Path:
    """The file a write to ``path`` will replace, checked before any work is done.

    A symbolic link is followed (its target is written, the link kept). The
    target must be absent or a regular file; its folder must exist or be
    creatable (nothing is created here); its name must fit the file system
    (the temporary file beside it always does, :func:`temp_prefix`); it must
    not be one of ``inputs`` (files the same command reads, or folders it
    reads from: no file already inside those is replaced).

    Raises
    ------
    OutputError
        ``path`` is a folder (or ends in ``/``), a device, a FIFO or a socket,
        a name too long, an input of the command, or lies under a file or
        somewhere the OS refuses; the message names the path and the reason.
    """
    p = Path(path)
    if str(path) == "":
        raise OutputError(f"{what}: empty file name")
    if str(path).endswith(("/", os.sep)) or p.name in ("", ".", ".."):
        raise OutputError(f"{what} {path} names a folder; give a file name")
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
    limit = _name_max(p.parent)
    if len(os.fsencode(p.name)) > limit:
        raise OutputError(f"{what} {path}: the file name is {len(os.fsencode(p.name))} bytes, longer than the "
                          f"{limit} this file system allows")
    _refuse_inputs(p, path, what, inputs)
    return p


def _name_max(folder: Path) -> int:
    """The longest file name (bytes) the file system of ``folder`` (or its first existing ancestor) takes."""
    for d in [folder, *folder.parents]:
        try:
            return int(os.pathconf(d, "PC_NAME_MAX"))
        except (OSError, ValueError):
            continue
    return 255


def temp_prefix(name: str, folder: str | os.PathLike = ".", suffix: str = ".tmp") -> str:
    """The prefix of the temporary file (or folder) written beside ``name``, short enough for the file system.

    ``.<name>.<owner_tag>.``, with ``name`` cut (at a character boundary) so that the whole
    temporary name (prefix, mkstemp's 8 random characters and ``suffix``) fits ``PC_NAME_MAX``.
    """
    tag = owner_tag()
    room = _name_max(Path(folder)) - len(os.fsencode(f"..{tag}.")) - 8 - len(os.fsencode(suffix))
    cut = name
    while len(os.fsencode(cut)) > room and cut:
        cut = cut[:-1]
    return f".{cut}.{tag}."


def _refuse_inputs(target: Path, given, what: str, inputs) -> None:
    """Refuse ``target`` when it is one of ``inputs`` or lies in an input folder (a command never writes over what it reads)."""
    real = Path(os.path.realpath(target))
    for inp in inputs:
        if inp is None or str(inp) == STDOUT:
            continue
        src = Path(os.path.realpath(inp))
        same = real == src
        if not same and real.exists() and src.exists():
            try:
                same = os.path.samefile(real, src)
            except OSError:
                same = False
        if same or (src.is_dir() and src in real.parents and os.path.lexists(real)):
            where = "is" if same else "lies in"
            raise OutputError(f"{what} {given} {where} {inp}, an input of this command; refusing to write over "
                              "what it reads: write somewhere else")


def check_output_file(path: str | os.PathLike | None, what: str = "output", inputs=()) -> None:
    """Refuse an unusable ``-o``/``--json`` target up front (``None`` and ``"-"`` are fine); see :func:`output_target`.

    ``inputs`` are the files (and folders) the command reads: the output may not be one of them.
    """
    if path is None or str(path) == STDOUT:
        return
    output_target(path, what, inputs)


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
    prefix = temp_prefix(target.name, target.parent)
    sweep_stale(target.parent, prefix[:-len(owner_tag()) - 1], ".tmp")
    try:
        fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=".tmp", dir=target.parent)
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
    return parse_json(text, str(path))


def parse_json(text: str, where: str) -> Any:
    """JSON from ``text``; any failure (also nesting deeper than the parser takes) as an :class:`InputError` naming ``where``."""
    try:
        return json.loads(text, parse_constant=_no_constant)
    except RecursionError:
        raise InputError(f"{where}: not valid JSON (nested too deeply: {_NESTED}") from None
    except ValueError as exc:  # also json.JSONDecodeError
        raise InputError(f"{where}: not valid JSON ({short_repr(exc, 200)})") from None


def load_yaml(text: str, where: str) -> Any:
    """``yaml.safe_load(text)``; nesting too deep is an :class:`InputError` naming ``where``.

    Other YAML errors are left to the caller (each format says what it expected).
    """
    import yaml  # noqa: PLC0415 (only the format readers need it)

    try:
        return yaml.safe_load(text)
    except RecursionError:
        raise InputError(f"{where}: not valid YAML (nested too deeply: {_NESTED}") from None


def load_toml(text: str, where: str) -> dict:
    """``tomllib.loads(text)``; nesting too deep is an :class:`InputError` naming ``where``.

    ``tomllib.TOMLDecodeError`` is left to the caller (it names the line).
    """
    import tomllib  # noqa: PLC0415

    try:
        return tomllib.loads(text)
    except RecursionError:
        raise InputError(f"{where}: not valid TOML (nested too deeply: {_NESTED}") from None


_NESTED = "hundreds of levels of [ or {; no file of ours nests more than a few)"


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


# ----------------------------------------------------------- checking values
#
# Every number of every file we read goes through these: they refuse what Python would convert
# (true as 1, "2" as 2, 1e999 as inf, a 400-digit integer as an OverflowError later) and name the key.


def short_repr(value: Any, n: int = 40) -> str:
    """``repr(value)`` cut to about ``n`` characters (a 5,000-digit number is not printed whole)."""
    try:
        text = repr(value)
    except ValueError:  # an int too long for repr (Python's digit limit)
        return f"an integer of more than {sys.get_int_max_str_digits()} digits"
    return text if len(text) <= n else f"{text[:n]}... ({len(text)} characters)"


def _is_real(value: Any) -> bool:
    return isinstance(value, _numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_finite_number(value: Any) -> bool:
    """Whether ``value`` is a number :func:`number` takes (not a bool, not too large for a float, finite)."""
    if not _is_real(value):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def number(value: Any, where: str, *, lo: float | None = None, hi: float | None = None, above: float | None = None,
           error: type[InputError] = InputError) -> float:
    """``value`` as a finite float, or ``error`` naming ``where`` (the file and key).

    Parameters
    ----------
    lo, hi : float, optional
        Inclusive bounds.
    above : float, optional
        Exclusive lower bound (``above=0``: positive).
    """
    if not _is_real(value):
        raise error(f"{where} must be a finite number, got {short_repr(value)}")
    try:
        x = float(value)
    except OverflowError:
        raise error(f"{where} must be a finite number, got {short_repr(value)} (too large)") from None
    if not math.isfinite(x):
        raise error(f"{where} must be a finite number, got {short_repr(value)}")
    if lo is not None and x < lo:
        raise error(f"{where} must be >= {lo:g}, got {short_repr(value)}")
    if hi is not None and x > hi:
        raise error(f"{where} must be <= {hi:g}, got {short_repr(value)}")
    if above is not None and not x > above:
        raise error(f"{where} must be > {above:g}, got {short_repr(value)}")
    return x


def integer(value: Any, where: str, *, lo: int | None = None, hi: int | None = None,
            error: type[InputError] = InputError) -> int:
    """``value`` as an int (a JSON integer, or a float with an integral value), or ``error`` naming ``where``."""
    if isinstance(value, float) and math.isfinite(value) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, _numbers.Integral):
        raise error(f"{where} must be an integer, got {short_repr(value)}")
    n = int(value)
    if lo is not None and n < lo:
        raise error(f"{where} must be >= {lo}, got {short_repr(value)}")
    if hi is not None and n > hi:
        raise error(f"{where} must be <= {hi}, got {short_repr(value)}")
    return n


def flag(value: Any, where: str, *, error: type[InputError] = InputError) -> bool:
    """``value`` as a bool (JSON ``true``/``false`` only: the string ``"false"`` is not false)."""
    if not isinstance(value, (bool, np.bool_)):
        raise error(f"{where} must be true or false, got {short_repr(value)}")
    return bool(value)


def numbers(value: Any, where: str, shape: tuple, *, error: type[InputError] = InputError) -> np.ndarray:
    """A nested list of finite JSON numbers as a float ndarray of ``shape`` (``None``: any length).

    Refuses, naming ``where`` and the first bad entry: anything but a list where a
    list belongs, a wrong length, a non-number (``true``, ``"2"``) or a non-finite
    or too-large number. The nesting is that of ``shape``, never deeper.
    """
    def walk(v, dims, index):
        if not dims:
            if not _is_real(v):
                raise error(f"{where} must be a finite number at {index}, got {short_repr(v)}")
            return
        n = dims[0]
        if isinstance(v, np.ndarray):
            v = v.tolist()
        if not isinstance(v, (list, tuple)):
            raise error(f"{where}{index} must be a list" + (f" of {n}" if n is not None else "")
                        + f", got {short_repr(v)}")
        if n is not None and len(v) != n:
            raise error(f"{where}{index} must have {n} entries, got {len(v)}")
        for i, x in enumerate(v):
            walk(x, dims[1:], f"{index}[{i}]")

    walk(value, tuple(shape), "")
    try:
        with np.errstate(over="raise"):
            arr = np.array(value, dtype=float)
    except (OverflowError, FloatingPointError):
        raise error(f"{where} has a number too large for a float") from None
    if arr.size == 0:
        arr = arr.reshape(tuple(0 if d is None else d for d in shape))
    if not np.all(np.isfinite(arr)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise error(f"{where} must be a finite number at {''.join(f'[{i}]' for i in bad)}, got {arr[bad]!r}")
    return arr
