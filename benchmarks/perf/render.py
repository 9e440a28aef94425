"""Seconds per image: the Brown-Conrady sensor vs Mitsuba's built-in ``perspective`` sensor.

Same scene (the spec's board, lighting and poses), resolution, spp and sampler,
measured in one run: each sensor renders a warm-up view first (kernel
compilation), then the views alternate between the two sensors so that load
from other processes hits both alike. Each timer is read after
``dr.sync_thread()``. The ``perspective`` sensor has no skew and no distortion,
so it is the cost floor a pinhole ray generator sets; the target is that ours
costs at most 15% more.

``--fisheye`` compares instead a fisheye view (the lens table's Kannala-Brandt
model through the same sensor: Newton on the angle) with the Brown-Conrady
view of the same size, spp, scene and poses; the fisheye is
``scenes/library/fisheye.toml``'s lens scaled to the image (180 degrees across
the diagonal). Target: at most 1.3 x.

Usage::

    .venv/bin/python benchmarks/perf/render.py [--spec SPEC] [--size WxH] [--spp N] [--repeats N] [--lighting PRESET] [--fisheye]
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
    parser.add_argument("--fisheye", action="store_true", help="fisheye vs Brown-Conrady (target 1.3) instead")
    args = parser.parse_args(argv)

    from scenes.spec import load_spec
    from scenes.truth import make_ground_truth

    spec = load_spec(args.spec)
    size = tuple(int(s) for s in args.size.lower().split("x")) if args.size else None
    spec = spec.with_overrides(views=args.repeats + 1, size=size, spp=args.spp)
    lighting = dataclasses.replace(spec.lighting, preset=args.lighting) if args.lighting else spec.lighting

    from renderer.scene import BoardScene, mi, dr

    truth = make_ground_truth(spec)
    if args.fisheye:
        from scenes.spec import LIBRARY  # noqa: PLC0415

        fe = load_spec(LIBRARY / "fisheye.toml").camera
        fe = fe.scaled_to(spec.camera.image_size) if fe.image_size != spec.camera.image_size else fe
        cams = {"brown_conrady": spec.camera, "fisheye": fe}
        scenes = {k: BoardScene(c, spec.target, lighting, spec.render, sensor="brown_conrady") for k, c in cams.items()}
        ref, target = "fisheye", 1.3
    else:
        scenes = {
            kind: BoardScene(spec.camera, spec.target, lighting, spec.render, sensor=kind)
            for kind in ("brown_conrady", "perspective")
        }
        ref, target = "brown_conrady", 1.15
    base = "brown_conrady" if args.fisheye else "perspective"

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
    print(f"  ray generation alone: {ref} {ray_ns[ref]:.2f} ns/ray, "
          f"{base} {ray_ns[base]:.2f} ns/ray (best of 3, {n} rays)")
    # each view is rendered by both sensors back to back, so a pair shares the machine's load
    pair = [a / b for a, b in zip(times[ref], times[base])]
    ratio = statistics.median(pair)
    ratio_min = min(times[ref]) / min(times[base])
    verdict = "within" if ratio <= target else "ABOVE"
    print(f"  ratio {ref} / {base}: {ratio:.3f} (median of {len(pair)} back-to-back pairs; "
          f"ratio of minima {ratio_min:.3f}), {verdict} the {target} target")
    return 0


if __name__ == "__main__":
    sys.exit(main())
