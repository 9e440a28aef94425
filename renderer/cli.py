"""``zhangbench render [SPEC] --out DIR``: render a dataset (images + ground truth) from a TOML spec.

Without SPEC the embedded default (``scenes/library/default.toml``) is rendered.
``--views``, ``--size WxH`` (rescales fx, fy, cx, cy with the image), ``--spp``
and ``--seed`` override the spec. Prints a progress bar (stderr) and a one-line
timing summary.
"""

from __future__ import annotations

import argparse
import re

from scenes.spec import SpecError


def _size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) <= 0 or int(m.group(2)) <= 0:
        raise argparse.ArgumentTypeError(f"--size must be WxH with positive integers, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", nargs="?", default=None, help="dataset spec (TOML path or library name); default: the embedded default")
    parser.add_argument("--out", required=True, help="output dataset folder (created; replaced only when it is a complete dataset of ours with "
                        "nothing else in it, refused otherwise)")
    parser.add_argument("--views", type=int, default=None, help="number of views")
    parser.add_argument("--size", type=_size, default=None, metavar="WxH", help="image size; rescales fx, fy, cx, cy")
    parser.add_argument("--spp", type=int, default=None, help="samples per pixel")
    parser.add_argument("--seed", type=int, default=None, help="dataset seed (poses, sampling, noise)")
    parser.add_argument("--no-exr", action="store_true", help="do not write the linear .exr images")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from scenes.spec import load_spec

    spec = load_spec(args.spec)
    for name in ("views", "spp", "seed"):
        value = getattr(args, name)
        if value is not None and value < (0 if name == "seed" else 1):
            raise SpecError(f"--{name} must be {'>= 0' if name == 'seed' else 'positive'}, got {value}")
    if any(getattr(args, k) is not None for k in ("views", "size", "spp", "seed")):
        spec = spec.with_overrides(views=args.views, size=args.size, spp=args.spp, seed=args.seed)

    from renderer.dataset import render_dataset

    summary = render_dataset(spec, args.out, progress=not args.quiet, exr=not args.no_exr)
    print(summary.line())
    return 0
