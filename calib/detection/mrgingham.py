"""``--detector mrgingham``: mrcal's chessboard detector, Debian's ``mrgingham`` program, as a reference.

mrgingham finds only square N x N grids of inner corners (``--gridn N``), so a
board with ``cols != rows`` is refused before any image is read
(:func:`calib.detection.detect.resolve_detector`). It is run as a program on the image's
file (one process per image, no second Python; Debian's package ``mrgingham``,
installed by ``.ci/setup``), with its defaults (CLAHE, blur radius 1, adaptive
decimation, its own corner refinement). It prints ``filename x y level`` rows
in its own consistent order (from the top-left, horizontal first) with pixel
centres at integers, as :mod:`scenes.conventions`; :func:`calib.detection.detect.order_corners`
then puts them in the board's order. Corners found at a decimated level
(``level > 0``, noisier by ``2^level`` in mrgingham's words) are kept as they are.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from calib.errors import DetectionError
from scenes.errors import InputError

PROGRAM = "mrgingham"
TIMEOUT_S = 60.0


def is_available() -> tuple[bool, str]:
    """Whether the ``mrgingham`` program is on PATH (Debian's package ``mrgingham``)."""
    path = shutil.which(PROGRAM)
    if path is None:
        return False, "the mrgingham program is not installed (Debian: apt-get install mrgingham)"
    return True, path


def mrgingham_corners(gray8: np.ndarray, target, image_path=None) -> np.ndarray:
    """The (N * N, 2) corners mrgingham finds in one image, pixels, in its own order.

    Parameters
    ----------
    gray8 : (H, W) uint8 ndarray
        The image in grey (written to a temporary PNG when ``image_path`` is None).
    target : scenes.target.Chessboard
        Square: ``cols == rows``.
    image_path : path or None
        The image's file, read by mrgingham directly.

    Raises
    ------
    calib.errors.DetectionError
        No board found.
    InputError
        The program is missing, fails or times out.
    """
    if target.cols != target.rows:
        raise InputError(f"mrgingham finds only square N x N boards; this one has {target.cols} x {target.rows} inner corners")
    ok, where = is_available()
    if not ok:
        raise InputError(where)
    with tempfile.TemporaryDirectory(prefix="zhangbench-mrgingham-") as tmp:
        path = Path(image_path) if image_path is not None else _write_png(gray8, Path(tmp) / "image.png")
        try:
            proc = subprocess.run([where, "--gridn", str(int(target.cols)), str(path)], capture_output=True,
                                  text=True, timeout=TIMEOUT_S, check=False)
        except subprocess.TimeoutExpired:
            raise InputError(f"mrgingham did not finish within {TIMEOUT_S:g} s on {path}") from None
    if proc.returncode != 0:
        tail = (proc.stderr or "").strip().splitlines()[-1:] or ["(no message)"]
        raise InputError(f"mrgingham failed on {path} (exit {proc.returncode}): {tail[0]}")
    uv = _parse(proc.stdout)
    n = target.cols * target.rows
    if uv is None:
        raise DetectionError(f"mrgingham found no {target.cols}x{target.rows} chessboard")
    if uv.shape != (n, 2):
        raise DetectionError(f"mrgingham returned {len(uv)} corners, expected {n}")
    return uv


def _parse(text: str) -> np.ndarray | None:
    """The x, y columns of mrgingham's vnlog output; None for its ``- -`` (no board) record."""
    rows = []
    for line in text.splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < 3 or parts[1] == "-":
            return None
        rows.append((float(parts[1]), float(parts[2])))
    return np.array(rows, float).reshape(-1, 2) if rows else None


def _write_png(gray8: np.ndarray, path: Path) -> Path:
    import cv2  # noqa: PLC0415

    cv2.imwrite(str(path), gray8)
    return path
