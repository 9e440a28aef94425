"""A dataset folder laid out exactly as renderer.dataset writes one, without rendering (placeholder PNGs).

For tests of what reads or replaces a dataset (score, detect --detector oracle, the replace check)
that need no pixels.
"""

from __future__ import annotations

from pathlib import Path

from benchmarks.cli import main
from scenes.spec import load_spec
from scenes.truth import make_ground_truth, write_ground_truth


def fake_dataset(folder: Path, seed: int = 0, views: int = 4, size=(320, 240), exr: bool = False) -> Path:
    """``spec.toml``, ``ground_truth.json`` and ``images/<view>.png`` (1x1 placeholder bytes) in ``folder``."""
    spec = load_spec().with_overrides(views=views, size=size, seed=seed)
    truth = make_ground_truth(spec)
    (folder / "images").mkdir(parents=True)
    (folder / "spec.toml").write_text(spec.to_toml())
    write_ground_truth(folder / "ground_truth.json", truth)
    for v in truth.views:
        (folder / "images" / f"{v.name}.png").write_bytes(b"\x89PNG placeholder")
        if exr:
            (folder / "images" / f"{v.name}.exr").write_bytes(b"placeholder")
    return folder


def snapshot(root: Path) -> dict:
    """Every path under ``root`` with its kind, size and modification time (to see what a command touched)."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.lstat()
        kind = "link" if p.is_symlink() else "dir" if p.is_dir() else "file" if p.is_file() else "special"
        out[str(p.relative_to(root))] = (kind, st.st_size if kind == "file" else 0, st.st_mtime_ns if kind == "file" else 0)
    return out


def assert_one_line_error_touching_nothing(case, root, monkeypatch, capsys, max_line=None):
    """Run ``case(work) -> (argv, needles)`` through the CLI in ``root/work``: exit 2, one error line naming
    every needle (at most ``max_line`` characters), no traceback, and nothing under ``root`` changed
    (a study's own ``.lock`` aside)."""
    work = root / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("ZHANGBENCH_CACHE", str(root / "cache"))
    monkeypatch.delenv("ZHANGBENCH_DEBUG", raising=False)
    argv, needles = case(work)
    capsys.readouterr()
    before = snapshot(root)
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    assert code == 2, (code, cap.err)
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    assert lines[0].startswith(f"zhangbench {argv[0]}: error: "), lines[0]
    assert "Traceback" not in cap.err and "Traceback" not in cap.out
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    if max_line is not None:
        assert len(lines[0]) < max_line, lines[0]
    after = snapshot(root)
    owned = {k for k in set(after) - set(before) if Path(k).name == ".lock"}  # a study's own lock file
    assert {k: v for k, v in after.items() if k not in owned} == before
