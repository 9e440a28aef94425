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
``--warp``: instead, a built board (``[target] warp``, a 1 mm x
0.5 mm mrcal bow and a 0.3 % mis-scale: the textured mesh of
:mod:`renderer.board_mesh`) against the plain flat rectangle of the same views,
same sensor, spp and seeds; the target is at most 1.5 times.

``--error-sources`` times issue 16's image sources instead, each against the
plain dataset view of the same poses, spp and sensor noise (alternating, so load
hits both alike): ``bayer_jpeg`` (render, RGGB mosaic, noise, OpenCV's EA
demosaic, white balance, sRGB, JPEG at quality 75) against the plain view
(render, grey noise, sRGB, PNG), target at most 1.5x; ``psf`` (the sensor's
PSF, 1 px at the centre and 2 px in the corners, plus vignetting) against the
plain render.

``--motion``: instead, a moving board (a 30 ms rolling shutter with a 10 ms
exposure, :data:`MOTION`) against the plain render of the same views at the
same spp, both with our sensor; the target is at most 3x.

Usage::

    .venv/bin/python benchmarks/perf/render.py [--spec SPEC] [--size WxH] [--spp N] [--repeats N] [--lighting PRESET]
    .venv/bin/python benchmarks/perf/render.py --warp [--size WxH] [--spp N] [--repeats N]
    .venv/bin/python benchmarks/perf/render.py --error-sources [--size WxH] [--spp N] [--repeats N]
    .venv/bin/python benchmarks/perf/render.py --motion [--size WxH] [--spp N] [--repeats N]
    .venv/bin/python benchmarks/perf/render.py --fisheye [--size WxH] [--spp N] [--repeats N]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time


#: The moving board of ``--motion``: a hand-held board's speeds, a webcam's readout and exposure.
MOTION = {"velocity_mps": [0.1, -0.05, 0.02], "angular_velocity_radps": [0.3, -0.2, 0.1], "exposure_s": 0.01,
          "rolling_shutter_s": 0.03}
#: ``--motion``'s target: a moving board renders in at most this many times the plain render's time.
MOTION_TARGET = 3.0


def time_motion(spec, lighting, repeats: int) -> float:
    """Seconds per image of the moving board (:data:`MOTION`) and of the still one, same views and spp.

    Each scene renders a warm-up view (kernel compilation), then every view is rendered still and moving
    back to back. Prints the timings and returns the median ratio of the pairs.
    """
    from scenes.spec import parse_spec
    from scenes.truth import make_ground_truth
    from renderer.scene import BoardScene

    moving_spec = parse_spec({**spec.to_dict(), "motion": MOTION})
    truth = make_ground_truth(moving_spec)  # the poses are the still spec's (motion has its own stream)
    scenes = {
        "still": BoardScene(spec.camera, spec.target, lighting, spec.render),
        "moving": BoardScene(spec.camera, spec.target, lighting, spec.render, motion=moving_spec.motion),
    }

    def timed(kind, view, seed):
        if kind == "moving":
            scenes[kind].set_motion(view.motion.velocity_mps, view.motion.angular_velocity_radps)
        return _timed(scenes[kind], view, seed)

    warm, times = _alternating(scenes, truth.views, timed)
    w, h = spec.camera.image_size
    print(f"motion benchmark: {w}x{h}, {spec.render.spp} spp ({spec.render.sampler}), lighting {lighting.preset}, "
          f"{repeats} views, motion {MOTION}")
    for kind, t in times.items():
        print(f"  {kind:7s} first (compile) {warm[kind]:.3f} s   median {statistics.median(t):.4f} s/image   "
              f"min {min(t):.4f}")
    ratio = statistics.median([a / b for a, b in zip(times["moving"], times["still"])])
    verdict = "within" if ratio <= MOTION_TARGET else "ABOVE"
    print(f"  ratio moving / still: {ratio:.3f} (median of {len(times['still'])} back-to-back pairs), "
          f"{verdict} the {MOTION_TARGET:g} target")
    return ratio


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", default=None, help="dataset spec (default: the embedded default)")
    parser.add_argument("--size", default=None, help="WxH override")
    parser.add_argument("--spp", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=9, help="timed views per sensor")
    parser.add_argument("--lighting", default=None, choices=("emissive", "uniform", "area"))
    parser.add_argument("--fisheye", action="store_true", help="fisheye vs Brown-Conrady (target 1.3) instead")
    parser.add_argument("--warp", action="store_true", help="time a warped, mis-scaled board (a mesh) against the "
                        "flat one instead")
    parser.add_argument("--error-sources", action="store_true", help="time Bayer + JPEG and the PSF (issue 16)")
    parser.add_argument("--motion", action="store_true", help="time a moving board (rolling shutter + motion blur) "
                        "against the still render instead")
    args = parser.parse_args(argv)
    if args.error_sources:
        return error_sources(args)

    from scenes.spec import load_spec
    from scenes.truth import make_ground_truth

    spec = load_spec(args.spec)
    size = tuple(int(s) for s in args.size.lower().split("x")) if args.size else None
    spec = spec.with_overrides(views=args.repeats + 1, size=size, spp=args.spp)
    lighting = dataclasses.replace(spec.lighting, preset=args.lighting) if args.lighting else spec.lighting
    if args.motion:
        time_motion(spec, lighting, args.repeats)
        return 0

    from renderer.scene import BoardScene, mi

    if args.warp:
        return warp_case(spec, lighting, args.repeats)
    truth = make_ground_truth(spec)
    if args.fisheye:
        from scenes.spec import LIBRARY  # noqa: PLC0415

        fe = load_spec(LIBRARY / "fisheye.toml").camera
        fe = fe.scaled_to(spec.camera.image_size) if fe.image_size != spec.camera.image_size else fe
        cams = {"brown_conrady": spec.camera, "fisheye": fe}
        scenes = {k: BoardScene(c, spec.target, lighting, spec.render, sensor="brown_conrady") for k, c in cams.items()}
        ref, base, target = "fisheye", "brown_conrady", 1.3
    else:
        scenes = {
            kind: BoardScene(spec.camera, spec.target, lighting, spec.render, sensor=kind)
            for kind in ("brown_conrady", "perspective")
        }
        ref, base, target = "brown_conrady", "perspective", 1.15

    warm, times = _alternating(scenes, truth.views, lambda kind, view, seed: _timed(scenes[kind], view, seed))

    w, h = spec.camera.image_size
    print(f"render benchmark: {w}x{h}, {spec.render.spp} spp ({spec.render.sampler}), lighting {lighting.preset}, "
          f"{args.repeats} views per sensor, variant {mi.variant()}")
    for kind in scenes:
        t = times[kind]
        print(f"  {kind:14s} first (compile) {warm[kind]:.3f} s   median {statistics.median(t):.4f} s/image   "
              f"min {min(t):.4f}   mean {statistics.mean(t):.4f}")
    ray_ns = _ray_generation_ns(scenes, w, h, spec.render.spp)
    print(f"  ray generation alone: {ref} {ray_ns[ref]:.2f} ns/ray, "
          f"{base} {ray_ns[base]:.2f} ns/ray (best of 3, {w * h * spec.render.spp} rays)")
    # each view is rendered by both sensors back to back, so a pair shares the machine's load
    pair = [a / b for a, b in zip(times[ref], times[base])]
    ratio = statistics.median(pair)
    ratio_min = min(times[ref]) / min(times[base])
    verdict = "within" if ratio <= target else "ABOVE"
    print(f"  ratio {ref} / {base}: {ratio:.3f} (median of {len(pair)} back-to-back pairs; "
          f"ratio of minima {ratio_min:.3f}), {verdict} the {target} target")
    return 0


