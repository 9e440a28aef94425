"""How much library versions move the regression medians: run ``regress_oracle`` here, compare two runs.

::

    # in each environment (e.g. throwaway venvs with other numpy / OpenCV wheels, the repo on PYTHONPATH):
    python benchmarks/perf/determinism.py run OUT.json
    # then:
    python benchmarks/perf/determinism.py compare A.json B.json [C.json ...]

``run`` writes the baseline rows of ``regress_oracle`` (every calibrator,
and the example ``cmd:`` calibrator ``examples/plugins/opencv_calibrator.py``
run by this Python, as ``example``) with the versions of numpy, OpenCV and scipy that made them. ``compare``
prints, against the first file, the largest relative difference of the
medians per calibrator (over cells and metrics), and how that compares with
the baseline's tolerance (5 % relative).
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def run(out: str) -> int:
    import cv2  # noqa: PLC0415
    import numpy  # noqa: PLC0415
    import scipy  # noqa: PLC0415

    from benchmarks.regress import run_regression  # noqa: PLC0415

    from benchmarks.regress import run_calibrator_regression  # noqa: PLC0415

    example = Path(__file__).resolve().parents[2] / "examples" / "plugins" / "opencv_calibrator.py"
    cmd = f"cmd:{{python}} {example} {{observations}} {{output}} --model {{model}}"
    with tempfile.TemporaryDirectory(prefix="zb-determinism-") as tmp:
        data = run_regression(Path(tmp), workers=None, cache_dir=Path(tmp) / "cache", only="regress_oracle", progress=False)
        ext = run_calibrator_regression(cmd, Path(tmp) / "ext", ["regress_oracle"], label="example", progress=False)
    data["regress_oracle"]["rows"] += ext["regress_oracle"]["rows"]
    versions = {"numpy": numpy.__version__, "opencv": cv2.__version__, "scipy": scipy.__version__,
                "python": sys.version.split()[0]}
    Path(out).write_text(json.dumps({"versions": versions, "studies": data}, indent=1))
    print(f"{out}: regress_oracle with {versions}")
    return 0


def max_rel_diff(a_rows: list[dict], b_rows: list[dict]) -> dict[str, tuple[float, str]]:
    """Per calibrator: the largest |b - a| / |a| over cells and metrics, and where it is."""
    b = {(r["cell"], r["calibrator"]): r for r in b_rows}
    out: dict[str, tuple[float, str]] = {}
    for ra in a_rows:
        rb = b.get((ra["cell"], ra["calibrator"]))
        if rb is None:
            continue
        for m, va in ra["median"].items():
            vb = rb["median"].get(m)
            if vb is None or not (math.isfinite(va) and math.isfinite(vb)) or va == 0:
                continue
            d = abs(vb - va) / abs(va)
            if d >= out.get(ra["calibrator"], (-1.0, ""))[0]:
                out[ra["calibrator"]] = (d, f"{m} cell {ra['cell']}")
    return out


def compare(paths: list[str]) -> int:
    files = [json.loads(Path(p).read_text()) for p in paths]
    ref = files[0]
    print(f"reference {paths[0]}: {ref['versions']}")
    for p, f in zip(paths[1:], files[1:]):
        print(f"{p}: {f['versions']}")
        diffs = max_rel_diff(ref["studies"]["regress_oracle"]["rows"], f["studies"]["regress_oracle"]["rows"])
        for cal, (d, where) in diffs.items():
            print(f"  {cal:8s} max relative change of a median {d:.2e} ({where}); tolerance 5e-02")
        ok_a = {(r["cell"], r["calibrator"]): r["ok"] for r in ref["studies"]["regress_oracle"]["rows"]}
        for r in f["studies"]["regress_oracle"]["rows"]:
            a = ok_a.get((r["cell"], r["calibrator"]))
            if a is not None and a != r["ok"]:
                print(f"  {r['calibrator']:8s} cell {r['cell']}: successful calibrations {a} -> {r['ok']} of {r['trials']}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "run":
        sys.exit(run(sys.argv[2]))
    if len(sys.argv) >= 4 and sys.argv[1] == "compare":
        sys.exit(compare(sys.argv[2:]))
    print(__doc__, file=sys.stderr)
    sys.exit(2)
