"""Exact pixel coverage of a projected polygon, for the renderer's edge tests (no corner detector)."""

from __future__ import annotations

import numpy as np


def clip(poly, axis, bound, keep_below):
    """Sutherland-Hodgman: clip a closed polygon (N, 2) by the half-plane p[axis] <= bound (or >=)."""
    out = []
    n = len(poly)
    for k in range(n):
        a, b = poly[k], poly[(k + 1) % n]
        ina = a[axis] <= bound if keep_below else a[axis] >= bound
        inb = b[axis] <= bound if keep_below else b[axis] >= bound
        if ina:
            out.append(a)
        if ina != inb:
            s = (bound - a[axis]) / (b[axis] - a[axis])
            out.append(a + s * (b - a))
    return np.array(out) if out else np.zeros((0, 2))


def area_in_box(poly, u0, u1, v0, v1):
    """Area of the polygon (N, 2) inside the box [u0, u1] x [v0, v1] (pixels^2)."""
    for axis, bound, below in ((0, u0, False), (0, u1, True), (1, v0, False), (1, v1, True)):
        poly = clip(poly, axis, bound, below)
        if len(poly) < 3:
            return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
