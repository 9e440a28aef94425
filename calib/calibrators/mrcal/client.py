"""mrcal as a reference calibrator: Debian's mrcal, run by its own Python, outside our venv.

mrcal (http://mrcal.secretsauce.net) is not a Python dependency of
zhangbench: Debian's package ``mrcal`` (2.2) installs the tool
``mrcal-calibrate-cameras`` and a module ``mrcal`` for the *system* Python
(``/usr/bin/python3`` with Debian's numpy), which cannot be imported into our
virtual environment. Two ways to run it, with the same solution:

- ``backend="resident"`` (the default): each process keeps one server,
  ``/usr/bin/python3 -I calib/calibrators/mrcal/server.py serve``
  (:mod:`calib.calibrators.mrcal.resident` starts, restarts and stops it), and sends it
  the corners over a pipe; the server repeats the solves
  ``mrcal-calibrate-cameras`` makes, with the same settings, by calling
  ``mrcal.optimize`` directly, so a calibration costs its solve and not the
  CLI's second of start-up.
- ``backend="subprocess"``: per call,

  1. write our observations as mrcal's corners file (a vnlog
     ``# filename x y level``, one full ``object-width-n x object-height-n``
     grid per image, ``- - -`` for a corner not seen),
  2. run ``mrcal-calibrate-cameras`` on it with the lens model matching the
     requested model, in an environment cleaned of this virtual environment
     (no ``PYTHONPATH``, ``PYTHONHOME``, ``VIRTUAL_ENV``, venv ``bin`` on ``PATH``),
  3. read the ``.cameramodel`` back with ``calib/calibrators/mrcal/server.py extract``, run
     by the same system interpreter.

Either way the answer holds the intrinsics in full precision, per-view board
poses (``frames_rt_toref``) and the intrinsics covariance from mrcal's own
uncertainty propagation, and fills a :class:`calib.result.CalibrationResult`
(method ``"mrcal"``).

What is switched off, and why
-----------------------------
The other calibrators minimise plain reprojection error over a flat board;
for mrcal to solve the *same* problem:

- ``--skip-calobject-warp-solve``: mrcal otherwise also fits a parabolic board
  deformation (2 extra parameters).
- ``--skip-outlier-rejection``: mrcal otherwise drops points it judges outliers;
  OpenCV and ours use every point.
- ``--skip-regularization``: mrcal's solver adds small "aphysical" penalty terms
  (mrcal's own docs, formulation.html#Regularization: they "cause a bias in the
  solution") that pull distortion coefficients toward zero and the principal
  point toward the imager centre. With this flag the CLI first solves with the
  regularisation and then re-solves without it, so the answer is the plain
  least-squares (maximum-likelihood under i.i.d. Gaussian pixel noise) optimum,
  the same one ``cv2.calibrateCamera`` seeks. ``calibrate_mrcal(...,
  regularization=True)`` keeps mrcal's default; ``tests/test_calibrators_mrcal.py``
  measures the shift it causes.

Pixel convention
----------------
mrcal's pixel coordinates put integer values at pixel *centres*, like OpenCV
and :mod:`scenes.conventions`: its seed puts the imager centre at
``((W - 1) / 2, (H - 1) / 2)`` (``mrcal.calibration.seed_stereographic``) and
its ``LENSMODEL_OPENCV4/5`` projection is OpenCV's formula, so our pixel
coordinates are passed through unchanged and cx, cy come back in our
convention. (The convention only matters for the seed, the regularisation and
mrgingham's detections, none of which change the unregularised optimum.)

Models
------
=====================================  =====================
our model flags                         mrcal lens model
=====================================  =====================
radial 3 + tangential                   ``LENSMODEL_OPENCV5``
radial 2 + tangential (k3 fixed at 0)   ``LENSMODEL_OPENCV4``
radial 0, no tangential                 ``LENSMODEL_PINHOLE``
lens rational (all 8 terms)             ``LENSMODEL_OPENCV8``
lens thin_prism (all 12 terms)          ``LENSMODEL_OPENCV12``
=====================================  =====================

mrcal has no Kannala-Brandt model (the fisheye is refused). Its
``LENSMODEL_SPLINED_STEREOGRAPHIC_*`` models, which fit any lens, have no
coefficients of ours: :func:`splined_projection` solves one and returns where
it projects given rays (a study scores it by its projection field only).

Anything else is refused with :class:`MrcalUnsupportedModel`: mrcal has no
skew, cannot fix the aspect ratio or the principal point alone, and cannot fix
single distortion coefficients (e.g. radial 3 without tangential).

Uncertainty
-----------
``stddev`` comes from mrcal's uncertainty propagation
(``mrcal.model_analysis._propagate_calibration_uncertainty``):
``Var(intrinsics) = sigma^2 (J^T J)^-1`` at the optimum, with mrcal's
``sigma = std(residuals)`` over all corner coordinates (no degrees-of-freedom
correction, unlike OpenCV's ``sum r^2 / (2N - n_params)``; the two differ by
``sqrt(2N / (2N - n_params))``, a few percent for typical datasets).
"""

