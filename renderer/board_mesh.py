"""The built board (:mod:`scenes.board_shape`) as a Mitsuba triangle mesh whose texture follows the surface.

The flat board is a ``rectangle`` (:func:`renderer.scene.scene_dict`). A
warped or mis-scaled one is a mesh over a lattice of design points
``(x, y)`` covering the physical board (:func:`lattice_m`): each vertex sits at
``BoardShape.built_points_m(x, y)`` and carries the rectangle's own texture
coordinate of its design point, ``uv = ((x - x_min) / W, (y - y_min) / H)``, so
every texture (:mod:`renderer.targets`) is printed on the built surface exactly
where the design puts it: a corner's texture point is rendered at its built
position, which is what the truth projects. The lattice contains the point
grid's coordinates (:data:`SUBDIVISIONS` vertices per point spacing, anchored
at the first point), so every corner is a vertex and only the surface between
vertices is approximated; :func:`mesh_error_m` measures that approximation
(the largest distance between the built surface and its piecewise-linear mesh).
For a 1 mm (x) and 0.5 mm (y) mrcal bow of the default 9 x 6, 25 mm board it is
0.13 micrometres (55296 triangles), 4.3e-4 px at most for the default camera at its
nearest pose (fx / Z = 1000 px / 0.3 m), 230 times under the 0.1 px corner tolerance
(``tests/test_board_shape.py`` asserts < 1e-3 px).

Triangles are wound so that their normal is the board's ``-z`` (towards the
cameras, like the rectangle's flipped normal); there are no vertex normals, so
shading uses the faces' normals.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from renderer.llvm import mitsuba_llvm

mi = mitsuba_llvm()

#: Mesh vertices per spacing of the target's points (a chessboard's square), along x and y.
SUBDIVISIONS = 16


def _axis(lo: float, hi: float, anchor: float, step: float) -> np.ndarray:
    """Sorted lattice coordinates ``anchor + k step`` inside ``(lo, hi)``, plus ``lo`` and ``hi``."""
    k0, k1 = np.ceil((lo - anchor) / step), np.floor((hi - anchor) / step)
    inner = anchor + step * np.arange(k0, k1 + 1)
    inner = inner[(inner > lo + 1e-9 * step) & (inner < hi - 1e-9 * step)]
    return np.concatenate([[lo], inner, [hi]])


def _pitch(coords: np.ndarray) -> float:
    d = np.diff(np.unique(np.round(coords, 12)))
    return float(d.min()) if len(d) else 1.0


def lattice_m(target, subdivisions: int = SUBDIVISIONS) -> tuple[np.ndarray, np.ndarray]:
    """The mesh's design coordinates: ``(xs, ys)``, metres, board frame (module docstring)."""
    pts = target.object_points()
    x0, y0, x1, y1 = (float(v) for v in target.outline_m())
    xs = _axis(x0, x1, float(pts[:, 0].min()), _pitch(pts[:, 0]) / subdivisions)
    ys = _axis(y0, y1, float(pts[:, 1].min()), _pitch(pts[:, 1]) / subdivisions)
    return xs, ys


def mesh_arrays(target, shape, subdivisions: int = SUBDIVISIONS):
    """Vertices (n, 3) metres, texture coordinates (n, 2) and faces (m, 3) of the built board's mesh."""
    xs, ys = lattice_m(target, subdivisions)
    x0, y0, x1, y1 = (float(v) for v in target.outline_m())
    gx, gy = np.meshgrid(xs, ys)  # row j along y, column i along x
    xy = np.stack([gx.ravel(), gy.ravel()], 1)
    vertices = shape.built_points_m(target, xy)
    uv = np.stack([(xy[:, 0] - x0) / (x1 - x0), (xy[:, 1] - y0) / (y1 - y0)], 1)
    nx = len(xs)
    j, i = np.meshgrid(np.arange(len(ys) - 1), np.arange(nx - 1), indexing="ij")
    a = (j * nx + i).ravel()  # (i, j); b = (i + 1, j); c = (i, j + 1); d = (i + 1, j + 1)
    b, c, d = a + 1, a + nx, a + nx + 1
    # (a, c, b): normal (c - a) x (b - a) = y x x = -z, towards the cameras
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    return vertices, uv, faces


def mesh_error_m(target, shape, subdivisions: int = SUBDIVISIONS, samples: int = 4) -> float:
    """The largest distance (metres) between the built surface and its mesh, on ``samples^2`` points per triangle pair.

    In each lattice cell, points at barycentric positions of both triangles are
    put on the exact surface (:meth:`BoardShape.built_points_m`) and on the mesh
    (the linear interpolation of the triangle's vertices, as the renderer's
    texture coordinates are interpolated), and the distance is taken.
    """
    xs, ys = lattice_m(target, subdivisions)
    t = (np.arange(samples) + 0.5) / samples
    fu, fv = np.meshgrid(t, t)
    fu, fv = fu.ravel(), fv.ravel()
    worst = 0.0
    for j in range(len(ys) - 1):
        x_lo, x_hi = xs[:-1], xs[1:]
        y_lo, y_hi = ys[j], ys[j + 1]
        corners = {}
        for key, (X, Y) in {"a": (x_lo, y_lo), "b": (x_hi, y_lo), "c": (x_lo, y_hi), "d": (x_hi, y_hi)}.items():
            corners[key] = shape.built_points_m(target, np.stack([X, np.full_like(X, Y)], 1))
        px = x_lo[:, None] + fu[None] * (x_hi - x_lo)[:, None]
        py = y_lo + fv[None] * (y_hi - y_lo) + 0 * px
        exact = shape.built_points_m(target, np.stack([px.ravel(), py.ravel()], 1)).reshape(px.shape + (3,))
        lower = (fu + fv <= 1.0)[None, :, None]  # triangle (a, b, c) below the diagonal, (b, c, d) above it
        A, B, C, D = (corners[k][:, None, :] for k in "abcd")
        u, v = fu[None, :, None], fv[None, :, None]
        tri1 = A + u * (B - A) + v * (C - A)
        tri2 = D + (1 - u) * (C - D) + (1 - v) * (B - D)
        worst = max(worst, float(np.max(np.linalg.norm(np.where(lower, tri1, tri2) - exact, axis=-1))))
    return worst


def board_mesh(target, shape, board: dict[str, Any]) -> "mi.Mesh":
    """The built board as a Mitsuba mesh with the rectangle's ``bsdf`` and ``emitter`` (dicts of ``board``)."""
    vertices, uv, faces = mesh_arrays(target, shape)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(board["bsdf"])
    if "emitter" in board:
        props["emitter"] = mi.load_dict(board["emitter"])
    mesh = mi.Mesh("board", len(vertices), len(faces), props=props, has_vertex_normals=False,
                   has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(vertices.astype(np.float32).ravel())
    params["vertex_texcoords"] = mi.Float(uv.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    params.update()
    return mesh
