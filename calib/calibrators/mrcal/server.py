"""mrcal's side of :mod:`calib.calibrators.mrcal.client`: run by the *system* Python, never imported by zhangbench.

Debian's ``mrcal`` (2.2) lives in ``/usr/lib/python3/dist-packages`` and needs
Debian's numpy, so this file is run as a script by ``/usr/bin/python3 -I``
(isolated: no ``PYTHON*`` variables, no user site, not even this folder on
``sys.path``) and imports only the standard library, numpy, numpysane and
mrcal. It has two jobs:

``mrcal_server.py extract MODEL.cameramodel``
    Print one JSON object describing a ``.cameramodel`` written by
    ``mrcal-calibrate-cameras`` (the subprocess path of
    :func:`calib.calibrators.mrcal.client.calibrate_mrcal`): intrinsics, board poses,
    residual sigma, the Gauss-Newton step left at the optimum and the
    intrinsics covariance (:func:`analyse`).

``mrcal_server.py serve``
    The resident server: reads problems from stdin and answers on stdout,
    one message each, framed as an 8-byte little-endian length followed by
    that many bytes of UTF-8 JSON (floats as ``repr``, so they round-trip
    exactly). It exits on end of input. Each problem is solved by
    :func:`solve`, which repeats what ``mrcal-calibrate-cameras
    --skip-outlier-rejection --skip-calobject-warp-solve [--skip-regularization]``
    does (Debian's ``/usr/bin/mrcal-calibrate-cameras``, functions
    ``solve_initial`` and the final-solve block), then :func:`analyse` on the
    same ``optimization_inputs`` the CLI would have written, so both paths give
    the same numbers (``tests/test_calibrators_mrcal.py`` checks it to 1e-9).

Request ``{"op": "solve", "lensmodel", "focal_px", "imagersize": [w, h],
"spacing_m", "width_n", "height_n", "regularization": bool, "imagepaths":
[...], "views": [{"cells": [...], "uv_px": [[u, v], ...]}, ...]}``; answer
``{"ok": true, "data": {...as extract, plus "log", "solve_s"}}`` or
``{"ok": false, "error": "..."}``; with ``"project_points": [[x, y, z], ...]`` the data also
has ``projected_px`` (the solved model's projection of them; with ``"true_rvecs"``, one per
view, the points are first moved as :func:`benchmarks.score.mean_pcam_field` does) and ``rms_px``. ``{"op": "ping"}`` answers ``{"ok": true, "mrcal_version", "python", "numpy"}``.
"""

import json
import os
import struct
import sys
import tempfile
import time
import traceback

import numpy as np

_HEADER = struct.Struct("<Q")