from __future__ import annotations

import functools
import json
import math
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
import tempfile

import numpy as np

from calib.calibrators.mrcal import resident as mrcal_resident
from calib.errors import MrcalUnavailable, MrcalUnsupportedModel, MrcalInputError, MrcalFailed  # noqa: F401 (defined with every error class)
from calib.model import Model, ModelError, Supports, UnsupportedModel
from calib.observations import Observations
from calib.result import CalibrationResult
from scenes import lenses
from scenes.board_shape import mrcal_warp_basis
from scenes.camera import Camera, project
from scenes.errors import InputError
from scenes.rotation import matrix_to_rvec, rvec_to_matrix


#: The CLI we drive; found on a PATH cleaned of the virtual environment.
MRCAL_TOOL = "mrcal-calibrate-cameras"


def _intrinsic_names(lens: str) -> tuple[str, ...]:
    """mrcal's intrinsics of an OpenCV model: ours without skew, in the lens table's order."""
    return tuple(n for n in lenses.get(lens).param_names if n != "skew")

#: Relative tolerance for "object points lie on a regular grid".
_GRID_TOL = 1e-6

#: Seconds before we give up on one mrcal run.
DEFAULT_TIMEOUT_S = 600.0

#: The program run by mrcal's interpreter (``extract`` for the subprocess path, ``serve`` for the resident one).
SERVER_SCRIPT = Path(__file__).with_name("server.py")

#: How ``calibrate_mrcal`` runs mrcal by default: one resident server per process. The
#: environment variable ``ZHANGBENCH_MRCAL_BACKEND=subprocess`` selects the CLI instead
#: (``benchmarks/perf/study.py`` times both).
DEFAULT_BACKEND = "resident"


# --------------------------------------------------------------------------
# Finding mrcal, outside the virtual environment
# --------------------------------------------------------------------------


def clean_env() -> dict[str, str]:
    """The environment for mrcal's system-Python subprocesses.

    Drops everything that would make the system interpreter import from this
    virtual environment (``PYTHONPATH``, ``PYTHONHOME``, ``VIRTUAL_ENV``,
    ``PYTHONSTARTUP``, ``PYTHONUSERBASE``, ``PYTHONNOUSERSITE``...) and the
    venv's ``bin`` from ``PATH``.
    """
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON") and k not in ("VIRTUAL_ENV", "__PYVENV_LAUNCHER__")}
    venv_dirs = set()
    if sys.prefix != sys.base_prefix:
        venv_dirs.add(str(Path(sys.prefix).resolve()))
    if os.environ.get("VIRTUAL_ENV"):
        venv_dirs.add(str(Path(os.environ["VIRTUAL_ENV"]).resolve()))
    path = []
    for p in os.environ.get("PATH", "").split(os.pathsep):
        if not p:
            continue
        try:
            rp = str(Path(p).resolve())
        except OSError:
            rp = p
        if not any(rp == d or rp.startswith(d + os.sep) for d in venv_dirs):
            path.append(p)
    for std in ("/usr/bin", "/bin"):
        if std not in path:
            path.append(std)
    env["PATH"] = os.pathsep.join(path)
    return env


def _interpreter_of(script: str) -> str:
    """The interpreter in a script's ``#!`` line (``/usr/bin/python3`` for Debian's mrcal)."""
    try:
        with open(script, "rb") as f:
            first = f.readline().decode("utf-8", "replace").strip()
    except OSError:
        return "/usr/bin/python3"
    if first.startswith("#!"):
        parts = first[2:].split()
        if parts and os.path.basename(parts[0]) == "env" and len(parts) > 1:
            found = shutil.which(parts[1], path=clean_env()["PATH"])
            return found or "/usr/bin/python3"
        if parts:
            return parts[0]
    return "/usr/bin/python3"


@functools.lru_cache(maxsize=1)
def _probe() -> tuple[bool, str, str | None, str | None]:
    env = clean_env()
    tool = shutil.which(MRCAL_TOOL, path=env["PATH"])
    if tool is None:
        return (False, f"{MRCAL_TOOL} not found on PATH (install Debian's package 'mrcal': apt-get install mrcal)", None, None)
    python = _interpreter_of(tool)
    # Start this process's resident server and ask it for mrcal's version: that it answers
    # is the proof that the interpreter imports mrcal, and the server is then ready.
    try:
        answer = mrcal_resident.get_server(python, env).request({"op": "ping"}, timeout_s=120)
    except (mrcal_resident.ServerDied, mrcal_resident.ServerTimeout) as exc:
        return (False, f"{MRCAL_TOOL} found at {tool}, but its interpreter {python} cannot run mrcal: {exc}", None, None)
    return (True, f"mrcal {answer.get('mrcal_version')} ({tool}, {python})", tool, python)


