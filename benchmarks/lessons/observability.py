"""What the views determine: rank, weakest singular values and null directions of V and of J^T J.

Two matrices tell whether a calibration *can* succeed, before any estimate:

- ``V`` of Zhang's eq. (9) (:func:`calib.zhang.closed_form.constraint_matrix`,
  restricted to the model's unknowns by :func:`~calib.zhang.closed_form.unknowns`):
  the closed form needs a one-dimensional null space, so rank ``m - 1``;
- ``J``, the Jacobian of all residuals with respect to all free parameters
  (intrinsics and 6 per view) at the truth
  (:func:`calib.zhang.jacobians.project_views`): the maximum-likelihood
  estimate is determined only where ``J^T J`` is non-singular.

Columns are scaled to unit norm before each SVD (a pixel of ``cx`` and a
metre of ``tz`` are not comparable otherwise), so a singular vector is a
direction in normalised parameters: its large entries name the parameters
that trade against each other. For the intrinsics the poses are eliminated
first (the Schur complement of the normalised ``J^T J``), so the weakest
intrinsic direction is the one that no change of the poses can reveal.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calib.solve.arrow import schur_complement
from calib.zhang import closed_form as cf_mod
from calib.zhang.homography import estimate_homographies
from calib.zhang.inputs import pack_views
from calib.zhang.jacobians import project_views
from scenes import lenses
from scenes.camera import pixel_rays
from scenes.grid import pixel_grid

#: A normalised singular value below this fraction of the largest counts as zero (rank).
RANK_RTOL = 1e-8


@dataclasses.dataclass
class Direction:
    """A weak direction: ``(name, component)`` pairs, largest first, of a unit vector."""

    components: list

    def names(self, share: float = 0.25) -> list[str]:
        """The parameters whose squared component is at least ``share`` times the largest one's."""
        if not self.components:
            return []
        top = abs(self.components[0][1])
        return [n for n, c in self.components if c * c >= share * top * top]

    def text(self, n: int = 4) -> str:
        return ", ".join(f"{name} {c:+.2f}" for name, c in self.components[:n])


def _direction(vec: np.ndarray, names) -> Direction:
    vec = np.asarray(vec, float)
    vec = vec / (np.linalg.norm(vec) or 1.0)
    order = np.argsort(-np.abs(vec), kind="stable")
    sign = np.sign(vec[order[0]]) or 1.0
    return Direction([(names[i], float(sign * vec[i])) for i in order])


def _rank(sv: np.ndarray) -> int:
    return int(np.sum(sv > RANK_RTOL * sv[0])) if len(sv) and sv[0] > 0 else 0


def free_intrinsics(model: dict) -> list[str]:
    """The free intrinsic names of a model: K's, then its lens's radial, tangential and prism terms (scenes.lenses)."""
    names = [] if model.get("fix_aspect") else ["fx", "fy"]
    if model.get("fix_aspect"):
        names.append("f")
    if not model.get("fix_principal_point"):
        names += ["cx", "cy"]
    if model.get("skew"):
        names.append("skew")
    lens = lenses.get(model.get("lens", lenses.DEFAULT), where="model.lens")
    names += list(lens.radial[: int(model.get("radial", len(lens.radial)))])
    if model.get("tangential", True):
        names += list(lens.tangential)
    return names + list(lens.prism)


