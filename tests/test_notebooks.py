"""Every lesson notebook (benchmarks/lessons/*.ipynb) runs from top to bottom in a real kernel.

nbclient starts an ipykernel of this interpreter (the venv, where the
package is installed) and executes every cell; any exception fails the test.
The committed notebooks carry no outputs (clean diffs), which is checked too.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat", reason="nbformat is in the test extra: pip install -e '.[test]'")
nbclient = pytest.importorskip("nbclient", reason="nbclient is in the test extra: pip install -e '.[test]'")
pytest.importorskip("ipykernel", reason="ipykernel is in the test extra: pip install -e '.[test]'")

LESSONS = Path(__file__).resolve().parents[1] / "benchmarks" / "lessons"
NOTEBOOKS = sorted(LESSONS.glob("*.ipynb"))


def test_there_are_at_least_three_lessons():
    assert len(NOTEBOOKS) >= 3, NOTEBOOKS


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch, request):
    nb = nbformat.read(path, as_version=4)
    # a notebook that renders ("render" or "twin" through the CLI, or the gallery's rendered case) needs libLLVM
    if any(word in c.source for c in nb.cells if c.cell_type == "code" for word in ('"render"', '"twin"', '"noise_growing"')):
        request.getfixturevalue("variant_llvm")  # a notebook that renders skips, saying why, without libLLVM
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.get("outputs") and cell.get("execution_count") is None, f"{path.name}: commit it clean"
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("ZHANGBENCH_CACHE", str(tmp_path / "cache"))
    client = nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
