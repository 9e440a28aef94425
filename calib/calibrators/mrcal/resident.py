"""One resident mrcal process per worker: the client of ``calib/calibrators/mrcal/server.py serve``.

Starting ``mrcal-calibrate-cameras`` costs about a second (the system
Python, numpy, scipy and mrcal imported twice: once by the CLI, once to read
its model back), far more than the solve. So each process that calibrates
with mrcal keeps one server (``/usr/bin/python3 -I calib/calibrators/mrcal/server.py
serve``) and sends it problems over a pipe, framed as an 8-byte little-endian
length and UTF-8 JSON (:mod:`calib.calibrators.mrcal.server` describes the messages).

- started on the first request, in the environment of
  :func:`calib.calibrators.mrcal.client.clean_env` (so it never sees this virtual environment);
- restarted when it has died (one retry per request; a second death is an error
  quoting the server's stderr);
- killed when a request outruns its time limit (the next request starts a new one);
- one request at a time (threads of one process take turns);
- shut down when this process exits (``atexit``, and multiprocessing's own exit
  hook, which pool workers run instead of ``atexit``); the server also exits by
  itself when its stdin closes, so a worker killed outright leaves nothing behind.

A process forked from one that had a server starts its own and leaves the
parent's alone.
"""

from __future__ import annotations

import atexit
import json
from multiprocessing import util
import os
from pathlib import Path
import selectors
import struct
import subprocess
import tempfile
import threading
import time

from calib.errors import ServerDied, ServerTimeout  # noqa: F401 (defined with every error class)


#: The server program (run by the system Python; never imported here).
SERVER_SCRIPT = Path(__file__).with_name("server.py")

_HEADER = struct.Struct("<Q")


class ResidentServer:
    """A ``mrcal_server.py serve`` process and the pipe to it.

    Parameters
    ----------
    python : str
        The interpreter that has mrcal (``/usr/bin/python3`` for Debian's).
    env : dict
        Its environment (no virtual environment in it).
    """

    def __init__(self, python: str, env: dict[str, str]):
        self.python = python
        self.env = env
        self.proc: subprocess.Popen | None = None
        self._stderr = None
        self.starts = 0
        self._busy = threading.Lock()  # one message at a time on the pipe (Dask runs trials in threads)

    # -- process ---------------------------------------------------------

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def start(self) -> None:
        self.close()
        # stderr to a file, not a pipe: nobody reads it while the server runs, and a full pipe would block it.
        self._stderr = tempfile.TemporaryFile(prefix="zhangbench-mrcal-server-")
        self.proc = subprocess.Popen(
            [self.python, "-I", str(SERVER_SCRIPT), "serve"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr, env=self.env,
            cwd=tempfile.gettempdir(), close_fds=True,
        )
        self.starts += 1

    def stderr_tail(self, lines: int = 6) -> str:
        if self._stderr is None:
            return ""
        try:
            self._stderr.seek(0)
            text = self._stderr.read().decode("utf-8", "replace")
        except (OSError, ValueError):
            return ""
        return " | ".join(s.strip() for s in text.strip().splitlines()[-lines:] if s.strip())

    def kill(self) -> None:
        if self.proc is not None:
            try:
                self.proc.kill()
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                pass
            self._close_pipes()
            self.proc = None

    def close(self, timeout_s: float = 5.0) -> None:
        """End the server: close its stdin (it exits at end of input), kill it if it lingers."""
        if self.proc is not None:
            try:
                if self.proc.stdin:
                    self.proc.stdin.close()
                self.proc.wait(timeout=timeout_s)
            except (OSError, subprocess.TimeoutExpired):
                self.kill()
            self._close_pipes()
            self.proc = None
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None

    def _close_pipes(self) -> None:
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                if f:
                    f.close()
            except OSError:
                pass

    # -- messages --------------------------------------------------------

    def request(self, message: dict, timeout_s: float) -> dict:
        """Send one message and wait for the answer, restarting a dead server once.

        Raises
        ------
        ServerTimeout
            No answer within ``timeout_s`` (start-up included); the server is killed.
        ServerDied
            The server died twice in a row (or could not start); says why.
        """
        data = json.dumps(message, allow_nan=False).encode("utf-8")
        with self._busy:
            deadline = time.monotonic() + timeout_s  # the time limit starts when this request has the pipe
            return self._request_locked(data, deadline)

    def _request_locked(self, data: bytes, deadline: float) -> dict:
        for attempt in (0, 1):
            if not self.alive():
                try:
                    self.start()
                except OSError as exc:
                    raise ServerDied(f"cannot start {self.python} {SERVER_SCRIPT}: {exc}") from None
            try:
                return self._exchange(data, deadline)
            except ServerDied:
                why = self.stderr_tail()
                self.kill()
                if attempt == 1:
                    raise ServerDied(f"the mrcal server died twice in a row; its stderr: {why or '(empty)'}") from None
        raise AssertionError("unreachable")

    def _exchange(self, data: bytes, deadline: float) -> dict:
        proc = self.proc
        try:
            proc.stdin.write(_HEADER.pack(len(data)) + data)
            proc.stdin.flush()
        except (BrokenPipeError, OSError):
            raise ServerDied("broken pipe") from None
        fd = proc.stdout.fileno()
        buf = bytearray()
        need = _HEADER.size
        body_len = None
        with selectors.DefaultSelector() as sel:
            sel.register(fd, selectors.EVENT_READ)
            while len(buf) < need:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    self.kill()
                    raise ServerTimeout("no answer in time")
                chunk = os.read(fd, max(need - len(buf), 1 << 16))
                if not chunk:
                    raise ServerDied("end of output")
                buf += chunk
                if body_len is None and len(buf) >= _HEADER.size:
                    body_len = _HEADER.unpack(bytes(buf[:_HEADER.size]))[0]
                    need = _HEADER.size + body_len
        return json.loads(bytes(buf[_HEADER.size:need]).decode("utf-8"))


# --------------------------------------------------------------------------
# One server per process
# --------------------------------------------------------------------------

_lock = threading.Lock()
_server: ResidentServer | None = None
_owner_pid: int | None = None
_hooks_installed = False


def get_server(python: str, env: dict[str, str]) -> ResidentServer:
    """This process's server (created, not yet started, on first use)."""
    global _server, _owner_pid, _hooks_installed
    with _lock:
        if _server is None or _owner_pid != os.getpid() or _server.python != python:
            if _server is not None and _owner_pid == os.getpid():
                _server.close()
            _server = ResidentServer(python, env)  # after a fork: a new one; the parent's is the parent's
            _owner_pid = os.getpid()
        if not _hooks_installed:
            atexit.register(shutdown)
            try:
                util.Finalize(None, shutdown, exitpriority=100)  # pool workers skip atexit, not this
            except ImportError:
                pass
            _hooks_installed = True
        return _server


def shutdown() -> None:
    """Close this process's server, if it has one."""
    global _server
    with _lock:
        if _server is not None and _owner_pid == os.getpid():
            _server.close()
        _server = None