def v_analysis(object_points, image_points, image_size, model: dict, K_true=None) -> dict:
    """Rank and null direction of Zhang's ``V`` (columns normalised) for the model's unknowns.

    Returns
    -------
    dict
        ``rows``, ``cols``, ``rank``, ``needed`` (``cols - 1``: b is the one null vector),
        ``singular_values`` (normalised, descending), ``unknowns`` (names of b's entries),
        ``solution`` (:class:`Direction` of the smallest: b) and ``weakest`` (the next one).
    """
    views = pack_views(object_points, image_points, image_size)
    H, _ = estimate_homographies(views.board_xy, views.uv_px, views.mask)
    w, h = views.image_size
    s = 2.0 / (w + h)
    c = (0.5 * (w - 1), 0.5 * (h - 1))
    N = np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])
    P = cf_mod.unknowns(bool(model.get("skew")), bool(model.get("fix_principal_point")),
                        1.0 if model.get("fix_aspect") else None)
    A = cf_mod.constraint_matrix(N @ H) @ P
    col = np.maximum(np.linalg.norm(A, axis=0), 1e-300)
    A = A / col
    _, sv, Vt = np.linalg.svd(A, full_matrices=True)
    sv_full = np.zeros(A.shape[1])
    sv_full[: len(sv)] = sv
    names = [("B11", "B12", "B22", "B13", "B23", "B33")[int(np.argmax(P[:, j]))] for j in range(P.shape[1])]
    if P[2, 0] != 0 and P[0, 0] != 0:
        names[0] = "B11+a^2 B22"
    # the last right singular vector is b itself (V b = 0); the one before is the direction in which b is
    # least determined: a second null vector when the rank is below m - 1
    out = {"rows": A.shape[0], "cols": A.shape[1], "rank": _rank(sv_full), "needed": A.shape[1] - 1,
           "singular_values": sv_full.tolist(), "unknowns": names, "solution": _direction(Vt[-1], names),
           "weakest": _direction(Vt[-2], names)}
    if K_true is not None:
        # with the truth known, b_true is known: the weakest direction is the one orthogonal to it (in the
        # normalised unknowns), exactly; its singular value says how well b_true stands apart
        Ki = np.linalg.inv(N @ np.asarray(K_true, float))
        Bt = Ki.T @ Ki
        bt = np.array([Bt[0, 0], Bt[0, 1], Bt[1, 1], Bt[0, 2], Bt[1, 2], Bt[2, 2]])
        ct = np.linalg.lstsq(P, bt, rcond=None)[0] * col
        ct = ct / np.linalg.norm(ct)
        Q, _ = np.linalg.qr(np.eye(len(ct)) - np.outer(ct, ct))
        basis = Q[:, :len(ct) - 1]  # an orthonormal basis of the complement of b_true
        M = A @ basis
        _, s2, W = np.linalg.svd(M, full_matrices=True)  # full: fewer equations than unknowns leave zeros
        s_full = np.zeros(M.shape[1])
        s_full[:len(s2)] = s2
        out["weakest"] = _direction(basis @ W[-1], names)
        out["weakest_singular_value"] = float(s_full[-1])
        out["residual_of_truth"] = float(np.linalg.norm(A @ ct))
    return out


def jacobian(camera, rvecs, tvecs, object_points, model: dict):
    """The Jacobian of all residuals at the given camera and poses, free intrinsics then 6 per view.

    Returns
    -------
    J : (2 N_total, n_g + 6 V) ndarray
    names : list of str
        ``fx ... k1 ..``, then ``view_000.rx .. view_000.tz``, ...
    n_g : int
    """
    intr = camera.to_vector()
    free = free_intrinsics({**dict(model), "lens": camera.model})
    rows = [camera.param_names.index(n) for n in free if n != "f"]
    if "f" in free:
        rows = [0, 1] + rows
    V = len(object_points)
    blocks, names = [], list(free)
    per_view = []
    for v in range(V):
        X = np.asarray(object_points[v], float)[None, :, :2]
        _, Jg, Jp = project_views(X, intr, np.asarray(rvecs[v], float)[None], np.asarray(tvecs[v], float)[None],
                                  jacobian=True, rows=rows, lens=camera.lens)
        Jg = Jg[0].reshape(len(rows), -1).T  # (2N, rows)
        if "f" in free:  # fx = fy = f: one column, the sum
            Jg = np.concatenate([Jg[:, :1] + Jg[:, 1:2], Jg[:, 2:]], axis=1)
        per_view.append((Jg, Jp[0].reshape(6, -1).T))
        names += [f"view_{v:03d}.{p}" for p in ("rx", "ry", "rz", "tx", "ty", "tz")]
    n_g = len(free)
    n_rows = sum(jg.shape[0] for jg, _ in per_view)
    J = np.zeros((n_rows, n_g + 6 * V))
    r = 0
    for v, (jg, jp) in enumerate(per_view):
        J[r:r + len(jg), :n_g] = jg
        J[r:r + len(jg), n_g + 6 * v:n_g + 6 * v + 6] = jp
        r += len(jg)
    return J, names, n_g