def is_available() -> tuple[bool, str]:
    """Whether mrcal can be run here.

    Returns
    -------
    available : bool
    reason : str
        What was found (version, paths), or why it is unavailable.
    """
    ok, reason, _, _ = _probe()
    return ok, reason


# --------------------------------------------------------------------------
# Model and observations -> mrcal's terms
# --------------------------------------------------------------------------


#: What mrcal can estimate (:class:`calib.model.Supports`).
SUPPORTS = Supports(
    board_warp=None,  # mrcal's own calobject_warp
    skew="mrcal's lens models have no skew term",
    fix_aspect="mrcal always fits fx and fy independently",
    fix_principal_point="mrcal-calibrate-cameras cannot hold cx, cy fixed while fitting the focal lengths",
    distortion=frozenset({(3, True), (2, True), (0, False)}),
    distortion_why=("its OpenCV-style lens models are pinhole, OPENCV4 (k1 k2 p1 p2) and OPENCV5 (k1 k2 p1 p2 k3), "
                    "and it cannot fix single coefficients; use radial=3 or 2 with tangential=true, or radial=0 "
                    "without tangential"),
    lenses=frozenset({"brown_conrady", "rational", "thin_prism"}),
    lens_why="mrcal has no Kannala-Brandt model (its splined models fit a fisheye, but have no coefficients of ours)",
    lens_rules=tuple((lens, flag, f"mrcal's LENSMODEL_OPENCV{n} fits all {n} coefficients (it cannot fix single ones)")
                     for lens, n in (("rational", 8), ("thin_prism", 12)) for flag in ("radial", "tangential")),
)

#: (radial, tangential) -> mrcal lens model, for the brown_conrady models of :data:`SUPPORTS`.
_LENSMODELS = {(3, True): "LENSMODEL_OPENCV5", (2, True): "LENSMODEL_OPENCV4", (0, False): "LENSMODEL_PINHOLE"}

#: The other lenses of :data:`SUPPORTS` -> mrcal lens model.
_LENS_LENSMODELS = {"rational": "LENSMODEL_OPENCV8", "thin_prism": "LENSMODEL_OPENCV12"}


def lensmodel_for(model) -> str:
    """The mrcal lens model that is exactly our model, or :class:`MrcalUnsupportedModel`.

    Parameters
    ----------
    model : Model or dict
        Model flags (:class:`calib.model.Model`; missing keys of a dict take the defaults).
    """
    try:
        m = Model.from_dict(model)
    except ModelError as exc:
        raise MrcalUnsupportedModel(str(exc)) from None
    SUPPORTS.check(m, "mrcal", MrcalUnsupportedModel)
    if m.lens in _LENS_LENSMODELS:
        return _LENS_LENSMODELS[m.lens]
    return _LENSMODELS[(m.radial, m.tangential)]


def _dist_from_intrinsics(lensmodel: str, intrinsics: np.ndarray) -> tuple[float, ...]:
    d = list(np.asarray(intrinsics[4:], float))
    if lensmodel in _LENS_LENSMODELS.values():
        return tuple(float(v) for v in d)
    if lensmodel == "LENSMODEL_PINHOLE":
        d = []
    d = d + [0.0] * (5 - len(d))
    return tuple(float(v) for v in d[:5])


def _lens_of(lensmodel: str) -> str:
    return {v: k for k, v in _LENS_LENSMODELS.items()}.get(lensmodel, "brown_conrady")