def analyse(oi):
    """What zhangbench reads of a solved problem (``optimization_inputs`` of camera 0).

    Returns
    -------
    dict
        ``mrcal_version``, ``lensmodel``, ``intrinsics`` (mrcal's order),
        ``frames_rt_toref`` (per image, board to camera 0), ``extrinsics_rt_fromref``,
        ``imagepaths``, ``calobject_warp``, ``do_apply_regularization``,
        ``norm2x`` (sum of squared residuals incl. regularisation, px^2),
        ``sigma_px`` (std of the board residuals), ``gn_step_packed`` (norm of the
        Gauss-Newton step left, mrcal's unitless packed state), ``intrinsics_cov``
        (from mrcal's own uncertainty propagation) or ``cov_error``.
    """
    import mrcal

    out = {
        "mrcal_version": str(getattr(mrcal, "__version__", "unknown")),
        "lensmodel": oi["lensmodel"],
        "intrinsics": np.asarray(oi["intrinsics"][0], float).tolist(),
        "frames_rt_toref": np.asarray(oi["frames_rt_toref"], float).tolist(),
        "extrinsics_rt_fromref": np.asarray(oi["extrinsics_rt_fromref"], float).reshape(-1, 6).tolist(),
        "imagepaths": [str(p) for p in oi["imagepaths"]],
        "calobject_warp": None if oi.get("calobject_warp") is None else np.asarray(oi["calobject_warp"]).tolist(),
        "do_apply_regularization": bool(oi["do_apply_regularization"]),
    }
    bpacked, x, Jpacked, factorization = mrcal.optimizer_callback(**oi)
    out["norm2x"] = float(np.dot(x, x))
    residuals = mrcal.residuals_chessboard(oi, residuals=x).ravel()
    sigma = float(np.std(residuals))
    out["sigma_px"] = sigma
    out["gn_step_packed"] = None
    out["intrinsics_cov"] = None
    out["cov_error"] = None
    if factorization is None:
        out["cov_error"] = "mrcal could not factor J^T J at the optimum (singular problem)"
        return out
    # Gauss-Newton step left at the optimum, in mrcal's unitless packed state.
    g = np.asarray(Jpacked.T @ x).ravel()
    out["gn_step_packed"] = float(np.linalg.norm(factorization.solve_xt_JtJ_bt(g[None, :])[0]))
    try:
        from mrcal.model_analysis import _propagate_calibration_uncertainty

        nstate = len(bpacked)
        i0 = mrcal.state_index_intrinsics(0, **oi)
        n = mrcal.num_states_intrinsics(**oi)
        D = np.ones(nstate)
        mrcal.unpack_state(D, **oi)  # D: d(unpacked state) / d(packed state), diagonal
        dF = np.zeros((n, nstate))
        dF[np.arange(n), i0 + np.arange(n)] = D[i0:i0 + n]
        nobs = mrcal.num_measurements_boards(**oi)
        if nobs == mrcal.num_measurements(**oi):
            nobs = None
        cov = _propagate_calibration_uncertainty(dF, factorization, Jpacked, nobs, sigma, "covariance")
        out["intrinsics_cov"] = np.asarray(cov, float).tolist()
        if oi.get("do_optimize_calobject_warp"):  # the board's bow, when it was solved: its covariance too
            iw = mrcal.state_index_calobject_warp(**oi)
            dW = np.zeros((2, nstate))
            dW[[0, 1], [iw, iw + 1]] = D[iw:iw + 2]
            out["calobject_warp_cov"] = np.asarray(
                _propagate_calibration_uncertainty(dW, factorization, Jpacked, nobs, sigma, "covariance"), float).tolist()
    except Exception as exc:  # reported to the caller, which keeps the result without stddev
        out["cov_error"] = f"{type(exc).__name__}: {exc}"
    return out


class _CapturedFds:
    """Send the C-level stdout and stderr to a temporary file (mrcal's verbose solver prints there)."""

    def __enter__(self):
        sys.stdout.flush()
        sys.stderr.flush()
        self._file = tempfile.TemporaryFile()
        self._saved = [os.dup(1), os.dup(2)]
        os.dup2(self._file.fileno(), 1)
        os.dup2(self._file.fileno(), 2)
        return self

    def __exit__(self, *exc):
        sys.stdout.flush()
        sys.stderr.flush()
        for fd, saved in zip((1, 2), self._saved):
            os.dup2(saved, fd)
            os.close(saved)
        self._file.seek(0)
        self.text = self._file.read().decode("utf-8", "replace")
        self._file.close()
        return False


def _observations(problem):
    """The problem's views as mrcal's board observations.

    Returns
    -------
    observations : (nobs, H, W, 3) float array
        x, y (px) and weight per corner; -1 everywhere for a corner not seen.
    indices_frame_camera : (nobs, 2) int32 array
        Frame i seen by camera 0.
    imagersizes : (1, 2) int32 array
        (width, height) px.
    """
    W, H = int(problem["width_n"]), int(problem["height_n"])
    views = problem["views"]
    nobs = len(views)
    # As mrcal.compute_chessboard_corners builds them from a corners.vnl: a full
    # grid per image, (x, y, weight); -1 everywhere for a corner not seen, weight 1
    # (level 0) for a seen one.
    observations = -np.ones((nobs, H * W, 3), dtype=float)
    for i, v in enumerate(views):
        cells = np.asarray(v["cells"], dtype=int)
        uv = np.asarray(v["uv_px"], dtype=float).reshape(-1, 2)
        observations[i, cells, :2] = uv
        # weight 1 (level 0), or the point's own 1 / sigma (calib.calibrators.mrcal.client.point_weights)
        observations[i, cells, 2] = np.asarray(v["weights"], dtype=float) if "weights" in v else 1.0
    observations = observations.reshape(nobs, H, W, 3)
    indices_frame_camera = np.array([[i, 0] for i in range(nobs)], dtype=np.int32).reshape(nobs, 2)
    imagersizes = np.array([problem["imagersize"]], dtype=np.int32)
    return observations, indices_frame_camera, imagersizes


