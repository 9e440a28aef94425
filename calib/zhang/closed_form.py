"""Stage 2 (Zhang, MSR-TR-98-71, Sections 2.3 and 3.1, Appendix B): intrinsics in closed form.

Why a homography constrains K
-----------------------------
With ``H = [h1 h2 h3] = lambda K [r1 r2 t]`` and ``r1``, ``r2`` orthonormal,
every view gives two equations on ``K`` (Zhang's eqs. (3), (4))::

    h1^T B h2 = 0,     h1^T B h1 = h2^T B h2,      B = K^-T K^-1.

``B`` is symmetric, so it is the six numbers
``b = [B11, B12, B22, B13, B23, B33]`` and each equation is linear in ``b``:
``hi^T B hj = v_ij^T b`` with (Zhang's eq. (7))::

    v_ij = [hi1 hj1, hi1 hj2 + hi2 hj1, hi2 hj2,
            hi3 hj1 + hi1 hj3, hi3 hj2 + hi2 hj3, hi3 hj3]

Stacking ``[v_12^T; (v_11 - v_22)^T]`` of all ``n`` views gives ``V b = 0``
(eq. (9)); ``b`` is the right singular vector of ``V`` with the smallest
singular value, known up to scale *and sign*.

Constraints of the model, as a change of unknowns
-------------------------------------------------
Instead of Zhang's extra row ``[0, 1, 0, 0, 0, 0] b = 0`` for a zero skew
(Section 3.1), each known relation is built into the unknowns, ``b = P c``,
so it holds exactly:

- zero skew: ``B12 = 0``;
- known principal point: the image is first shifted so the principal point is
  at the origin, then ``B13 = B23 = 0``;
- known aspect ratio ``a = fx / fy`` (with zero skew): ``B22 = a^2 B11``.

``c`` has ``m`` entries, one scale is free, so ``n`` views (``2n`` equations)
are enough when ``2n >= m - 1``: 3 views with skew, 2 without.

Conditioning
------------
``B`` mixes entries of order ``1/f^2`` and 1; the homographies are first
premultiplied by ``N``, an isotropic scaling of the image to about unit size
centred on the image (or on the known principal point), and the intrinsics
of ``N K`` are mapped back by ``K = N^-1 (N K)``. ``N`` is upper triangular,
so ``N K`` is a valid intrinsic matrix with the same skew-zero-ness and
aspect ratio.

From B to K (Appendix B)
------------------------
With ``b`` scaled so ``B = lambda K^-T K^-1`` is positive definite::

    v0     = (B12 B13 - B11 B23) / (B11 B22 - B12^2)
    lambda = B33 - (B13^2 + v0 (B12 B13 - B11 B23)) / B11
    alpha  = sqrt(lambda / B11)
    beta   = sqrt(lambda B11 / (B11 B22 - B12^2))
    gamma  = -B12 alpha^2 beta / lambda
    u0     = gamma v0 / beta - B13 alpha^2 / lambda

(``alpha, beta, gamma, u0, v0`` are ``fx, fy, skew, cx, cy``.) The sign of
``b`` is chosen so ``B11 > 0``; if ``B`` is still not positive definite the
views do not determine K and we say so.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from calib.errors import CalibrationError

#: Below this ratio of the second-smallest to the largest singular value of V P,
#: the null space of the constraints is more than one-dimensional.
RANK_TOL = 1e-10
#: Views whose board planes are all within this angle (degrees) of the image plane,
#: or of each other, are refused as degenerate before solving.
PARALLEL_DEG = 1.0
#: When the closed form fails, views within this angle are named as the likely cause
#: (the plane normals come from homographies biased by lens distortion, so only a
#: failure makes a looser threshold safe).
NEARLY_PARALLEL_DEG = 10.0


#: The Levi-Civita symbol: ``einsum("ijk,j,k->i", eps, a, b)`` is ``a x b``.
LEVI_CIVITA = np.zeros((3, 3, 3))
LEVI_CIVITA[0, 1, 2] = LEVI_CIVITA[1, 2, 0] = LEVI_CIVITA[2, 0, 1] = 1.0
LEVI_CIVITA[0, 2, 1] = LEVI_CIVITA[2, 1, 0] = LEVI_CIVITA[1, 0, 2] = -1.0


@dataclasses.dataclass
class ClosedForm:
    """The closed-form solution and how it was found.

    Attributes
    ----------
    K : (3, 3) ndarray, pixels
    b : (6,) ndarray
        ``[B11, B12, B22, B13, B23, B33]`` of the conditioned image, sign fixed, unit norm.
    singular_values : (m,) ndarray
        Of the constraint matrix ``V P`` (descending).
    N : (3, 3) ndarray
        The conditioning transform of the image.
    """

    K: np.ndarray
    b: np.ndarray
    singular_values: np.ndarray
    N: np.ndarray
    #: Why the full closed form was not used (:func:`initial_intrinsics`), or ``""`` when it was.
    fallback: str = ""
    #: The full closed form's error when it failed (the refusal to give if the fallback's refinement fails too).
    failure: CalibrationError | None = None


def v_ij(H: np.ndarray, i, j) -> np.ndarray:
    """Zhang's eq. (7): ``v_ij`` for columns ``i, j`` (0-based) of each (V, 3, 3) homography -> (V, 6).

    ``i`` and ``j`` may also be equal-length lists of columns; then the result is (V, len(i), 6).
    """
    hi, hj = H[:, :, i], H[:, :, j]
    return np.stack(
        [
            hi[:, 0] * hj[:, 0],
            hi[:, 0] * hj[:, 1] + hi[:, 1] * hj[:, 0],
            hi[:, 1] * hj[:, 1],
            hi[:, 2] * hj[:, 0] + hi[:, 0] * hj[:, 2],
            hi[:, 2] * hj[:, 1] + hi[:, 1] * hj[:, 2],
            hi[:, 2] * hj[:, 2],
        ],
        axis=-1,
    )


def constraint_matrix(H: np.ndarray) -> np.ndarray:
    """Zhang's eq. (9): the (2V, 6) matrix ``V`` with ``V b = 0``, each view's homography scaled to unit norm."""
    H = H / np.sqrt(np.einsum("vij,vij->v", H, H))[:, None, None]
    v = v_ij(H, [0, 0, 1], [1, 0, 1])  # (V, 3, 6): v_12, v_11, v_22
    return np.concatenate([v[:, 0], v[:, 1] - v[:, 2]], axis=0)


def unknowns(skew: bool, principal_point_known: bool, aspect: float | None) -> np.ndarray:
    """The (6, m) matrix ``P`` with ``b = P c``: which B entries are free and how they are tied."""
    return _unknowns(bool(skew), bool(principal_point_known), None if aspect is None else float(aspect)).copy()


@functools.lru_cache(maxsize=64)
def _unknowns(skew: bool, principal_point_known: bool, aspect: float | None) -> np.ndarray:
    cols = []
    e = np.eye(6)
    if aspect is not None and not skew:
        cols.append(e[0] + aspect**2 * e[2])  # B22 = a^2 B11
    else:
        cols.append(e[0])
        cols.append(e[2])
    if skew:
        cols.append(e[1])
    if not principal_point_known:
        cols.append(e[3])
        cols.append(e[4])
    cols.append(e[5])
    order = np.argsort([int(np.argmax(c)) for c in cols], kind="stable")
    return np.stack([cols[k] for k in order], axis=1)


def min_views(skew: bool, principal_point_known: bool, aspect: float | None) -> int:
    """Fewest views whose ``2 n`` equations fix the ``m - 1`` ratios of ``c``."""
    # the columns of unknowns(): B11 and B22 (one if tied by the aspect), B12, B13 and B23, B33
    m = (1 if aspect is not None and not skew else 2) + int(skew) + (0 if principal_point_known else 2) + 1
    return max(1, -(-(m - 1) // 2))


def intrinsics_from_b(b: np.ndarray, *, with_lambda: bool = False):
    """Zhang's Appendix B: ``(fx, fy, skew, cx, cy)`` from ``b``, or ``None`` if B is not positive definite.

    With ``with_lambda``, ``(fx, fy, skew, cx, cy, lambda)``: also the scale of ``B = lambda K^-T K^-1``.
    """
    B11, B12, B22, B13, B23, B33 = b
    den = B11 * B22 - B12 * B12
    if not (B11 > 0 and den > 0):
        return None
    v0 = (B12 * B13 - B11 * B23) / den
    lam = B33 - (B13 * B13 + v0 * (B12 * B13 - B11 * B23)) / B11
    if not lam > 0:
        return None
    alpha = np.sqrt(lam / B11)
    beta = np.sqrt(lam * B11 / den)
    gamma = -B12 * alpha * alpha * beta / lam
    u0 = gamma * v0 / beta - B13 * alpha * alpha / lam
    if with_lambda:
        return alpha, beta, gamma, u0, v0, lam
    return alpha, beta, gamma, u0, v0


def plane_normals(H: np.ndarray, image_size) -> np.ndarray:
    """Approximate unit normals of each board plane in the camera frame, (V, 3).

    The vanishing line of the board plane is ``l = H^-T [0, 0, 1]^T``, and the
    plane normal is ``K^T l``. K is not known yet: a guess with the
    principal point at the image centre and ``f = (w + h) / 2`` is used. The
    guess changes the angles a little but not their zero-ness: a board
    parallel to the image has ``l ~ [0, 0, 1]`` (normal on the axis) for any
    K, and parallel boards share ``l`` for any K.
    """
    w, h = image_size
    f = 0.5 * (w + h)
    K0 = np.array([[f, 0.0, 0.5 * (w - 1)], [0.0, f, 0.5 * (h - 1)], [0.0, 0.0, 1.0]])
    # H^-T e3 is the last row of H^-1, proportional to h1 x h2 (the last row of adj(H)); only its direction counts.
    l = np.einsum("ijk,vj,vk->vi", LEVI_CIVITA, H[:, :, 0], H[:, :, 1])
    n = l @ K0  # (K0^T l)^T
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    return n * np.sign(n[:, 2:3] + (n[:, 2:3] == 0))


def _names_text(names, limit: int = 6) -> str:
    names = list(names)
    text = ", ".join(repr(n) for n in names[:limit])
    return text + (f", ... {len(names) - limit} more" if len(names) > limit else "")


def check_views_not_parallel(H: np.ndarray, image_size, names, parallel_deg: float = PARALLEL_DEG,
                             why: str = "") -> None:
    """Refuse view sets whose planes are all parallel to the image, or all parallel to each other.

    Zhang's Section 4 (degenerate configurations): a view whose plane is
    parallel to the image contributes no information on the focal lengths,
    and a second view parallel to the first adds no new constraint (its
    ``v_ij`` rows are those of the first). The method needs tilted views in
    several orientations.

    Parameters
    ----------
    why : str
        Prefix for the message (e.g. that the closed form failed).

    Raises
    ------
    CalibrationError
        ``degenerate_views``, naming which degeneracy.
    """
    check_normals_not_parallel(plane_normals(H, image_size), names, parallel_deg, why)


def check_normals_not_parallel(n: np.ndarray, names, parallel_deg: float = PARALLEL_DEG, why: str = "") -> None:
    """:func:`check_views_not_parallel` on given unit board normals (V, 3), camera frame (e.g. of refined poses)."""
    tilt = np.degrees(np.arccos(np.clip(np.abs(n[:, 2]), -1.0, 1.0)))
    if np.all(tilt < parallel_deg):
        raise CalibrationError(
            "degenerate_views",
            f"{why}all {len(n)} views ({_names_text(names)}) show the board parallel to the image plane "
            f"(tilts {np.round(tilt, 3).tolist()} deg, "
            f"all below {parallel_deg} deg): Zhang's method needs tilted views (Zhang 1998, Section 4); "
            "tilt the board by 20-50 degrees in different directions",
        )
    cosang = np.clip(np.abs(n @ n.T), -1.0, 1.0)
    angle = np.degrees(np.arccos(cosang))
    if len(n) > 1 and np.all(angle < parallel_deg):
        raise CalibrationError(
            "degenerate_views",
            f"{why}all {len(n)} views ({_names_text(names)}) show the board in parallel planes "
            f"(largest angle between two views' boards "
            f"{angle.max():.3g} deg, below {parallel_deg} deg): moving a board without rotating it adds no "
            "constraint on K (Zhang 1998, Section 4); rotate the board between views",
        )


def suspect_views(H: np.ndarray, image_size, names, near_deg: float = NEARLY_PARALLEL_DEG) -> str:
    """Name the views that most likely made the closed form fail: nearly parallel to the image or to another view.

    Returns
    -------
    text : str
        A sentence starting with ``"; "`` naming the views (by index and
        name) whose board is within ``near_deg`` of the image plane and the
        pairs of views within ``near_deg`` of each other, or ``""`` if none is.
    """
    n = plane_normals(H, image_size)
    tilt = np.degrees(np.arccos(np.clip(np.abs(n[:, 2]), -1.0, 1.0)))
    angle = np.degrees(np.arccos(np.clip(np.abs(n @ n.T), -1.0, 1.0)))

    def view(i):
        return f"view {i} ({names[i]!r})"

    parts = []
    flat = [int(i) for i in np.flatnonzero(tilt < near_deg)]
    if flat:
        parts.append("nearly parallel to the image plane: " + ", ".join(
            f"{view(i)} at {tilt[i]:.2g} deg" for i in flat[:6]) + (" ..." if len(flat) > 6 else ""))
    pairs = [(int(i), int(j)) for i, j in zip(*np.triu_indices(len(H), 1)) if angle[i, j] < near_deg]
    if pairs:
        parts.append("nearly parallel to each other: " + ", ".join(
            f"{view(i)} and {view(j)} ({angle[i, j]:.2g} deg)" for i, j in pairs[:6]) + (" ..." if len(pairs) > 6 else ""))
    return "; " + "; ".join(parts) if parts else ""


def closed_form_intrinsics(
    H: np.ndarray,
    image_size,
    *,
    skew: bool = False,
    principal_point=None,
    aspect: float | None = None,
    names=None,
) -> ClosedForm:
    """Zhang's closed-form intrinsics from the homographies of all views.

    Parameters
    ----------
    H : (V, 3, 3) ndarray
        Board -> pixel homographies.
    image_size : (int, int)
        ``(width, height)``, pixels.
    skew : bool
        Estimate the skew; otherwise it is zero.
    principal_point : (2,) array_like or None, pixels
        Known principal point, or None to estimate it.
    aspect : float or None
        Known ``fx / fy`` (used when ``skew`` is False), or None.

    Returns
    -------
    ClosedForm

    Raises
    ------
    CalibrationError
        ``too_few_views``, ``degenerate_views`` (parallel views, or a null
        space of dimension > 1), ``not_positive_definite``.
    """
    names = names if names is not None else [f"view_{i:03d}" for i in range(len(H))]
    pp_known = principal_point is not None
    need = min_views(skew, pp_known, aspect)
    if len(H) < need:
        model = f"{'with' if skew else 'without'} skew" + (", principal point known" if pp_known else "")
        raise CalibrationError(
            "too_few_views",
            f"{len(H)} view(s) given; the closed form {model} needs at least {need} views "
            f"(Zhang 1998, Section 3.1: each view gives 2 equations on B)",
        )
    check_views_not_parallel(H, image_size, names)
    return _solve(H, image_size, skew, principal_point, aspect, names)


def conditioning(image_size, principal_point=None) -> np.ndarray:
    """The conditioning transform ``N`` of the image the closed forms solve in, (3, 3).

    Scales by ``2 / (w + h)`` about the known principal point (default the
    image centre ``((w - 1) / 2, (h - 1) / 2)``, :mod:`scenes.conventions`), so
    the entries of ``N H`` are of order one.
    """
    w, h = image_size
    s = 2.0 / (w + h)
    c = np.array([0.5 * (w - 1), 0.5 * (h - 1)]) if principal_point is None else np.asarray(principal_point, float)
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def _solve(H, image_size, skew, principal_point, aspect, names) -> ClosedForm:
    """The closed form itself, once :func:`closed_form_intrinsics` has checked the views (same parameters)."""
    pp_known = principal_point is not None
    N = conditioning(image_size, principal_point)
    Vm = constraint_matrix(N @ H)
    P = unknowns(skew, pp_known, aspect)
    # (full V_t only when there are fewer equations than unknowns: the null vector is its last row)
    _, sv, Vt = np.linalg.svd(Vm @ P, full_matrices=Vm.shape[0] < P.shape[1])
    m = P.shape[1]
    # b = P c is unique up to scale iff the m - 1 largest singular values of V P are non-zero.
    if len(sv) < m - 1 or sv[m - 2] < RANK_TOL * sv[0]:
        check_views_not_parallel(H, image_size, names, NEARLY_PARALLEL_DEG,
                                 "the views do not determine the intrinsics: ")
        raise CalibrationError(
            "degenerate_views",
            "the views do not determine the intrinsics (the constraints V b = 0 have more than one solution, "
            f"singular values {sv.tolist()}): a critical configuration such as all boards rotated about one "
            "common axis (Zhang 1998, Section 4); add views rotated about other axes"
            + suspect_views(H, image_size, names),
        )
    b = P @ Vt[-1]
    b = b / np.linalg.norm(b)
    if b[0] < 0:
        b = -b
    k = intrinsics_from_b(b)
    if k is None:
        check_views_not_parallel(H, image_size, names, NEARLY_PARALLEL_DEG,
                                 "the closed-form B = K^-T K^-1 is not positive definite: ")
        raise CalibrationError(
            "not_positive_definite",
            "the closed-form B = K^-T K^-1 is not positive definite, so no camera matrix fits the homographies: "
            "the views are too close to degenerate for the noise (nearly parallel boards) or the correspondences "
            "are wrong; add more strongly tilted views and check the point order"
            + suspect_views(H, image_size, names),
        )
    alpha, beta, gamma, u0, v0 = k
    if not skew:
        gamma = 0.0
    if pp_known:
        u0 = v0 = 0.0
    Kn = np.array([[alpha, gamma, u0], [0.0, beta, v0], [0.0, 0.0, 1.0]])
    K = np.linalg.solve(N, Kn)
    K = K / K[2, 2]
    return ClosedForm(K=K, b=b, singular_values=sv, N=N)


def constrained_closed_form(H: np.ndarray, image_size, principal_point=None, aspect: float | None = None):
    """The constrained closed form: no skew, a known principal point, ``fx`` and ``fy`` from the homographies.

    OpenCV's ``initIntrinsicParams2D``: with the principal point known
    (default the image centre) and no skew, ``B = diag(1/fx^2, 1/fy^2, 1)``
    in the centred image, and Zhang's two equations per view are linear in
    ``x = (1/fx^2, 1/fy^2)`` with ``B33 = 1``::

        [h11 h12, h21 h22] x = -h31 h32,    [h11^2 - h12^2, h21^2 - h22^2] x = -(h31^2 - h32^2)

    (``hij``: row ``i``, column ``j`` of the conditioned homography), solved by
    linear least squares over all views; a known aspect ``a = fx / fy`` ties
    ``x2 = a^2 x1``. Noise on nearly fronto-parallel views can make an entry
    of ``x`` negative (no real focal length fits); like OpenCV, its magnitude
    is taken: the result only starts the refinement.

    Returns
    -------
    K : (3, 3) ndarray, pixels, or None
        None when the equations do not determine ``x`` (rank-deficient or zero).
    negative : list of str
        The focal lengths whose ``1/f^2`` came out negative.
    """
    N = conditioning(image_size, principal_point)
    Hn = N @ H
    Hn = Hn / np.sqrt(np.einsum("vij,vij->v", Hn, Hn))[:, None, None]
    h1, h2 = Hn[:, :, 0], Hn[:, :, 1]
    A = np.concatenate([h1[:, :2] * h2[:, :2], h1[:, :2] ** 2 - h2[:, :2] ** 2], axis=0)  # (2V, 2)
    rhs = -np.concatenate([h1[:, 2] * h2[:, 2], h1[:, 2] ** 2 - h2[:, 2] ** 2])
    if aspect is not None:
        A = A @ np.array([[1.0], [float(aspect) ** 2]])
    x, _, rank, sv = np.linalg.lstsq(A, rhs, rcond=None)
    if rank < A.shape[1] or not np.all(np.isfinite(x)) or np.any(x == 0):
        return None, []
    x = np.array([x[0], float(aspect) ** 2 * x[0]]) if aspect is not None else x
    negative = [name for name, xi in zip(("fx", "fy"), x) if xi < 0]
    fn = 1.0 / np.sqrt(np.abs(x))
    K = np.linalg.solve(N, np.diag([fn[0], fn[1], 1.0]))
    return K / K[2, 2], negative


def initial_intrinsics(
    H: np.ndarray,
    image_size,
    *,
    skew: bool = False,
    principal_point=None,
    aspect: float | None = None,
    names=None,
) -> ClosedForm:
    """The closed form of the model, or, when it fails or is ill-conditioned, the constrained closed form.

    Zhang's full closed form fails on views that are nearly fronto-parallel
    (B is not positive definite, or the constraints have more than one
    solution) and can return a principal point outside the image when it is
    ill-conditioned. Zhang (1998, Section 3.1) allows fewer unknowns: with
    the principal point at the image centre (or the known one) and no skew,
    B has three entries (B11, B22, B33) and one view fixes fx and fy. That is
    the start OpenCV's ``initIntrinsicParams2D`` takes. The result is only a
    starting point: Levenberg-Marquardt then refines every parameter of the
    model. The refusals of :func:`check_views_not_parallel` (boards within
    :data:`PARALLEL_DEG` of the image or of each other) stand: there no
    answer is honest.

    Parameters and raises as :func:`closed_form_intrinsics`; when both forms
    fail, the error is the full form's, saying that the constrained one failed too.

    Returns
    -------
    ClosedForm
        ``fallback`` says why the constrained form was used (``""`` if it was not).
    """
    names = names if names is not None else [f"view_{i:03d}" for i in range(len(H))]
    try:
        cf = closed_form_intrinsics(H, image_size, skew=skew, principal_point=principal_point, aspect=aspect,
                                    names=names)
    except CalibrationError as exc:
        if exc.reason not in ("not_positive_definite", "degenerate_views") or _refused_up_front(H, image_size, names):
            raise
        failure, why = exc, _FALLBACK_WHY[exc.reason] + suspect_views(H, image_size, names)
    else:
        why = ill_conditioned(cf.K, image_size)
        if not why:
            return cf
        failure = None
    if not skew and principal_point is not None:  # the model's closed form is the constrained one already
        if failure is not None:
            raise failure
        return cf
    K, negative = constrained_closed_form(H, image_size, principal_point, aspect)
    if K is None:
        if failure is None:
            return cf  # ill-conditioned but an answer; the constrained form has none
        raise CalibrationError(failure.reason, f"{failure}; the constrained closed form (principal point at the "
                                               "image centre, no skew) does not determine fx and fy either") from None
    if negative:
        why += (f"; in the constrained closed form 1/{' and 1/'.join(negative)}^2 came out negative (no real focal "
                "length fits: its magnitude was taken, as OpenCV does)")
    w, h = image_size
    s = 2.0 / (w + h)
    return ClosedForm(K=K, b=np.full(6, np.nan), singular_values=np.array([]), N=np.diag([s, s, 1.0]), fallback=why,
                      failure=failure)


#: Why the full closed form was not used, by the reason it failed with.
_FALLBACK_WHY = {
    "not_positive_definite": "the full closed form's B = K^-T K^-1 is not positive definite",
    "degenerate_views": "the full closed form's constraints V b = 0 do not determine B (nearly parallel views)",
}


def _refused_up_front(H, image_size, names) -> bool:
    """Whether :func:`check_views_not_parallel` refuses the views (then no closed form is honest)."""
    try:
        check_views_not_parallel(H, image_size, names)
    except CalibrationError:
        return True
    return False


def ill_conditioned(K: np.ndarray, image_size) -> str:
    """Why a closed-form K is not a usable start (a principal point outside the image, a focal length <= 0), or ``""``."""
    w, h = image_size
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (np.all(np.isfinite(K)) and fx > 0 and fy > 0):
        return f"the closed form gave focal lengths ({fx:.4g}, {fy:.4g}) px that are not positive"
    if not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
        return (f"the closed form is ill-conditioned: its principal point ({cx:.4g}, {cy:.4g}) px lies outside "
                f"the {w} x {h} image")
    return ""
