"""Folders of images as the user has them: a dataset folder (its spec gives the board and sensor) or plain images.

``zhangbench calibrate IMAGES/`` and ``zhangbench detect IMAGES/`` both read a
folder through :func:`detect_folder`: a dataset folder (``spec.toml`` beside
``images/``) gives its target and sensor (the pixel noise of ``refine``), its
ground truth never read; any other folder needs ``--board COLSxROWS:SQUARE_M``.
"""

from __future__ import annotations

import re
from pathlib import Path

from calib.detection.detect import detect_image_folder
from calib.observations import Observations
from scenes.errors import InputError
from scenes.spec import load_spec
from scenes.target import Chessboard


def parse_board(text: str) -> tuple[int, int, float]:
    """``"9x6:0.025"`` -> ``(9, 6, 0.025)``; a bad string raises :class:`InputError`."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*:\s*([0-9.eE+-]+)\s*", text or "")
    if not m:
        raise InputError(f"--board must be COLSxROWS:SQUARE_M (inner corners, metres), e.g. 9x6:0.025; got {text!r}")
    cols, rows, square = int(m.group(1)), int(m.group(2)), float(m.group(3))
    if cols < 2 or rows < 2 or not square > 0:
        raise InputError(f"--board needs at least 2x2 inner corners and a positive square size, got {text!r}")
    return cols, rows, square


def _dataset_spec(path: Path):
    """The spec of a dataset folder (``spec.toml`` beside ``images/``), or None for any other folder."""
    if (path / "spec.toml").is_file() and (path / "images").is_dir():
        return load_spec(path / "spec.toml")
    return None


def _folder_target(path: Path, board: str | None):
    """``(image folder, target, spec or None)`` of a dataset folder or a folder of images."""
    spec = _dataset_spec(path)
    if spec is not None and board is None:
        return path / "images", spec.target, spec
    if board is None:
        raise InputError(f"{path} is a folder: give --board COLSxROWS:SQUARE_M to detect the chessboard in its images")
    cols, rows, square = parse_board(board)
    return (path / "images" if spec is not None else path), Chessboard(cols, rows, square), spec


def detect_folder(path: Path, board: str | None, detector: str = "sb", *, progress: bool = True) -> Observations:
    """Detect the chessboard with ``detector`` in a dataset folder or a folder of images (``board``).

    Raises
    ------
    InputError
        No board given for plain images, not a chessboard, or what
        :func:`calib.detection.detect.detect_image_folder` refuses (no images,
        mixed sizes, an unreadable file, no board found).
    """
    path = Path(path)
    folder, target, spec = _folder_target(path, board)
    if getattr(target, "type", "chessboard") != "chessboard":
        raise InputError(f"{path}: detecting in a folder needs a chessboard target, its spec has a {target.type}")
    return detect_image_folder(folder, target.cols, target.rows, target.square_m, detector=detector, progress=progress,
                               sensor=spec.sensor if spec is not None else None)