def _initial_solve(problem, observations, indices_frame_camera, imagersizes):
    """mrcal-calibrate-cameras' seed and first solves; the optimization_inputs after them.

    ``seed_stereographic``, a geometry-only and a core-only
    ``LENSMODEL_STEREOGRAPHIC`` solve, the distortions expanded by seeded
    uniform ``+-1e-6`` values, then one regularised solve of everything (flat
    board). Returns the ``mrcal.optimize`` keyword arguments (dict), solved.
    """
    import mrcal
    import numpysane as nps

    lensmodel = str(problem["lensmodel"])
    spacing = float(problem["spacing_m"])

    # mrcal-calibrate-cameras: solve_initial(), no seed models.
    indices_fce = nps.glue(indices_frame_camera, indices_frame_camera[:, (1,)] - 1, axis=-1)
    intrinsics_data, extrinsics_rt_fromref, frames_rt_toref = mrcal.seed_stereographic(
        imagersizes=imagersizes, focal_estimate=[float(problem["focal_px"])],
        indices_frame_camera=indices_frame_camera, observations=observations, object_spacing=spacing,
    )
    for core in (False, True):
        mrcal.optimize(
            intrinsics_data, extrinsics_rt_fromref, frames_rt_toref, None,
            observations, indices_fce, None, None, "LENSMODEL_STEREOGRAPHIC",
            imagersizes=imagersizes, do_optimize_intrinsics_core=core, do_optimize_intrinsics_distortions=False,
            do_optimize_calobject_warp=False, calibration_object_spacing=spacing,
            do_apply_outlier_rejection=False, do_apply_regularization=False, verbose=False,
        )
    extrinsics_Rt_fromref = mrcal.Rt_from_rt(extrinsics_rt_fromref)
    n_new = mrcal.lensmodel_num_params(lensmodel) - intrinsics_data.shape[-1]
    rng = np.random.RandomState(0)
    intrinsics_data = nps.glue(intrinsics_data, (rng.random_sample((1, n_new)) - 0.5) * 2.0 * 1e-6, axis=-1)
    oi = dict(
        intrinsics=intrinsics_data,
        extrinsics_rt_fromref=mrcal.rt_from_Rt(extrinsics_Rt_fromref),
        frames_rt_toref=frames_rt_toref,
        points=None,
        observations_board=observations,
        indices_frame_camintrinsics_camextrinsics=indices_fce,
        observations_point=None,
        indices_point_camintrinsics_camextrinsics=None,
        lensmodel=lensmodel,
        imagersizes=imagersizes,
        calobject_warp=None,
        do_optimize_intrinsics_core=True,
        do_optimize_intrinsics_distortions=True,
        do_optimize_extrinsics=True,
        do_optimize_frames=True,
        do_optimize_calobject_warp=False,
        calibration_object_spacing=spacing,
        do_apply_outlier_rejection=False,
        do_apply_regularization=True,
        verbose=False,
        imagepaths=[str(p) for p in problem["imagepaths"]],
    )
    mrcal.optimize(**oi)
    return oi


def _projected(problem, oi, observations):
    """Where the solved model sends ``problem["project_points"]``, and its RMS (px) over the seen corners.

    Returns a dict with ``projected_px`` (list of [u, v] px, None where not
    finite) and ``rms_px``.
    """
    import mrcal

    lensmodel = str(problem["lensmodel"])
    P = np.asarray(problem["project_points"], float).reshape(-1, 3)
    if problem.get("true_rvecs") is not None:  # mean-pcam: carried by the true poses, back by the solved ones
        R_true = np.array([mrcal.R_from_r(np.asarray(r, float)) for r in problem["true_rvecs"]])
        R_est = np.array([mrcal.R_from_r(rt[:3]) for rt in np.asarray(oi["frames_rt_toref"], float)])
        dM = np.mean((R_est - R_true) @ np.transpose(R_true, (0, 2, 1)), axis=0)
        P = P + P @ dM.T
    q = np.asarray(mrcal.project(P, lensmodel, oi["intrinsics"][0]), float)
    projected_px = [None if not np.all(np.isfinite(r)) else r.tolist() for r in q]
    res = mrcal.residuals_chessboard(oi).reshape(-1, 2)
    seen = observations.reshape(-1, 3)[:, 2] > 0
    rms_px = float(np.sqrt(np.sum(res[seen] ** 2) / max(int(seen.sum()), 1)))
    return {"projected_px": projected_px, "rms_px": rms_px}