def grid_layout(obs: Observations):
    """Map observations onto mrcal's regular board grid.

    mrcal's board is ``width_n x height_n`` points ``(i s, j s, 0)``, ``i``
    fastest. Our object points must lie on such a grid (any origin offset,
    axis-aligned, ``z = 0``).

    Returns
    -------
    width_n, height_n : int
    spacing_m : float
    origin_m : (3,) ndarray
        Our board-frame coordinates of mrcal's point ``(0, 0)``.
    cells : list of (N_v,) int ndarray
        For each view, the grid index ``j * width_n + i`` of each observation.

    Raises
    ------
    MrcalInputError
        Naming the view and point that are off the grid (or duplicated).
    """
    all_pts = np.concatenate([np.asarray(v.object_points, float).reshape(-1, 3) for v in obs.views])
    scale = max(float(np.max(np.abs(all_pts[:, :2]))), 1e-12)
    for v in obs.views:
        P = np.asarray(v.object_points, float)
        bad = np.flatnonzero(np.abs(P[:, 2]) > _GRID_TOL * scale)
        if len(bad):
            raise MrcalInputError(
                f"view {v.name!r}: object point {int(bad[0])} has z = {P[bad[0], 2]!r}; mrcal's corners format needs a "
                "planar board (z = 0)"
            )
    spacings = []
    for axis in (0, 1):
        d = np.diff(np.sort(all_pts[:, axis]))
        d = d[d > 1e-4 * scale]
        if len(d):
            spacings.append(float(d.min()))
    if not spacings:
        raise MrcalInputError("observations: all object points coincide; mrcal needs a grid of points")
    s = min(spacings)
    origin = np.array([all_pts[:, 0].min(), all_pts[:, 1].min(), 0.0])
    # Refine the spacing by least squares over every point (the minimum difference carries rounding).
    ij_all = np.rint((all_pts[:, :2] - origin[:2]) / s)
    if np.any(ij_all):
        s = float(np.sum(ij_all * (all_pts[:, :2] - origin[:2])) / np.sum(ij_all * ij_all))
    cells = []
    ij_max = np.array([0, 0])
    ijs = []
    for v in obs.views:
        P = np.asarray(v.object_points, float)
        f = (P[:, :2] - origin[:2]) / s
        ij = np.rint(f).astype(int)
        off = np.flatnonzero(np.max(np.abs(f - ij), axis=1) > 1e-6)
        if len(off):
            k = int(off[0])
            raise MrcalInputError(
                f"view {v.name!r}: object point {k} {P[k].tolist()} is not on a regular grid of spacing {s!r} m; mrcal's "
                "corners format (object-width-n x object-height-n, object-spacing) can only describe chessboard grids"
            )
        ijs.append(ij)
        ij_max = np.maximum(ij_max, ij.max(axis=0))
    width_n, height_n = int(ij_max[0]) + 1, int(ij_max[1]) + 1
    for v, ij in zip(obs.views, ijs):
        idx = ij[:, 1] * width_n + ij[:, 0]
        uniq, counts = np.unique(idx, return_counts=True)
        if np.any(counts > 1):
            dup = int(uniq[counts > 1][0])
            raise MrcalInputError(
                f"view {v.name!r}: grid point ({dup % width_n}, {dup // width_n}) is observed more than once"
            )
        cells.append(idx)
    return width_n, height_n, s, origin, cells


def write_corners_vnl(path: Path, obs: Observations, image_paths: list[str], width_n: int, height_n: int, cells) -> None:
    """Write mrcal's corners cache: a full grid per image, ``- - -`` for unseen corners (level 0 = weight 1)."""
    lines = ["# filename x y level"]
    n = width_n * height_n
    for v, img, idx in zip(obs.views, image_paths, cells):
        uv = np.full((n, 2), np.nan)
        uv[idx] = np.asarray(v.image_points, float)
        for u, w in uv:
            if math.isnan(u):
                lines.append(f"{img} - - -")
            else:
                lines.append(f"{img} {float(u)!r} {float(w)!r} 0")
    path.write_text("\n".join(lines) + "\n", encoding="ascii")


def _check_observations(obs: Observations) -> None:
    if len(obs.views) < 1:
        raise MrcalInputError("observations: no views")
    for v in obs.views:
        uv = np.asarray(v.image_points, float)
        if len(uv) < 4:
            raise MrcalInputError(
                f"view {v.name!r}: {len(uv)} points; mrcal silently ignores views with fewer than 4 corners, so they "
                "are refused here"
            )
        neg = np.flatnonzero(np.any(uv < 0, axis=1))
        if len(neg):
            raise MrcalInputError(
                f"view {v.name!r}: image point {int(neg[0])} {uv[neg[0]].tolist()} has a negative coordinate; mrcal's "
                "corners format reads negative coordinates as 'not detected'"
            )


def _focal_seed(obs: Observations) -> float:
    """A rough focal length (pixels) for mrcal's seed, from OpenCV's closed-form homography estimate."""
    w, h = obs.image_size
    try:
        import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

        K = cv2.initCameraMatrix2D(
            [np.asarray(v.object_points, np.float32).reshape(-1, 1, 3) for v in obs.views],
            [np.asarray(v.image_points, np.float32).reshape(-1, 1, 2) for v in obs.views],
            (int(w), int(h)),
        )
        f = float(np.sqrt(K[0, 0] * K[1, 1]))
        if math.isfinite(f) and f > 0:
            return f
    except Exception:  # any failure: fall back to a ~55 degree field of view
        pass
    return float(max(w, h))


# --------------------------------------------------------------------------
# Running mrcal
# --------------------------------------------------------------------------

_ITER_ROW = re.compile(r"^\s*(\d+)\s+([01])\s+([-+0-9.eE]+)\s")


