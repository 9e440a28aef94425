"""The render cache: a rendered dataset per resolved spec and renderer code.

The key is the SHA-256 of ``spec.content_hash()`` and :func:`code_fingerprint`
(the source of ``scenes/`` and ``renderer/``, which decide the pixels and the
ground truth), so a change of the renderer never serves a stale render.

Studies whose trials share a dataset (two detectors on the same images, a
rerun, another study with the same cell) render it once. Layout::

    <cache>/<hash>/spec.toml, ground_truth.json, images/...   a complete dataset
    <cache>/<hash>.lock                                        held while rendering

A dataset is rendered into a temporary folder and renamed into place, so a
folder named by a hash is always complete; concurrent workers wanting the
same dataset wait on the lock (``fcntl.flock``; on a cluster the cache must
be on a shared file system that supports it) and the second one finds it made.
Temporary folders carry their owner (:func:`scenes.io.owner_tag`); those of
processes that died (``kill -9``) are swept when a dataset is next rendered.
"""

from __future__ import annotations

import fcntl
import functools
import hashlib
import os
import shutil
from pathlib import Path

from scenes.errors import InputError
from scenes.io import make_dir, owner_tag, sweep_stale
from scenes.spec import DatasetSpec


class CacheError(InputError):
    """A render cache location that cannot be used (a file, a path under a file, no permission)."""

#: Environment variable naming the cache folder.
CACHE_ENV = "ZHANGBENCH_CACHE"


def default_cache_dir() -> Path:
    """``$ZHANGBENCH_CACHE``, else ``.cache/renders`` under the current folder (git-ignored)."""
    return Path(os.environ.get(CACHE_ENV) or Path.cwd() / ".cache" / "renders").resolve()


def fingerprint_of(root: Path) -> str:
    """SHA-256 (hex) of the Python files of ``root/scenes`` and ``root/renderer``, names and contents."""
    digest = hashlib.sha256()
    for package in ("scenes", "renderer"):
        for path in sorted((Path(root) / package).glob("*.py")):
            digest.update(f"{package}/{path.name}\0".encode())
            digest.update(path.read_bytes())
            digest.update(b"\0")
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """:func:`fingerprint_of` this installation: the code that makes a render and its truth."""
    return fingerprint_of(Path(__file__).resolve().parents[1])


def cache_key(spec: DatasetSpec) -> str:
    """The cache folder name of ``spec``: its content hash combined with :func:`code_fingerprint`."""
    return hashlib.sha256(f"{spec.content_hash()}:{code_fingerprint()}".encode()).hexdigest()


def check_cache_dir(path: str | os.PathLike) -> Path:
    """Refuse a cache path that is not a folder (or creatable as one), before any trial runs.

    Returns
    -------
    path : Path
        As given; nothing is created.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CacheError(f"render cache {path} exists and is not a folder; give a folder for --cache")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise CacheError(f"render cache {path}: {parent} is a file, not a folder")
            break
    return path


def cached_path(spec: DatasetSpec, cache_dir: str | os.PathLike | None = None) -> Path:
    """Where the dataset of ``spec`` lives (or will) in the cache."""
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return root / cache_key(spec)


def is_cached(spec: DatasetSpec, cache_dir: str | os.PathLike | None = None) -> bool:
    return (cached_path(spec, cache_dir) / "ground_truth.json").is_file()


def _render(spec: DatasetSpec, out_dir: Path) -> None:
    from renderer.dataset import render_dataset  # noqa: PLC0415 (Mitsuba only when rendering)

    render_dataset(spec, out_dir, progress=False, exr=False)  # studies read the PNGs only


def dataset_for(spec: DatasetSpec, cache_dir: str | os.PathLike | None = None, render=None) -> Path:
    """The folder of the rendered dataset of ``spec``, rendering it first if it is not cached.

    Parameters
    ----------
    spec : DatasetSpec
        The resolved spec (its content hash is the key).
    cache_dir : path, optional
        Default :func:`default_cache_dir`.
    render : callable, optional
        ``render(spec, out_dir)``; default the Mitsuba renderer.

    Returns
    -------
    folder : Path
    """
    folder = cached_path(spec, cache_dir)
    if (folder / "ground_truth.json").is_file():
        return folder
    check_cache_dir(folder.parent)
    make_dir(folder.parent, "render cache")
    with open(folder.parent / f"{folder.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (folder / "ground_truth.json").is_file():
            return folder
        for suffix in (".tmp", ".partial"):  # left by renders killed with SIGKILL
            sweep_stale(folder.parent, ".", suffix)
        tmp = folder.parent / f".{folder.name}.{owner_tag()}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        try:
            (render or _render)(spec, tmp)
            if not (tmp / "ground_truth.json").is_file():
                raise RuntimeError(f"rendering {spec.name!r} left no ground_truth.json in {tmp}")
            if folder.exists():  # a half folder from an older layout: replace it
                shutil.rmtree(folder)
            os.replace(tmp, folder)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    return folder
