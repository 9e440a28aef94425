"""Seconds for the full Jacobian of one view: Dr.Jit forward AD vs central finite differences.

The default spec's camera and board (bilinear model, 8 texels per square) at
``--size`` (default 640x480) and ``--spp`` (default 64), one view of the
default spec's poses, all 16 parameters (10 intrinsics, 6 pose). Both go
through the same renderer (:mod:`renderer.jacobian`, same window, spp and
sample pattern): AD is one :func:`render_view_jacobian` call; central
differences are 32 :func:`render_view_linear` calls (one ``+h`` and one ``-h``
per parameter) plus the primal. Each is run once after a warm-up call of its own
(kernel compilation is not timed: both kernels are cached across views).
``--window board`` renders only the board's bounding box (what the bound and
the photometric calibrator do). Prints both times and the ratio (AD must be faster).

Run: ``python benchmarks/perf/jacobian.py [--size 640x480] [--spp 64] [--window board|full]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--window", choices=("board", "full"), default="board")
    args = parser.parse_args(argv)
    w, h = (int(x) for x in args.size.lower().split("x"))

    import numpy as np

    from benchmarks.bound import board_window
    from renderer import jacobian as J
    from scenes.spec import load_spec
    from scenes.truth import make_ground_truth

    spec = load_spec().with_overrides(size=(w, h), views=1, spp=args.spp)
    target = dataclasses.replace(spec.target, model="bilinear")
    view = make_ground_truth(spec).views[0]
    cam, rvec, tvec = spec.camera, view.rvec, view.tvec
    win = board_window(cam, target, rvec, tvec) if args.window == "board" else None
    kw = dict(render=spec.render, lighting=spec.lighting, window=win, seed=1)

    t = time.perf_counter()
    J.render_view_jacobian(cam, target, rvec, tvec, **kw)  # warm-up: compile the kernels
    print(f"(first AD call, compiling: {time.perf_counter() - t:.1f} s)", flush=True)
    t = time.perf_counter()
    vj = J.render_view_jacobian(cam, target, rvec, tvec, **kw)
    ad_s = time.perf_counter() - t

    steps = {n: J.fd_step(cam, target, rvec, tvec, n) for n in J.ALL_PARAMS}
    J.render_view_linear(cam, target, rvec, tvec, **kw)  # warm-up
    t = time.perf_counter()
    J.render_view_linear(cam, target, rvec, tvec, **kw)
    fd = []
    for name in J.ALL_PARAMS:
        c, r, tv = J.apply_step(cam, rvec, tvec, name, steps[name])
        plus = J.render_view_linear(c, target, r, tv, **kw)
        c, r, tv = J.apply_step(cam, rvec, tvec, name, -steps[name])
        minus = J.render_view_linear(c, target, r, tv, **kw)
        fd.append((plus - minus) / (2 * steps[name]))
    fd_s = time.perf_counter() - t
    fd = np.stack(fd, axis=-1)
    u0, v0, u1, v1 = vj.window
    from scipy.ndimage import binary_erosion

    # as tests/test_jacobian.py: pixels within 2 px of the board outline (a silhouette AD does not see) left out
    inside = binary_erosion(vj.coverage == 1, iterations=2)
    rel = np.linalg.norm((vj.jacobian - fd)[inside]) / np.linalg.norm(fd[inside])
    print(f"Jacobian of one view, {w}x{h}, window {u1 - u0}x{v1 - v0} px, {args.spp} spp, {len(J.ALL_PARAMS)} parameters")
    print(f"  AD (forward mode):          {ad_s:8.2f} s")
    print(f"  central differences (33 renders): {fd_s:8.2f} s")
    print(f"  ratio AD / FD:              {ad_s / fd_s:8.3f}  ({'AD faster' if ad_s < fd_s else 'AD SLOWER'})")
    print(f"  (AD vs FD relative difference, pixels inside the board: {rel:.4f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