def _parse_final_iterations(text: str) -> list[float]:
    """``norm2x_before`` (sum of squared residuals, px^2) of each dogleg iteration of the verbose final solve.

    Only the final solve runs with ``--verbose-solver`` output, so the rows
    after the last ``# iteration ...`` header are its iterations (the table goes
    to stdout, the ``##`` progress lines to stderr).
    """
    lines = text.splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith("# iteration")]
    if not starts:
        return []
    out = []
    for line in lines[starts[-1] + 1:]:
        m = _ITER_ROW.match(line)
        if not m:
            break
        out.append(float(m.group(3)))
    return out


def calibrate_mrcal(
    observations: Observations,
    model: dict | None = None,
    *,
    regularization: bool = False,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    keep_dir: str | os.PathLike | None = None,
    backend: str | None = None,
) -> CalibrationResult:
    """Calibrate with mrcal: a resident mrcal server, or ``mrcal-calibrate-cameras`` as a subprocess.

    Parameters
    ----------
    observations : Observations
        Corners of a planar chessboard grid (object points on a regular grid,
        ``z = 0``), pixels in OpenCV's convention (:mod:`scenes.conventions`).
    model : dict
        Model flags; see :func:`lensmodel_for` for what mrcal can express.
    regularization : bool
        Keep mrcal's regularisation terms (biased; off by default so the result
        is the plain least-squares optimum, comparable with OpenCV's).
    timeout_s : float
        Give up on mrcal after this many seconds.
    keep_dir : path, optional
        Run the CLI in this folder and keep mrcal's files (corners.vnl,
        camera-0.cameramodel, log.txt); implies ``backend="subprocess"``.
    backend : {"resident", "subprocess"}, optional
        Default: ``$ZHANGBENCH_MRCAL_BACKEND``, else :data:`DEFAULT_BACKEND`.
        ``"resident"``: this process's
        resident server (:mod:`calib.calibrators.mrcal.resident`), which repeats the CLI's
        solves without its start-up cost; ``"subprocess"``: one run of
        ``mrcal-calibrate-cameras`` per call. Both give the same solution
        (``tests/test_calibrators_mrcal.py``).

    Returns
    -------
    CalibrationResult
        ``method="mrcal"``; poses are board-to-camera (mrcal's camera 0 is its
        reference frame, so ``rt_cam_board = frames_rt_toref``), re-expressed in
        our board frame; RMS recomputed with :func:`scenes.camera.project`.

    Raises
    ------
    MrcalUnavailable
        mrcal is not installed; the message says what is missing.
    MrcalUnsupportedModel, MrcalInputError
        The model or the observations cannot be given to mrcal.
    MrcalFailed
        mrcal ran and failed; the message quotes its output.
    """
    if backend is None:
        backend = "subprocess" if keep_dir is not None else os.environ.get("ZHANGBENCH_MRCAL_BACKEND") or DEFAULT_BACKEND
    if backend not in ("resident", "subprocess"):
        raise InputError(f"mrcal backend (or ZHANGBENCH_MRCAL_BACKEND) must be 'resident' or 'subprocess', got {backend!r}")
    if keep_dir is not None and backend != "subprocess":
        raise InputError("keep_dir keeps the files of mrcal-calibrate-cameras: it needs backend='subprocess'")
    lensmodel = lensmodel_for(model or {})
    model = Model.from_dict(model or {})
    ok, reason, tool, python = _probe()
    if not ok:
        raise MrcalUnavailable(f"mrcal is unavailable: {reason}")
    _check_observations(observations)
    layout = grid_layout(observations)
    origin_m = layout[3]
    image_paths = [f"frame{i:06d}.png" for i in range(len(observations.views))]
    if backend == "resident":
        data = _solve_resident(observations, lensmodel, layout, image_paths, python, regularization, timeout_s,
                               model.board_warp)
        cost_history = _parse_final_iterations(data.pop("log", ""))
        data["runner"] = "mrcal (resident server, the solves of " + MRCAL_TOOL + ")"
    else:
        data, cost_history, image_paths = _solve_subprocess(
            observations, lensmodel, layout, tool, python, regularization, timeout_s, keep_dir, model.board_warp,
        )
    return _to_result(observations, model, lensmodel, data, origin_m, image_paths, cost_history, regularization)


#: A splined model for a wide lens or a fisheye (mrcal's tour uses order 3, 30 x 20 knots on its
#: wide lens; fewer knots here for the few views of a study); its field of view is set per call.
SPLINED_TEMPLATE = "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx={nx}_Ny={ny}_fov_x_deg={fov:.0f}"


