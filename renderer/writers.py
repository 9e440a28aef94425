"""Image and dataset-folder writers; every file is written atomically.

* linear float EXR (OpenEXR package, one ``Y`` channel, ZIP compression);
* sRGB PNG, 8 or 16 bit, encoded with OpenCV's deterministic PNG encoder
  (same pixels, same bytes);
* a dataset folder (``spec.toml``, ``ground_truth.json``, ``images/``) is built
  in a hidden sibling folder and renamed into place at the end
  (:class:`StagedFolder`), so a failure never leaves a half-written dataset;
  an existing folder is replaced only when it is provably a complete dataset
  of ours with nothing else in it (:func:`not_our_dataset`).
"""

from __future__ import annotations

import io
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from scenes.errors import InputError, OutputError  # noqa: F401 (OutputError lived here: still importable)
from scenes.io import atomic_write_bytes, atomic_write_text, make_dir, os_error, owner_tag, sweep_stale, temp_prefix


def exr_bytes(linear: np.ndarray) -> bytes:
    """A single-part scanline EXR (float32, ZIP) of a linear image.

    Parameters
    ----------
    linear : (H, W) ndarray (one ``Y`` channel) or (H, W, 3) ndarray (``R``, ``G``, ``B``)
    """
    import OpenEXR

    a = np.asarray(linear, dtype=np.float32)
    if a.ndim == 2:
        channels = {"Y": np.ascontiguousarray(a)}
    elif a.ndim == 3 and a.shape[2] == 3:
        channels = {c: np.ascontiguousarray(a[:, :, i]) for i, c in enumerate("RGB")}
    else:
        raise ValueError(f"EXR image must be (H, W) or (H, W, 3), got {a.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    buf = io.BytesIO()
    OpenEXR.File(header, channels).write(buf)
    return buf.getvalue()


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read an EXR written by :func:`write_exr`: (H, W) for ``Y``, (H, W, 3) for RGB; float32."""
    import OpenEXR

    with OpenEXR.File(str(path), separate_channels=True) as f:
        ch = f.channels()
        if "Y" in ch:
            return np.asarray(ch["Y"].pixels, dtype=np.float32)
        return np.stack([np.asarray(ch[c].pixels, dtype=np.float32) for c in "RGB"], axis=2)


def write_exr(path: str | os.PathLike, linear: np.ndarray) -> Path:
    """Write a linear float EXR atomically."""
    return atomic_write_bytes(path, exr_bytes(linear))


def png_bytes(image: np.ndarray) -> bytes:
    """PNG bytes of a uint8 or uint16 image ((H, W) grey or (H, W, 3) RGB), deterministic."""
    import cv2

    a = np.asarray(image)
    if a.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"PNG image must be uint8 or uint16, got {a.dtype}")
    if a.ndim == 3:
        a = a[:, :, ::-1]  # OpenCV stores BGR
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(a), [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise RuntimeError("OpenCV could not encode the PNG")
    return buf.tobytes()


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write an 8- or 16-bit PNG atomically."""
    return atomic_write_bytes(path, png_bytes(image))


#: What the dataset writer puts at the top of a dataset folder (renderer.dataset).
DATASET_FILES = ("spec.toml", "ground_truth.json")
DATASET_IMAGES = "images"
#: What it puts in ``images/`` for each view of the ground truth: the stored image (``.png``, or ``.jpg``
#: with ``sensor.jpeg_quality``) and optionally the ``.exr``.
IMAGE_SUFFIXES = (".png", ".jpg", ".exr")
STORED_SUFFIXES = (".png", ".jpg")
PARTIAL_SUFFIX = ".partial"


def not_our_dataset(folder: str | os.PathLike, also: tuple = ()) -> str:
    """Why ``folder`` is not provably a complete dataset written by :mod:`renderer.dataset`; ``""`` when it is.

    Provably ours means: exactly ``spec.toml``, ``ground_truth.json`` (readable)
    and ``images/``, all regular files and folders (no symbolic links), and in
    ``images/`` exactly one ``<view>.png`` or ``<view>.jpg`` (and at most one ``<view>.exr``) for
    every view of the ground truth, nothing else. Anything more (an
    ``observations_*.json`` that ``zhangbench detect`` wrote, a user's notes)
    makes it not ours to replace. ``also``: names a caller's own folder type
    allows beside them at the top (the twin's report, :mod:`benchmarks.twin`),
    which the caller checks.
    """
    from scenes.truth import read_ground_truth  # noqa: PLC0415

    folder = Path(folder)
    try:
        top = sorted(os.listdir(folder))
    except OSError as exc:
        return f"cannot list it ({exc.strerror or exc})"
    extra = [n for n in top if n not in DATASET_FILES + (DATASET_IMAGES,) + tuple(also)]
    if extra:
        more = f" and {len(extra) - 3} more" if len(extra) > 3 else ""
        return f"it holds {', '.join(extra[:3])}{more}, which a dataset does not"
    for name in DATASET_FILES:
        p = folder / name
        if name not in top or p.is_symlink() or not p.is_file():
            return f"it has no regular file {name}"
    images = folder / DATASET_IMAGES
    if DATASET_IMAGES not in top or images.is_symlink() or not images.is_dir():
        return f"it has no {DATASET_IMAGES}/ folder"
    try:
        views = [v.name for v in read_ground_truth(folder / "ground_truth.json").views]
    except InputError as exc:
        return f"its ground_truth.json is not one of ours ({exc})"
    allowed = {f"{v}{s}" for v in views for s in IMAGE_SUFFIXES}
    entries = sorted(os.listdir(images))
    extra = [n for n in entries if n not in allowed or (images / n).is_symlink() or not (images / n).is_file()]
    if extra:
        more = f" and {len(extra) - 3} more" if len(extra) > 3 else ""
        return f"{DATASET_IMAGES}/ holds {', '.join(extra[:3])}{more}, which are not images of its views"
    stored = {v: [s for s in STORED_SUFFIXES if f"{v}{s}" in entries] for v in views}
    missing = [v for v in views if not stored[v]]
    if missing:
        return f"{DATASET_IMAGES}/ lacks {missing[0]}.png"
    both = [v for v in views if len(stored[v]) > 1]
    if both:
        return f"{DATASET_IMAGES}/ holds both {both[0]}.png and {both[0]}.jpg, which a dataset does not"
    return ""


class StagedFolder:
    """Build a folder next to ``target`` and move it into place only on success.

    ``target`` must not exist, be empty, or be provably a complete dataset of
    ours with nothing else in it (:func:`not_our_dataset`), which is replaced
    (:func:`check_output_folder`, checked again just before the replacement).
    Use as a context manager; on an exception (also Ctrl-C or SIGTERM, which
    the CLI turns into one) the staging folder is deleted and ``target`` is
    left as it was. The staging folder's name carries this process's
    :func:`scenes.io.owner_tag`; those of dead processes are swept on entry.

    Attributes
    ----------
    path : pathlib.Path
        The staging folder to write into.
    """

    def __init__(self, target: str | os.PathLike, not_ours=None, kind: str = "a dataset of ours"):
        self.target = Path(os.path.abspath(target))
        self._rule = {"not_ours": not_ours, "kind": kind}  # which non-empty folder may be replaced
        check_output_folder(self.target, **self._rule)
        self.path: Path | None = None

    def __enter__(self) -> "StagedFolder":
        parent = self.target.parent
        make_dir(parent)
        prefix = temp_prefix(self.target.name, parent, PARTIAL_SUFFIX)  # cut to fit beside a 255-byte name
        sweep_stale(parent, prefix[:-len(owner_tag()) - 1], PARTIAL_SUFFIX)
        try:
            self.path = Path(tempfile.mkdtemp(prefix=prefix, suffix=PARTIAL_SUFFIX, dir=parent))
        except OSError as exc:
            raise os_error(self.target, exc, "create a folder beside") from None
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.path, 0o777 & ~umask)  # mkdtemp makes it private; a dataset is an ordinary folder
        return self

    def write_text(self, relpath: str, text: str) -> Path:
        return atomic_write_text(self.path / relpath, text)

    def write_bytes(self, relpath: str, data: bytes) -> Path:
        return atomic_write_bytes(self.path / relpath, data)

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            shutil.rmtree(self.path, ignore_errors=True)
            return
        old = None
        try:
            check_output_folder(self.target, **self._rule)  # the user may have put files there while we rendered
            if os.path.lexists(self.target):
                old = Path(tempfile.mkdtemp(prefix=temp_prefix(self.target.name, self.path.parent, ".old"),
                                            suffix=".old", dir=self.path.parent))
                os.rmdir(old)
                os.replace(self.target, old)
            os.replace(self.path, self.target)
        except BaseException as exc:
            if old is not None and old.exists() and not os.path.lexists(self.target):
                os.replace(old, self.target)
            shutil.rmtree(self.path, ignore_errors=True)
            if isinstance(exc, OSError):
                raise os_error(self.target, exc, "move the new dataset into") from None
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def check_output_folder(target: str | os.PathLike, not_ours=None, kind: str = "a dataset of ours") -> None:
    """Refuse an output folder whose replacement could lose anything of the user's.

    Accepted: a path that does not exist (its parent creatable), an empty
    folder, or a folder that is provably ours: ``not_ours(folder)`` returns
    ``""`` (default :func:`not_our_dataset`; ``explain -o`` passes its lesson
    rule); ``kind`` names what ours is in the message. Refused, with the
    reason: a file, a symbolic link, the current folder or one holding it, a
    file-system root, or a folder holding anything else.
    """
    not_ours = not_our_dataset if not_ours is None else not_ours
    given = target
    target = Path(os.path.abspath(target))
    if target.parent == target:
        raise OutputError(f"output {given} is a file-system root; name a new folder")
    cwd = Path(os.path.abspath(os.getcwd()))
    if target == cwd or target in cwd.parents:
        raise OutputError(f"output {given} is the current folder or holds it; name a new folder instead")
    if target.is_symlink():
        raise OutputError(f"output {given} is a symbolic link; refusing to replace it (name the folder itself)")
    if not target.exists():
        for parent in target.parents:
            if parent.exists():
                if not parent.is_dir():
                    raise OutputError(f"cannot create output {given}: {parent} is a file, not a folder")
                break
        return
    if not target.is_dir():
        raise OutputError(f"output {given} exists and is not a folder")
    try:
        empty = not os.listdir(target)
    except OSError as exc:
        raise os_error(target, exc, "list") from None
    if empty:
        return
    why = not_ours(target)
    if why:
        raise OutputError(
            f"output folder {given} is not empty and is not {kind} with nothing else in it ({why}); "
            "refusing to replace it: choose another output folder, or move its contents away"
        )
