"""Seconds per image: the Brown-Conrady sensor vs Mitsuba's built-in ``perspective`` sensor.

Same scene (the spec's board, lighting and poses), resolution, spp and sampler,
measured in one run: each sensor renders a warm-up view first (kernel
compilation), then the views alternate between the two sensors so that load
from other processes hits both alike. Each timer is read after
``dr.sync_thread()``. The ``perspective`` sensor has no skew and no distortion,
so it is the cost floor a pinhole ray generator sets; the target is that ours
costs at most 15% more.

``--case warp`` instead times a built board (``[target] warp``, a 1 mm x
0.5 mm mrcal bow and a 0.3 % mis-scale: the textured mesh of
:mod:`renderer.board_mesh`) against the plain flat rectangle of the same views,
same sensor, spp and seeds; the target is at most 1.5 times.

Usage::

    .venv/bin/python benchmarks/perf/render.py [--spec SPEC] [--size WxH] [--spp N] [--repeats N] [--lighting PRESET]
    .venv/bin/python benchmarks/perf/render.py --case warp [--size WxH] [--spp N] [--repeats N]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", default=None, help="dataset spec (default: the embedded default)")
    parser.add_argument("--size", default=None, help="WxH override")
    parser.add_argument("--spp", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=9, help="timed views per sensor")
    parser.add_argument("--lighting", default=None, choices=("emissive", "uniform", "area"))
    parser.add_argument("--case", default="sensor", choices=("sensor", "warp"),
                        help="sensor: ours vs Mitsuba's perspective; warp: a warped board vs the flat one")
    args = parser.parse_args(argv)

    from scenes.spec import load_spec
    from scenes.truth import make_ground_truth

    spec = load_spec(args.spec)
    size = tuple(int(s) for s in args.size.lower().split("x")) if args.size else None
    spec = spec.with_overrides(views=args.repeats + 1, size=size, spp=args.spp)
    lighting = dataclasses.replace(spec.lighting, preset=args.lighting) if args.lighting else spec.lighting

    from renderer.scene import BoardScene, mi, dr

    if args.case == "warp":
        return warp_case(spec, lighting, args.repeats)
    truth = make_ground_truth(spec)
    scenes = {
        kind: BoardScene(spec.camera, spec.target, lighting, spec.render, sensor=kind)
        for kind in ("brown_conrady", "perspective")
    }

    def timed(kind, view, seed):
        scene = scenes[kind]
        scene.set_pose(view.rvec, view.tvec)
        dr.sync_thread()
        t0 = time.perf_counter()
        image = mi.render(scene.scene, spp=scene.spp, seed=seed)
        dr.eval(image)
        dr.sync_thread()
        return time.perf_counter() - t0

    warm = {kind: timed(kind, truth.views[0], 0) for kind in scenes}
    times = {kind: [] for kind in scenes}
    for i, view in enumerate(truth.views[1:], start=1):
        for kind in scenes:
            times[kind].append(timed(kind, view, i))

    w, h = spec.camera.image_size
    print(f"render benchmark: {w}x{h}, {spec.render.spp} spp ({spec.render.sampler}), lighting {lighting.preset}, "
          f"{args.repeats} views per sensor, variant {mi.variant()}")
    for kind in scenes:
        t = times[kind]
        print(f"  {kind:14s} first (compile) {warm[kind]:.3f} s   median {statistics.median(t):.4f} s/image   "
              f"min {min(t):.4f}   mean {statistics.mean(t):.4f}")
    # ray generation alone (the sensors' own cost): one ray per sample of a whole image
    n = w * h * spec.render.spp
    ray_ns = {}
    for kind, scene in scenes.items():
        sensor = scene.scene.sensors()[0]
        best = float("inf")
        for _ in range(3):
            i = dr.arange(mi.UInt32, n)
            pos = mi.Point2f((mi.Float(i % w) + 0.5) / w, (mi.Float((i // w) % h) + 0.5) / h)
            dr.eval(pos)
            dr.sync_thread()
            t0 = time.perf_counter()
            ray, weight = sensor.sample_ray_differential(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
            total = dr.sum(ray.o.x + ray.d.x + ray.d.y + ray.d.z + ray.maxt + weight.x)
            dr.eval(total)
            dr.sync_thread()
            best = min(best, time.perf_counter() - t0)
        ray_ns[kind] = best / n * 1e9
    print(f"  ray generation alone: brown_conrady {ray_ns['brown_conrady']:.2f} ns/ray, "
          f"perspective {ray_ns['perspective']:.2f} ns/ray (best of 3, {n} rays)")
    # each view is rendered by both sensors back to back, so a pair shares the machine's load
    pair = [a / b for a, b in zip(times["brown_conrady"], times["perspective"])]
    ratio = statistics.median(pair)
    ratio_min = min(times["brown_conrady"]) / min(times["perspective"])
    verdict = "within" if ratio <= 1.15 else "ABOVE"
    print(f"  ratio brown_conrady / perspective: {ratio:.3f} (median of {len(pair)} back-to-back pairs; "
          f"ratio of minima {ratio_min:.3f}), {verdict} the 1.15 target")
    return 0


def _timed(scene, view, seed) -> float:
    """Seconds of one render of ``view`` (timer read after ``dr.sync_thread()``)."""
    from renderer.scene import dr, mi

    scene.set_pose(view.rvec, view.tvec)
    dr.sync_thread()
    t0 = time.perf_counter()
    image = mi.render(scene.scene, spp=scene.spp, seed=seed)
    dr.eval(image)
    dr.sync_thread()
    return time.perf_counter() - t0


def warp_case(spec, lighting, repeats: int) -> int:
    """A warped, mis-scaled board (mesh) against the flat rectangle, alternating per view; prints the ratio."""
    from renderer.board_mesh import mesh_arrays
    from renderer.scene import BoardScene, mi
    from scenes.spec import parse_spec
    from scenes.truth import make_ground_truth

    d = spec.to_dict()
    d["target"]["warp"] = {"model": "mrcal", "x_m": 0.001, "y_m": 0.0005}
    d["target"]["scale"] = [1.003, 0.998]
    warped = parse_spec(d, where="warp case")
    truth = make_ground_truth(spec)
    scenes = {"flat": BoardScene(spec.camera, spec.target, lighting, spec.render),
              "warped": BoardScene(spec.camera, spec.target, lighting, spec.render, shape=warped.board_shape)}
    warm = {kind: _timed(scene, truth.views[0], 0) for kind, scene in scenes.items()}
    times = {kind: [] for kind in scenes}
    for i, view in enumerate(truth.views[1:], start=1):
        for kind, scene in scenes.items():
            times[kind].append(_timed(scene, view, i))
    w, h = spec.camera.image_size
    n_tri = len(mesh_arrays(spec.target, warped.board_shape)[2])
    print(f"render benchmark, warped board: {w}x{h}, {spec.render.spp} spp, lighting {lighting.preset}, "
          f"{repeats} views each, mesh of {n_tri} triangles, variant {mi.variant()}")
    for kind in scenes:
        t = times[kind]
        print(f"  {kind:7s} first (compile) {warm[kind]:.3f} s   median {statistics.median(t):.4f} s/image   "
              f"min {min(t):.4f}")
    ratio = statistics.median(a / b for a, b in zip(times["warped"], times["flat"]))
    verdict = "within" if ratio <= 1.5 else "ABOVE"
    print(f"  ratio warped / flat: {ratio:.3f} (median of {len(times['flat'])} back-to-back pairs), "
          f"{verdict} the 1.5 target")
    return 0


if __name__ == "__main__":
    sys.exit(main())