def splined_projection(observations: Observations, rays_cam: np.ndarray, *, fov_x_deg: float, knots=(16, 12),
                       true_rvecs=None, timeout_s: float = DEFAULT_TIMEOUT_S) -> dict:
    """Fit mrcal's ``LENSMODEL_SPLINED_STEREOGRAPHIC`` to the observations and project the given rays.

    The splined model fits any lens but has no coefficients of ours, so it is
    scored by where it sends rays (the projection field). Regularisation stays
    on (mrcal's default for splined models: without it the knots outside the
    observed region are undetermined).

    Parameters
    ----------
    rays_cam : (N, 3) ndarray
        Rays in mrcal's camera frame (camera 0, OpenCV's axes: ours).
    fov_x_deg : float
        The model's horizontal field of view (its knots span it), degrees.
    true_rvecs : (V, 3) array_like, optional
        The views' true rotations (board to camera): then each ray is first moved as
        :func:`benchmarks.score.mean_pcam_field` moves it (fixed in the board frames:
        carried by the true poses, back by mrcal's), so the result is the mean-pcam error.

    Returns
    -------
    dict
        ``lensmodel``; ``uv_px`` (N, 2) where it projects the rays (NaN where mrcal
        gives none); ``rms_px`` (its reprojection RMS, OpenCV's definition);
        ``sigma_px`` and ``intrinsics_cov`` (mrcal's own uncertainty of its intrinsics) as
        the solve gives them; ``frames_rt_toref``.
    """
    ok, reason, _tool, python = _probe()
    if not ok:
        raise MrcalUnavailable(f"mrcal is unavailable: {reason}")
    _check_observations(observations)
    layout = grid_layout(observations)
    lensmodel = SPLINED_TEMPLATE.format(nx=int(knots[0]), ny=int(knots[1]), fov=float(fov_x_deg))
    image_paths = [f"frame{i:06d}.png" for i in range(len(observations.views))]
    data = _solve_resident(observations, lensmodel, layout, image_paths, python, True, timeout_s,
                           extra={"project_points": np.asarray(rays_cam, float).reshape(-1, 3).tolist(),
                                  "true_rvecs": None if true_rvecs is None
                                  else np.asarray(true_rvecs, float).reshape(-1, 3).tolist()})
    uv = np.array([[np.nan, np.nan] if p is None else p for p in data["projected_px"]], float)
    return {"lensmodel": lensmodel, "uv_px": uv, "rms_px": float(data["rms_px"]), "sigma_px": data["sigma_px"],
            "intrinsics_cov": data.get("intrinsics_cov"), "frames_rt_toref": data["frames_rt_toref"]}


def point_weights(covariances_px2: np.ndarray) -> np.ndarray:
    """mrcal's per-point weight ``1 / sigma`` (its residuals are ``weight * (q - q_obs)``) of (N, 2, 2)
    covariances: mrcal takes one number per point, so ``sigma = sqrt(trace(C) / 2)`` (the mean variance)."""
    c = np.asarray(covariances_px2, float)
    return 1.0 / np.sqrt(0.5 * (c[:, 0, 0] + c[:, 1, 1]))


def _view_message(view, cells) -> dict:
    msg = {"cells": np.asarray(cells, int).tolist(), "uv_px": np.asarray(view.image_points, float).tolist()}
    if getattr(view, "covariances", None) is not None:
        msg["weights"] = point_weights(view.covariances).tolist()
    return msg


def _solve_resident(observations, lensmodel, layout, image_paths, python, regularization, timeout_s,
                    board_warp=False, extra: dict | None = None) -> dict:
    """The problem sent to this process's resident server (:mod:`calib.calibrators.mrcal.server`); its answer."""
    width_n, height_n, spacing_m, _, cells = layout
    w, h = observations.image_size
    message = {
        "op": "solve",
        "lensmodel": lensmodel,
        "focal_px": _focal_seed(observations),
        "imagersize": [int(w), int(h)],
        "spacing_m": float(spacing_m),
        "width_n": int(width_n),
        "height_n": int(height_n),
        "regularization": bool(regularization),
        "board_warp": bool(board_warp),
        "imagepaths": image_paths,
        "views": [_view_message(v, c) for v, c in zip(observations.views, cells)],
        **(extra or {}),
    }
    server = mrcal_resident.get_server(python, clean_env())
    try:
        answer = server.request(message, timeout_s)
    except mrcal_resident.ServerTimeout:
        raise MrcalFailed(f"the resident mrcal server did not finish within {timeout_s:g} s (it was restarted)") from None
    except mrcal_resident.ServerDied as exc:
        raise MrcalFailed(f"the resident mrcal server ({python} {SERVER_SCRIPT}) failed: {exc}") from None
    if not answer.get("ok"):
        raise MrcalFailed(f"mrcal failed on these observations: {answer.get('error', '(no reason given)')}")
    return answer["data"]