def solve(problem):
    """Solve one calibration problem as ``mrcal-calibrate-cameras`` does, then :func:`analyse` it.

    The steps and settings are the CLI's (mrcal 2.2), for one camera and a
    seed from ``--focal``: ``seed_stereographic``; a geometry-only and a
    core-only ``LENSMODEL_STEREOGRAPHIC`` solve (no regularisation, no outlier
    rejection); the distortions expanded by uniform ``+-1e-6`` values; a solve
    of everything with regularisation; the final solve with the requested
    regularisation (without it, after one more regularised solve, as the CLI
    does). Board warp is solved only when the problem asks (``board_warp``: then,
    as the CLI without ``--skip-calobject-warp-solve``, the final solves start from a
    flat board and fit mrcal's two ``calobject_warp`` parameters too); outlier rejection is off. The expanded
    distortions are drawn from a fixed seed here (the CLI's are unseeded; they
    move its optimum by ~1e-13 relative).
    """
    import mrcal

    observations, indices_frame_camera, imagersizes = _observations(problem)
    t0 = time.perf_counter()
    oi = _initial_solve(problem, observations, indices_frame_camera, imagersizes)

    # The final, full optimisation (--skip-outlier-rejection; --skip-calobject-warp-solve unless board_warp).
    if problem.get("board_warp"):
        oi["calobject_warp"] = np.zeros(2)
        oi["do_optimize_calobject_warp"] = True
    regularization = bool(problem["regularization"])
    if not regularization:
        mrcal.optimize(**oi)  # the CLI's extra regularised solve before the regularisation-free one
        oi["do_apply_regularization"] = False
    oi["verbose"] = True
    with _CapturedFds() as captured:
        mrcal.optimize(**oi)
    solve_s = time.perf_counter() - t0

    # The CLI writes these optimization_inputs to camera-0.cameramodel, and the extract step
    # reads them back (an exact, but slow, npz + base85 round trip: skipped here). Quiet:
    # verbosity only prints.
    oi["verbose"] = False
    out = analyse(oi)
    out["log"] = captured.text
    out["solve_s"] = solve_s
    if problem.get("project_points") is not None:  # where the solved model sends given rays (splined models)
        out.update(_projected(problem, oi, observations))
    return out


def _read_exact(stream, n):
    chunks = []
    while n:
        b = stream.read(n)
        if not b:
            return None
        chunks.append(b)
        n -= len(b)
    return b"".join(chunks)


def serve(inp, out):
    """Answer framed JSON requests from ``inp`` on ``out`` until end of input."""
    while True:
        head = _read_exact(inp, _HEADER.size)
        if head is None:
            return
        body = _read_exact(inp, _HEADER.unpack(head)[0])
        if body is None:
            return
        try:
            req = json.loads(body.decode("utf-8"))
            op = req.get("op")
            if op == "ping":
                import mrcal

                ans = {"ok": True, "mrcal_version": str(getattr(mrcal, "__version__", "unknown")),
                       "python": sys.executable, "numpy": np.__version__}
            elif op == "solve":
                ans = {"ok": True, "data": solve(req)}
            else:
                ans = {"ok": False, "error": f"unknown op {op!r}"}
        except Exception as exc:  # one failed problem is an answer; the server goes on
            tail = traceback.format_exc().strip().splitlines()[-1]
            ans = {"ok": False, "error": f"{type(exc).__name__}: {exc}".strip() or tail}
        data = json.dumps(ans).encode("utf-8")
        out.write(_HEADER.pack(len(data)) + data)
        out.flush()


def main(argv):
    if len(argv) == 2 and argv[0] == "extract":
        import mrcal

        oi = mrcal.cameramodel(argv[1]).optimization_inputs()
        if oi is None:
            raise SystemExit("the .cameramodel has no optimization_inputs")
        print(json.dumps(analyse(oi)))
        return 0
    if len(argv) == 1 and argv[0] == "serve":
        # The protocol owns the original stdout; anything else printed (by Python or C) goes to stderr.
        out = os.fdopen(os.dup(1), "wb")
        os.dup2(2, 1)
        # Import now what the first problem would import on the way (mrcal's seed imports
        # cv2, optimizer_callback scipy.sparse): the first answer then costs a solve, like the others.
        import mrcal
        import mrcal.model_analysis  # noqa: F401
        import numpysane  # noqa: F401

        for lazy in ("cv2", "scipy.sparse", "scipy.linalg"):
            try:
                __import__(lazy)
            except ImportError:  # mrcal says so itself if it needs it
                pass

        serve(sys.stdin.buffer, out)
        return 0
    print("usage: mrcal_server.py extract MODEL.cameramodel | serve", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