def edge_sensitivity(camera, model: dict, cols: int = 16) -> np.ndarray:
    """d(projection of the true rays through the image's border pixels) / d(free intrinsics), (2 M, n_g).

    The rays are fixed (those of ``camera`` through a ring of border pixels), so this is how the
    projection at the edges of the image moves when the intrinsics move.
    """
    shape, uv = pixel_grid(camera.image_size, cols)
    grid = uv.reshape(shape + (2,))
    ring = np.concatenate([grid[0], grid[-1], grid[1:-1, 0], grid[1:-1, -1]])
    xy, ok = pixel_rays(ring, camera)
    xy = xy[ok]
    # a "board" on the plane z = 1 of the camera: X_c = (x, y, 1) for R = I, t = (0, 0, 1)
    J, _, n_g = jacobian(camera, [np.zeros(3)], [np.array([0.0, 0.0, 1.0])],
                         [np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)], model)
    return J[:, :n_g]


def j_analysis(camera, rvecs, tvecs, object_points, model: dict) -> dict:
    """Rank and weakest directions of the normalised ``J^T J`` at ``camera`` and the poses.

    Returns
    -------
    dict
        ``cols``, ``rank``, ``singular_values`` (of the normalised J, descending),
        ``weakest`` (:class:`Direction` over all parameters),
        ``intrinsic_share`` (squared norm of its intrinsic part),
        ``schur_eigenvalues`` (ascending) and ``schur_weakest`` (:class:`Direction`
        over the intrinsics, poses eliminated).
    """
    J, names, n_g = jacobian(camera, rvecs, tvecs, object_points, model)
    norms = np.linalg.norm(J, axis=0)
    Jn = J / np.maximum(norms, 1e-300)
    _, sv, Vt = np.linalg.svd(Jn, full_matrices=False)
    weakest = Vt[-1]
    G = Jn.T @ Jn
    V = (len(names) - n_g) // 6
    W = G[:n_g, n_g:].reshape(n_g, V, 6).transpose(1, 0, 2)  # (V, n_g, 6)
    Vb = np.stack([G[n_g + 6 * v:n_g + 6 * v + 6, n_g + 6 * v:n_g + 6 * v + 6] for v in range(V)])
    S = schur_complement(G[:n_g, :n_g], W, Vb, pinv=True)  # a degenerate view's pose block may be singular
    ev, evec = np.linalg.eigh(0.5 * (S + S.T))
    # the intrinsic null space (eigenvalues numerically zero): its projector's diagonal says how much of
    # each parameter lies in it; with no null space, the weakest eigenvector stands for it
    null_dim = int(np.sum(ev <= RANK_RTOL * max(ev[-1], 1e-300)))
    # the intrinsic direction the image's edges depend on most per unit of information:
    # maximise |G d|^2 / (d^T S d), G the edge sensitivity in normalised parameters
    G = edge_sensitivity(camera, model) / np.maximum(norms[:n_g], 1e-300)
    evp = np.maximum(ev, ev[-1] * 1e-14)
    Sih = evec @ np.diag(evp ** -0.5) @ evec.T
    M = Sih @ G.T @ G @ Sih
    mev, mvec = np.linalg.eigh(0.5 * (M + M.T))
    edge_dir = Sih @ mvec[:, -1]
    basis = evec[:, :max(null_dim, 1)]
    in_null = np.sum(basis * basis, axis=1)
    return {"cols": J.shape[1], "rank": _rank(sv), "singular_values": sv.tolist(),
            "weakest": _direction(weakest, names),
            "intrinsic_share": float(np.sum(weakest[:n_g] ** 2)),
            "schur_eigenvalues": ev.tolist(), "schur_weakest": _direction(evec[:, 0], names[:n_g]),
            "schur_second": _direction(evec[:, 1], names[:n_g]) if n_g > 1 else None,
            "schur_null_dim": null_dim,
            "edge_weakest": _direction(edge_dir, names[:n_g]),
            "unobservable": [names[i] for i in np.argsort(-in_null, kind="stable") if in_null[i] >= 0.2 * in_null.max()],
            "intrinsic_names": names[:n_g]}