def _solve_subprocess(observations, lensmodel, layout, tool, python, regularization, timeout_s, keep_dir,
                      board_warp=False):
    """``mrcal-calibrate-cameras`` on a corners file, then its model read back: (data, cost_history, image_paths)."""
    width_n, height_n, spacing_m, _, cells = layout
    w, h = observations.image_size
    env = clean_env()
    tmp = None
    if keep_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="zhangbench-mrcal-")
        work = Path(tmp.name)
    else:
        work = Path(keep_dir)
        work.mkdir(parents=True, exist_ok=True)
    try:
        work = work.resolve()
        image_paths = [str(work / f"frame{i:06d}.png") for i in range(len(observations.views))]
        corners = work / "corners.vnl"
        write_corners_vnl(corners, observations, image_paths, width_n, height_n, cells)
        outdir = work / "out"
        outdir.mkdir(exist_ok=True)
        cmd = [
            tool,
            "--corners-cache", str(corners),
            "--lensmodel", lensmodel,
            "--focal", repr(_focal_seed(observations)),
            "--imagersize", str(int(w)), str(int(h)),
            "--object-spacing", repr(spacing_m),
            "--object-width-n", str(width_n),
            "--object-height-n", str(height_n),
            "--skip-outlier-rejection",
            *([] if board_warp else ["--skip-calobject-warp-solve"]),
            "--verbose-solver",
            "--outdir", str(outdir),
        ]
        if not regularization:
            cmd.append("--skip-regularization")
        cmd.append(str(work / "frame*.png"))
        try:
            proc = subprocess.run(cmd, env=env, cwd=work, capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise MrcalFailed(f"{MRCAL_TOOL} did not finish within {timeout_s:g} s") from None
        log = proc.stdout + "\n" + proc.stderr
        (work / "log.txt").write_text(" ".join(cmd) + "\n" + log, encoding="utf-8")
        model_file = outdir / "camera-0.cameramodel"
        if proc.returncode != 0 or not model_file.is_file():
            tail = " | ".join(line.strip() for line in log.strip().splitlines()[-6:] if line.strip())
            raise MrcalFailed(f"{MRCAL_TOOL} failed (exit {proc.returncode}; files kept with keep_dir=...): {tail}")
        cost_history = _parse_final_iterations(log)

        ext = subprocess.run(
            [python, "-I", str(SERVER_SCRIPT), "extract", str(model_file)],
            env=env, cwd=work, capture_output=True, text=True, timeout=timeout_s,
        )
        if ext.returncode != 0:
            tail = " | ".join(line.strip() for line in ext.stderr.strip().splitlines()[-4:] if line.strip())
            raise MrcalFailed(f"reading mrcal's camera model with {python} failed: {tail}")
        data = json.loads(ext.stdout.strip().splitlines()[-1])
        data["runner"] = MRCAL_TOOL
        if getattr(observations, "has_covariances", False):  # its corners file has levels, not weights
            data["runner"] += " (unweighted: the CLI's corners file cannot carry per-point weights)"
    finally:
        if tmp is not None:
            tmp.cleanup()
    return data, cost_history, image_paths


def _poses_and_rms(obs, image_paths, frame_of, frames, origin_m, camera, warp):
    """mrcal's board poses in our board frame, and the residuals of the solve by our projection.

    ``frames`` (F, 6) are mrcal's ``frames_rt_toref`` and ``frame_of`` maps each
    view's image path to its row; ``origin_m`` (3,) is mrcal's board origin in
    our board frame (m: ``X_ours = X_mrcal + origin_m``); ``warp`` is
    :func:`_board_warp`'s answer or None.

    Returns
    -------
    rvecs, tvecs : list of (3,) arrays
        Board-to-camera rotation vectors (rad) and translations (m), per view.
    per_view : list of float
        Each view's RMS reprojection error (px).
    rms : float
        The RMS over all points (px).
    """
    rvecs, tvecs, per_view = [], [], []
    sq_sum, n_pts = 0.0, 0
    for v, p in zip(obs.views, image_paths):
        rt = frames[frame_of[p]]
        R = rvec_to_matrix(rt[:3])
        # mrcal board frame = ours shifted by origin_m: X_ours = X_mrcal + origin_m.
        t = rt[3:] - R @ origin_m
        rvec = matrix_to_rvec(R)
        P = np.asarray(v.object_points, float)
        if warp is not None:  # the residuals of a warp fit are those of mrcal's bowed board
            P = P + np.column_stack([np.zeros((len(P), 2)), warp["heights"][v.name]])
        uv = project(P, rvec, t, camera)
        e2 = np.sum((uv - np.asarray(v.image_points, float)) ** 2, axis=1)
        sq_sum += float(e2.sum())
        n_pts += len(e2)
        rvecs.append(rvec)
        tvecs.append(t)
        per_view.append(math.sqrt(float(e2.mean())))
    rms = math.sqrt(sq_sum / n_pts)
    return rvecs, tvecs, per_view, rms


def _stddev(data, lensmodel):
    """The intrinsics' standard deviations from mrcal's covariance (or none), and a note saying which."""
    stddev = {}
    cov = data.get("intrinsics_cov")
    if cov is not None:
        sd = np.sqrt(np.clip(np.diag(np.asarray(cov, float)), 0.0, None))
        stddev = {name: float(s) for name, s in zip(_intrinsic_names(_lens_of(lensmodel)), sd)}
        note = f"stddev from mrcal's uncertainty propagation (sigma = std(residuals) = {data['sigma_px']:.4g} px)"
    else:
        note = f"no stddev: {data.get('cov_error') or 'mrcal gave no covariance'}"
    return stddev, note


def _to_result(obs, model, lensmodel, data, origin_m, image_paths, cost_history, regularization) -> CalibrationResult:
    if data["lensmodel"] != lensmodel:
        raise MrcalFailed(f"mrcal returned lens model {data['lensmodel']} but {lensmodel} was requested")
    if data["extrinsics_rt_fromref"]:
        raise MrcalFailed("mrcal returned extrinsics for more than one camera; expected a single camera")
    intr = np.asarray(data["intrinsics"], float)
    w, h = obs.image_size
    camera = Camera((w, h), intr[0], intr[1], intr[2], intr[3], 0.0, _dist_from_intrinsics(lensmodel, intr),
                    _lens_of(lensmodel))

    # mrcal's observation order is its sorted image list; map it back by path.
    frame_of = {p: i for i, p in enumerate(data["imagepaths"])}
    missing = [obs.views[i].name for i, p in enumerate(image_paths) if p not in frame_of]
    if missing:
        raise MrcalFailed(f"mrcal dropped view(s) {missing} from the solve")
    frames = np.asarray(data["frames_rt_toref"], float).reshape(-1, 6)
    warp = _board_warp(obs, data) if model.board_warp else None
    rvecs, tvecs, per_view, rms = _poses_and_rms(obs, image_paths, frame_of, frames, origin_m, camera, warp)

    stddev, note = _stddev(data, lensmodel)
    notes = [note]

    step = data.get("gn_step_packed")
    # A Gauss-Newton step this small in mrcal's unitless state (O(1) per variable) is converged
    # to far below any pixel-noise effect.
    converged = step is not None and step < 1e-6
    notes.insert(
        0,
        f"{data.get('runner', MRCAL_TOOL)} {lensmodel}, regularization {'on' if regularization else 'off'}, no outlier rejection, "
        f"{'board warp (calobject_warp) solved' if warp is not None else 'flat board'}; "
        f"final solve {max(len(cost_history) - 1, 0)} dogleg iteration(s), Gauss-Newton step left "
        f"{'n/a' if step is None else f'{step:.2e}'} (unitless)",
    )
    return CalibrationResult(
        method="mrcal",
        model=model,
        camera=camera,
        rms=rms,
        view_names=[v.name for v in obs.views],
        rvecs=rvecs,
        tvecs=tvecs,
        per_view_rms=np.array(per_view),
        stddev=stddev,
        iterations=max(len(cost_history) - 1, 0),
        converged=bool(converged),
        message="; ".join(notes),
        cost_history=cost_history,
        stages={"mrcal": {"lensmodel": lensmodel, "version": data.get("mrcal_version"), "norm2x": data["norm2x"],
                          "sigma_px": data["sigma_px"], "regularization": bool(data["do_apply_regularization"]),
                          "runner": data.get("runner", MRCAL_TOOL), "solve_s": data.get("solve_s")}},
        board_warp=None if warp is None else warp["result"],
    )


def _board_warp(obs: Observations, data: dict) -> dict:
    """mrcal's ``calobject_warp`` as our ``board_warp`` fields, and each view's point heights it implies."""
    w = data.get("calobject_warp")
    if w is None:
        raise MrcalFailed("mrcal was asked to fit the board's warp but returned no calobject_warp")
    w = np.asarray(w, float).reshape(2)
    grid = np.concatenate([np.asarray(v.object_points, float) for v in obs.views])
    # mrcal's z = x_m (1 - u^2) + y_m (1 - v^2) over the point grid (scenes.board_shape)
    heights = {v.name: mrcal_warp_basis(v.object_points, grid) @ w for v in obs.views}
    result = {"board_warp_m": w}
    cov = data.get("calobject_warp_cov")
    if cov is not None:
        cov = np.asarray(cov, float).reshape(2, 2)
        result.update(board_warp_stddev_m=np.sqrt(np.clip(np.diag(cov), 0.0, None)), board_warp_covariance_m2=cov)
    return {"result": result, "heights": heights}
