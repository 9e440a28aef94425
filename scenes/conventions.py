"""The conventions of zhangbench, stated once.

Every module that touches pixels, frames, poses or distortion points here.

Pixels
    OpenCV's. ``(u, v) = (0, 0)`` is the *centre* of the top-left pixel, ``u``
    grows to the right, ``v`` grows down. Mitsuba's film puts pixel ``(i, j)``
    over ``[i, i+1] x [j, j+1]`` (centre at ``i + 0.5``); only ``renderer/``
    converts, with :data:`MITSUBA_FILM_OFFSET_PX`.

Camera frame
    OpenCV's: x right, y down, z forward (optical axis). Mitsuba's camera frame
    is x left, y up, z forward, so ``to_world = C2W_opencv @ diag(-1, -1, 1)``.

Intrinsics
    ``K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``; Zhang's ``gamma`` is
    ``skew``. All in pixels. As one vector: :data:`PARAM_NAMES`,
    ``fx fy cx cy skew k1 k2 p1 p2 k3``.

Distortion
    Brown-Conrady in OpenCV's order ``(k1, k2, p1, p2, k3)``, applied to
    normalised coordinates ``(x, y) = (X_c / Z_c, Y_c / Z_c)`` *before* K::

        r2 = x^2 + y^2
        radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
        x_d = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
        y_d = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
        u = fx x_d + skew y_d + cx
        v = fy y_d + cy

    ``cv2.projectPoints`` ignores ``K[0, 1]``: with skew, project with
    :func:`scenes.camera.project_points`.

    That is the default lens model, ``brown_conrady``. Every lens model
    (``rational``, ``thin_prism``, ``fisheye``), its coefficients' names,
    units and order, and the layout of a camera's parameter vector
    (``fx fy cx cy skew`` then the coefficients) are in one table,
    :data:`scenes.lenses.LENSES`; a camera object names its model in
    ``"model"`` (``brown_conrady`` when absent).

Poses
    World (board) to camera: ``X_c = R_cam_board @ X_board + t_cam_board_m``.
    Files store Rodrigues vectors (``rvec``) and ``tvec``. Lengths are metres
    unless a name says otherwise.

RMS reprojection error
    OpenCV's definition: ``sqrt(sum |e|^2 / N_points)`` over all points.

Randomness
    One seeded ``numpy.random.Generator`` per dataset or trial, derived from
    the spec's seed (:func:`scenes.spec.rng_for`); the same spec gives the
    same files, bit for bit.
"""

from scenes.lenses import DEFAULT as DEFAULT_LENS, LENSES  # noqa: E402 (after the docstring's conventions)

#: Add this to an OpenCV pixel coordinate to get Mitsuba's film coordinate.
MITSUBA_FILM_OFFSET_PX = 0.5

#: Names of the default lens's (brown_conrady's) distortion coefficients, in the order they are
#: stored: ``k1 k2 p1 p2 k3`` (from the lens table, :data:`scenes.lenses.LENSES`).
DIST_NAMES = LENSES[DEFAULT_LENS].coeff_names

#: The default camera's parameters as one vector, in this order: ``fx fy cx cy skew k1 k2 p1 p2 k3``
#: (the lens table's layout, :attr:`scenes.lenses.LensModel.param_names`; other lenses: theirs).
PARAM_NAMES = LENSES[DEFAULT_LENS].param_names