def _ray_generation_ns(scenes: dict, w: int, h: int, spp: int) -> dict:
    """Ray generation alone (the sensors' own cost), ns per ray: one ray per sample of a whole image, best of 3."""
    from renderer.scene import dr, mi  # noqa: PLC0415 (Mitsuba/drjit: seconds to load, only when timing)

    n = w * h * spp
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
    return ray_ns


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


def _alternating(kinds, views, timed) -> tuple[dict, dict]:
    """``timed(kind, view, seed)`` of every kind on the first view (warm-up: kernel compilation), then on each
    further view every kind in turn, so that load from other processes hits all alike.

    Returns ``(warm, times)``: seconds of the warm-up per kind, and the list of timed seconds per kind.
    """
    warm = {kind: timed(kind, views[0], 0) for kind in kinds}
    times = {kind: [] for kind in kinds}
    for i, view in enumerate(views[1:], start=1):
        for kind in kinds:
            times[kind].append(timed(kind, view, i))
    return warm, times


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
    warm, times = _alternating(scenes, truth.views, lambda kind, view, seed: _timed(scenes[kind], view, seed))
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

#: Issue 16's cases: name -> (changes to the spec, what is timed: "view" = render + sensor + encoding, "render").
ERROR_SOURCE_CASES = {
    "bayer_jpeg": ({"sensor": {"bayer": "RGGB", "demosaic": "ea", "jpeg_quality": 75}}, "view", 1.5),
    "psf": ({"optics": {"psf_sigma_px": 1.0, "psf_sigma_corner_px": 2.0, "vignetting": [-0.3, 0.0, 0.0]}}, "render",
            None),
}


def error_sources(args) -> int:
    """Seconds per view of each error source against the plain view of the same poses (median of pairs)."""
    from scenes.spec import load_spec, parse_spec, rng_for
    from scenes.truth import make_ground_truth

    base = load_spec(args.spec)
    size = tuple(int(s) for s in args.size.lower().split("x")) if args.size else None
    base = base.with_overrides(views=args.repeats + 1, size=size, spp=args.spp)

    from renderer import pipeline
    from renderer.scene import BoardScene, dr

    truth = make_ground_truth(base)
    w, h = base.camera.image_size
    print(f"error-source benchmark: {w}x{h}, {base.render.spp} spp, {args.repeats} views per case")
    for name, (changes, what, target) in ERROR_SOURCE_CASES.items():
        d = base.to_dict()
        for section, keys in changes.items():
            d[section] = {**d.get(section, {}), **keys}
        specs = {"plain": base, name: parse_spec(d, where=name)}
        scenes = {k: BoardScene(s.camera, s.target, s.lighting, s.render, optics=s.optics) for k, s in specs.items()}

        def timed(kind, view, seed):
            spec, scene = specs[kind], scenes[kind]
            dr.sync_thread()
            t0 = time.perf_counter()
            linear = scene.render_view(view.rvec, view.tvec, seed)
            if what == "view":
                image = pipeline.simulate_view(linear, spec.sensor, rng_for(spec.seed, "noise", view.name))
                pipeline.encode_view(image, spec.sensor)
            return time.perf_counter() - t0

        _, times = _alternating(specs, truth.views, timed)
        ratio = statistics.median(a / b for a, b in zip(times[name], times["plain"]))
        verdict = "" if target is None else f", {'within' if ratio <= target else 'ABOVE'} the {target}x target"
        print(f"  {name:11s} ({what}) median {statistics.median(times[name]):.4f} s against plain "
              f"{statistics.median(times['plain']):.4f} s: ratio {ratio:.3f}{verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
