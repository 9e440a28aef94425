"""mrcal as a reference calibrator (calib/calibrators/mrcal/client.py).

The tests that run mrcal skip, saying why, when Debian's mrcal is not
installed (``.ci/setup`` installs it in CI); the mapping of models and
observations to mrcal's terms is tested everywhere.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys

import cv2
import numpy as np
import pytest

from calib.calibrators.mrcal import client as mrcal_ref
from calib.observations import Observations, ViewObservation
from real_data import load_opencv_calib1
from scenes.camera import Camera, project
from scenes.rotation import rotation_angle_deg, rvec_to_matrix
from scenes.spec import load_spec, rng_for
from scenes.truth import make_ground_truth

MRCAL_OK, MRCAL_WHY = mrcal_ref.is_available()
needs_mrcal = pytest.mark.skipif(
    not MRCAL_OK, reason=f"mrcal is not installed here ({MRCAL_WHY}); CI installs Debian's mrcal via .ci/setup"
)

PARAMS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@pytest.fixture(scope="module")
def truth():
    """The embedded default dataset's truth (15 views of a 9 x 6 board), no rendering."""
    spec = load_spec()
    return make_ground_truth(spec)


def _obs(gt, noise_px=0.0, seed=0):
    rng = rng_for(seed, "test_mrcal_ref", "noise")
    views = []
    for v in gt.views:
        uv = v.image_points + (rng.normal(0.0, noise_px, v.image_points.shape) if noise_px else 0.0)
        views.append(ViewObservation(v.name, v.object_points.copy(), uv))
    return Observations(gt.camera.image_size, f"truth+N(0,{noise_px}px)", views)


def _vec(cam: Camera):
    return np.array([cam.fx, cam.fy, cam.cx, cam.cy, *cam.dist])


def _cv2_calibrate(obs, flags):
    # Tight termination so OpenCV's LM reaches its optimum (its default stops after 30 iterations).
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 300, 1e-16)
    rms, K, d, rv, tv, sd_intr, _, _ = cv2.calibrateCameraExtended(
        [np.asarray(v.object_points, np.float64) for v in obs.views],  # float64: float32 would round the
        [np.asarray(v.image_points, np.float64) for v in obs.views],  # corners by ~3e-5 px and move the optimum
        obs.image_size, None, None, flags=flags, criteria=crit,
    )
    d = d.ravel()
    vec = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d[:5]])
    return rms, vec, sd_intr.ravel()[:9]


# --------------------------------------------------------------------------
# Mapping (no mrcal needed)
# --------------------------------------------------------------------------


def test_lens_model_for_each_supported_model():
    assert mrcal_ref.lensmodel_for({}) == "LENSMODEL_OPENCV5"
    assert mrcal_ref.lensmodel_for({"radial": 3, "tangential": True}) == "LENSMODEL_OPENCV5"
    assert mrcal_ref.lensmodel_for({"radial": 2, "tangential": True}) == "LENSMODEL_OPENCV4"
    assert mrcal_ref.lensmodel_for({"radial": 0, "tangential": False}) == "LENSMODEL_PINHOLE"


@pytest.mark.parametrize(
    "model, words",
    [
        ({"skew": True}, "no skew"),
        ({"fix_aspect": True}, "fix_aspect"),
        ({"fix_principal_point": True}, "fix_principal_point"),
        ({"radial": 3, "tangential": False}, "radial=3, tangential=false"),
        ({"radial": 1}, "radial=1"),
        ({"rational": True}, "unknown flag"),
    ],
)
def test_unsupported_models_are_refused_clearly(model, words):
    with pytest.raises(mrcal_ref.MrcalUnsupportedModel, match=words):
        mrcal_ref.lensmodel_for(model)
    # calibrate_mrcal refuses before looking for mrcal, so this holds without it too.
    obs = Observations((64, 48), "x", [ViewObservation("v", np.zeros((4, 3)), np.ones((4, 2)))])
    with pytest.raises(mrcal_ref.MrcalUnsupportedModel):
        mrcal_ref.calibrate_mrcal(obs, model)


def test_grid_layout_handles_offset_origin_and_missing_corners():
    s = 0.03
    c, r = np.meshgrid(np.arange(5), np.arange(4))
    full = np.stack([c.ravel() * s + 2 * s, r.ravel() * s - s, np.zeros(20)], axis=1)  # origin not at a corner
    keep = np.r_[0:7, 9:20]  # two corners unseen in view b
    obs = Observations(
        (100, 100), "x",
        [ViewObservation("a", full, np.ones((20, 2))), ViewObservation("b", full[keep][::-1], np.ones((18, 2)))],
    )
    width_n, height_n, spacing, origin, cells = mrcal_ref.grid_layout(obs)
    assert (width_n, height_n) == (5, 4)
    assert spacing == pytest.approx(s, rel=1e-12)
    np.testing.assert_allclose(origin, [2 * s, -s, 0.0], atol=1e-15)
    np.testing.assert_array_equal(cells[0], np.arange(20))
    np.testing.assert_array_equal(cells[1], keep[::-1])


def test_non_grid_observations_are_refused_naming_the_view():
    s = 0.02
    c, r = np.meshgrid(np.arange(4), np.arange(3))
    grid = np.stack([c.ravel() * s, r.ravel() * s, np.zeros(12)], axis=1)
    bent = grid.copy()
    bent[5, 2] = 0.004
    with pytest.raises(mrcal_ref.MrcalInputError, match=r"view 'bent'.*z = "):
        mrcal_ref.grid_layout(Observations((9, 9), "x", [ViewObservation("bent", bent, np.ones((12, 2)))]))
    off = grid.copy()
    off[7, 0] += 0.3 * s
    with pytest.raises(mrcal_ref.MrcalInputError, match=r"view 'off'.*not on a regular grid"):
        mrcal_ref.grid_layout(Observations((9, 9), "x", [ViewObservation("off", off, np.ones((12, 2)))]))
    dup = grid.copy()
    dup[3] = dup[2]
    with pytest.raises(mrcal_ref.MrcalInputError, match=r"view 'dup'.*more than once"):
        mrcal_ref.grid_layout(Observations((9, 9), "x", [ViewObservation("dup", dup, np.ones((12, 2)))]))


def test_unavailable_mrcal_raises_saying_why(monkeypatch):
    monkeypatch.setattr(mrcal_ref, "_probe", lambda: (False, "mrcal-calibrate-cameras not found on PATH", None, None))
    obs = Observations((64, 48), "x", [ViewObservation("v", np.zeros((4, 3)), np.ones((4, 2)))])
    with pytest.raises(mrcal_ref.MrcalUnavailable, match="unavailable: mrcal-calibrate-cameras not found"):
        mrcal_ref.calibrate_mrcal(obs, {})


def test_subprocess_environment_does_not_leak_the_venv(monkeypatch):
    venv_bin = os.path.join(sys.prefix, "bin")
    monkeypatch.setenv("PYTHONPATH", "/somewhere/site-packages")
    monkeypatch.setenv("VIRTUAL_ENV", sys.prefix)
    monkeypatch.setenv("PYTHONHOME", sys.prefix)
    monkeypatch.setenv("PATH", venv_bin + os.pathsep + "/usr/bin")
    env = mrcal_ref.clean_env()
    assert not any(k.startswith("PYTHON") for k in env)
    assert "VIRTUAL_ENV" not in env
    assert venv_bin not in env["PATH"].split(os.pathsep)
    assert "/usr/bin" in env["PATH"].split(os.pathsep)


# --------------------------------------------------------------------------
# Running mrcal
# --------------------------------------------------------------------------


@needs_mrcal
def test_noise_free_observations_recover_the_truth(truth):
    # With exact corners the least-squares optimum *is* the truth; what is left
    # is where mrcal's solver stops (observed ~1e-7 px in fx, ~1e-10 rad in the
    # poses). The tolerances sit ~1000x above that residue and ~1000x below the
    # spread a 0.5 px detector noise causes (stddev of fx ~3 px on this dataset).
    res = mrcal_ref.calibrate_mrcal(_obs(truth), {})
    cam = truth.camera
    assert res.method == "mrcal" and res.converged, res.message
    assert res.rms < 1e-6
    np.testing.assert_allclose(_vec(res.camera)[:4], _vec(cam)[:4], atol=1e-4)  # pixels
    np.testing.assert_allclose(_vec(res.camera)[4:], _vec(cam)[4:], atol=1e-5)  # dimensionless
    assert res.view_names == [v.name for v in truth.views]
    for v, rvec, tvec in zip(truth.views, res.rvecs, res.tvecs):
        assert rotation_angle_deg(rvec_to_matrix(rvec), rvec_to_matrix(v.rvec)) < 1e-5
        np.testing.assert_allclose(tvec, v.tvec, atol=1e-8)  # metres
    assert set(res.stddev) == set(PARAMS)


@needs_mrcal
def test_partial_views_and_shifted_board_frame_keep_poses_in_our_frame(truth):
    # Drop some corners per view and move our board origin off mrcal's grid
    # origin: the poses must come back in *our* board frame. Noise-free, so the
    # tolerances are the solver residue of the previous test.
    shift = np.array([2 * truth.target.square_m, -1 * truth.target.square_m, 0.0])
    rng = rng_for(3, "test_mrcal_ref", "drop")
    views = []
    for v in truth.views[:10]:
        keep = np.sort(rng.choice(len(v.object_points), size=len(v.object_points) - 7, replace=False))
        views.append(ViewObservation(v.name, v.object_points[keep] + shift, v.image_points[keep]))
    obs = Observations(truth.camera.image_size, "partial", views)
    res = mrcal_ref.calibrate_mrcal(obs, {})
    np.testing.assert_allclose(_vec(res.camera)[:4], _vec(truth.camera)[:4], atol=1e-4)
    for v, rvec, tvec in zip(truth.views[:10], res.rvecs, res.tvecs):
        R = rvec_to_matrix(v.rvec)
        t_expected = v.tvec - R @ shift  # X_c = R (X_ours - shift) + t
        assert rotation_angle_deg(rvec_to_matrix(rvec), R) < 1e-5
        np.testing.assert_allclose(tvec, t_expected, atol=1e-8)
    assert res.rms < 1e-6


@needs_mrcal
@pytest.mark.parametrize("model, flags", [({}, 0), ({"radial": 2}, cv2.CALIB_FIX_K3)], ids=["OPENCV5", "OPENCV4"])
def test_noisy_observations_agree_with_opencv(truth, model, flags):
    # Same observations, same model, regularisation off: mrcal and OpenCV seek
    # the same least-squares optimum, so they may differ only by where each
    # solver stops (observed ~1e-6 of the estimate's stddev, RMS equal to 1e-14).
    # 1e-4 stddev is far below anything a study could see (the scatter over
    # trials is 1 stddev), and 100x above that residue.
    obs = _obs(truth, noise_px=0.5, seed=1)
    res = mrcal_ref.calibrate_mrcal(obs, model)
    rms_cv, vec_cv, sd_cv = _cv2_calibrate(obs, flags)
    n = 9 if model == {} else 8
    sd = np.array([res.stddev[p] for p in PARAMS[:n]])
    diff = (_vec(res.camera) - vec_cv)[:n]
    assert np.all(np.abs(diff) < 1e-4 * sd), diff / sd
    if n == 8:
        assert res.camera.dist[4] == 0.0 and "k3" not in res.stddev
    # Same optimum, same RMS (OpenCV's definition, recomputed by us); mrcal is never worse.
    assert res.rms == pytest.approx(rms_cv, rel=1e-9)
    # The RMS over the views' RMS: sqrt(mean of per-view mean squares weighted by points).
    n_pts = np.array([len(v.image_points) for v in obs.views])
    assert math.sqrt(np.sum(res.per_view_rms**2 * n_pts) / n_pts.sum()) == pytest.approx(res.rms, rel=1e-12)
    # Uncertainty: mrcal's sigma is std(residuals) over 2N coordinates; OpenCV's is
    # sqrt(sum r^2 / (2N - n_params)). Same J^T J, so the stddevs differ by exactly
    # sqrt((2N - n_params) / 2N) (plus the mean residual, ~0). 1% covers that.
    two_n = 2 * n_pts.sum()
    n_params = n + 6 * len(obs.views)
    np.testing.assert_allclose(sd * math.sqrt(two_n / (two_n - n_params)), sd_cv[:n], rtol=0.01)
    # The full covariance (intrinsics and poses) that calib.covariance computes at mrcal's
    # solution with our Jacobians and mrcal's sigma: its diagonal is mrcal's own propagation
    # (the same J^T J at the same point; 1e-6 relative covers both solvers' stopping points).
    from calib.uncertainty.parameters import covariance_at

    cov = covariance_at(res, obs, sigma_rule="mrcal")
    ours = cov.stddev()
    np.testing.assert_allclose([ours[p] for p in PARAMS[:n]], sd, rtol=1e-6)


@needs_mrcal
def test_regularization_shift_is_quantified(truth):
    # mrcal's default regularisation biases the solution (mrcal docs,
    # formulation.html#Regularization). On this dataset (15 views, 0.5 px noise)
    # it moves the estimate by < 0.01 stddev (observed ~0.004 on k1, k2, k3):
    # allowed here up to 0.05 stddev, i.e. invisible next to the estimate's own
    # spread. The default (off) is the plain optimum checked against OpenCV above.
    obs = _obs(truth, noise_px=0.5, seed=1)
    off = mrcal_ref.calibrate_mrcal(obs, {})
    on = mrcal_ref.calibrate_mrcal(obs, {}, regularization=True)
    sd = np.array([off.stddev[p] for p in PARAMS])
    shift = (_vec(on.camera) - _vec(off.camera)) / sd
    assert np.all(np.abs(shift) < 0.05), shift
    assert "regularization on" in on.message and "regularization off" in off.message
    # Regularised is not the least-squares optimum: its RMS cannot be lower.
    assert on.rms >= off.rms * (1 - 1e-9)


@needs_mrcal
def test_pinhole_model(truth):
    cam = dataclasses.replace(truth.camera, dist=(0.0,) * 5)
    w, h = cam.image_size
    views = []
    for v in truth.views:  # the poses were drawn for the distorted lens: keep those whose corners stay inside
        uv = project(v.object_points, v.rvec, v.tvec, cam)
        if np.all((uv > 0) & (uv < [w - 1, h - 1])):
            views.append(ViewObservation(v.name, v.object_points, uv))
    assert len(views) >= 5
    res = mrcal_ref.calibrate_mrcal(Observations(cam.image_size, "pinhole", views), {"radial": 0, "tangential": False})
    np.testing.assert_allclose(_vec(res.camera)[:4], _vec(cam)[:4], atol=1e-4)
    assert res.camera.dist == (0.0,) * 5
    assert set(res.stddev) == {"fx", "fy", "cx", "cy"}


@needs_mrcal
def test_bad_observations_are_refused_before_running(truth):
    v = truth.views[0]
    few = Observations(truth.camera.image_size, "x", [ViewObservation("few", v.object_points[:3], v.image_points[:3])])
    with pytest.raises(mrcal_ref.MrcalInputError, match="view 'few': 3 points"):
        mrcal_ref.calibrate_mrcal(few, {})
    uv = v.image_points.copy()
    uv[4, 0] = -2.0
    neg = Observations(truth.camera.image_size, "x", [ViewObservation("neg", v.object_points, uv)])
    with pytest.raises(mrcal_ref.MrcalInputError, match="view 'neg': image point 4"):
        mrcal_ref.calibrate_mrcal(neg, {})


@needs_mrcal
def test_mrcal_failure_is_reported_not_hidden(truth):
    # A run that cannot finish (here: a timeout far below the CLI's start-up time) is a
    # clear MrcalFailed, never a silently missing result. (The resident server's time
    # limit: test_resident_server_timeout_kills_it_and_the_next_call_works.)
    with pytest.raises(mrcal_ref.MrcalFailed, match="did not finish within"):
        mrcal_ref.calibrate_mrcal(_obs(truth), {}, timeout_s=0.01, backend="subprocess")


@needs_mrcal
def test_registry_runs_mrcal(truth):
    from calib.calibrators.registry import available_methods, calibrate_observations

    assert available_methods()["mrcal"] is True
    res = calibrate_observations("mrcal", _obs(truth), {"radial": 2})
    assert res.method == "mrcal" and res.model["radial"] == 2 and "LENSMODEL_OPENCV4" in res.message


@needs_mrcal
def test_real_corners_agree_with_opencv():
    # OpenCV's calib1 case: 7 real views of a 7 x 5 board, k3 fixed (OPENCV4).
    # Real data is not noise-free but both solvers seek the same least-squares
    # optimum; the tolerance is the same 1e-4 stddev as for synthetic noise
    # (observed ~1e-6).
    obj, img, size = load_opencv_calib1()  # centimetres, as the data's README
    views = [ViewObservation(f"v{i}", o, p) for i, (o, p) in enumerate(zip(obj, img))]
    obs = Observations(size, "calib1", views)
    res = mrcal_ref.calibrate_mrcal(obs, {"radial": 2})
    rms_cv, vec_cv, _ = _cv2_calibrate(obs, cv2.CALIB_FIX_K3)
    sd = np.array([res.stddev[p] for p in PARAMS[:8]])
    diff = (_vec(res.camera) - vec_cv)[:8]
    assert np.all(np.abs(diff) < 1e-4 * sd), diff / sd
    assert res.rms == pytest.approx(rms_cv, rel=1e-9)


# --------------------------------------------------------------------------
# The resident server (calib/calibrators/mrcal/server.py, calib/calibrators/mrcal/resident.py)
# --------------------------------------------------------------------------


def _everything(res):
    """Every number of a result that a study reads: intrinsics, poses, stddevs, RMS."""
    return np.concatenate([_vec(res.camera), np.ravel(res.rvecs), np.ravel(res.tvecs),
                           [res.stddev[p] for p in sorted(res.stddev)], [res.rms], res.per_view_rms])


@needs_mrcal
@pytest.mark.parametrize("model", [{}, {"radial": 2}, {"radial": 0, "tangential": False}],
                         ids=["OPENCV5", "OPENCV4", "PINHOLE"])
def test_resident_server_gives_the_subprocess_solution(truth, model):
    # The server repeats the CLI's solves with the same settings; only the CLI's
    # unseeded +-1e-6 seed of the new distortions differs, which moves the optimum
    # by ~1e-13 relative (two CLI runs differ by as much). 1e-9 relative is the
    # agreement the two paths must have; the poses are compared in absolute terms
    # (radians, metres) at 1e-9 of their scale.
    obs = _obs(truth, noise_px=0.5, seed=1)
    if model.get("radial") == 0:
        obs = Observations(obs.image_size, obs.detector, obs.views[:6])  # the pinhole fit is poor but well defined
    sub = mrcal_ref.calibrate_mrcal(obs, model, backend="subprocess")
    res = mrcal_ref.calibrate_mrcal(obs, model, backend="resident")
    assert sorted(sub.stddev) == sorted(res.stddev)
    a, b = _everything(sub), _everything(res)
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
    assert res.cost_history == pytest.approx(sub.cost_history, rel=1e-9)
    assert res.iterations == sub.iterations and res.converged == sub.converged
    assert "resident server" in res.message and "resident" not in sub.message


@needs_mrcal
def test_resident_server_is_restarted_when_it_dies(truth):
    from calib.calibrators.mrcal import resident as mrcal_resident

    obs = _obs(truth, noise_px=0.5, seed=2)
    first = mrcal_ref.calibrate_mrcal(obs, {})
    server = mrcal_resident._server
    assert server is not None and server.alive()
    starts = server.starts
    server.proc.kill()
    server.proc.wait()
    again = mrcal_ref.calibrate_mrcal(obs, {})
    assert server.starts == starts + 1 and server.alive()
    np.testing.assert_array_equal(_everything(again), _everything(first))  # same server code: bit for bit


@needs_mrcal
def test_resident_server_timeout_kills_it_and_the_next_call_works(truth):
    from calib.calibrators.mrcal import resident as mrcal_resident

    mrcal_resident.shutdown()
    # 0.01 s is far below the server's start-up (Python + numpy + mrcal, ~0.3 s).
    with pytest.raises(mrcal_ref.MrcalFailed, match="did not finish within 0.01 s"):
        mrcal_ref.calibrate_mrcal(_obs(truth), {}, timeout_s=0.01)
    assert not mrcal_resident._server.alive()
    res = mrcal_ref.calibrate_mrcal(_obs(truth), {})
    assert res.rms < 1e-6


@needs_mrcal
def test_resident_server_reports_a_bad_request_and_keeps_serving():
    from calib.calibrators.mrcal import resident as mrcal_resident

    _, _, _, python = mrcal_ref._probe()
    server = mrcal_resident.get_server(python, mrcal_ref.clean_env())
    ans = server.request({"op": "solve", "lensmodel": "LENSMODEL_OPENCV5"}, timeout_s=60)
    assert ans["ok"] is False and "KeyError" in ans["error"]
    ping = server.request({"op": "ping"}, timeout_s=60)
    assert ping["ok"] is True and ping["mrcal_version"]


def test_an_interpreter_that_cannot_serve_makes_mrcal_unavailable(monkeypatch):
    # The probe starts the resident server and pings it; an interpreter that exits at
    # once (here /bin/false) is "unavailable" with the reason, not a hang or a traceback.
    if not os.path.exists("/bin/false"):
        pytest.skip("needs /bin/false")
    monkeypatch.setattr(mrcal_ref.shutil, "which", lambda *a, **k: "/usr/bin/mrcal-calibrate-cameras")
    monkeypatch.setattr(mrcal_ref, "_interpreter_of", lambda tool: "/bin/false")
    mrcal_ref._probe.cache_clear()
    try:
        ok, why = mrcal_ref.is_available()
        assert not ok and "/bin/false cannot run mrcal" in why and "died twice" in why
    finally:
        mrcal_ref._probe.cache_clear()
        from calib.calibrators.mrcal import resident as mrcal_resident

        mrcal_resident.shutdown()


_CHILD = r"""
import sys
sys.path[:0] = sys.argv[1:3]
from test_calibrators_mrcal import _obs
from scenes.spec import load_spec
from scenes.truth import make_ground_truth
from calib.calibrators.mrcal import client as mrcal_ref, resident as mrcal_resident
import concurrent.futures as cf, multiprocessing

def pid_in_worker():
    mrcal_ref.calibrate_mrcal(_obs(make_ground_truth(load_spec())), {})
    return mrcal_resident._server.proc.pid

if __name__ == "__main__":
    mrcal_ref.calibrate_mrcal(_obs(make_ground_truth(load_spec())), {})
    print(mrcal_resident._server.proc.pid)
    with cf.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("forkserver")) as pool:
        print(pool.submit(pid_in_worker).result())
"""


@needs_mrcal
def test_servers_end_with_their_process(tmp_path):
    # This process's server and a pool worker's: both gone once the child Python
    # and its pool have exited (atexit, multiprocessing's exit hook, or end of input).
    import subprocess
    import time

    script = tmp_path / "child.py"
    script.write_text(_CHILD)
    here = os.path.dirname(__file__)
    proc = subprocess.run([sys.executable, str(script), here, os.path.dirname(here)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    pids = [int(p) for p in proc.stdout.split()]
    assert len(pids) == 2 and pids[0] != pids[1]
    deadline = time.monotonic() + 10
    while any(_pid_running(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_pid_running(p) for p in pids)


def _pid_running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"  # a zombie has exited
    except FileNotFoundError:
        return False


def test_trials_without_mrcal_do_not_probe_it(monkeypatch):
    # mrcal's probe starts its resident server (~1 s of CPU per worker process): a
    # study that does not calibrate with mrcal must not pay it.
    from benchmarks.study import parse_study
    from benchmarks.trial import run_trial

    def boom():
        raise AssertionError("mrcal was probed")

    monkeypatch.setattr(mrcal_ref, "is_available", boom)
    study = parse_study({"name": "no_mrcal", "base": "default", "seed": 1, "trials": 1, "calibrators": ["zhang"],
                         "detectors": ["oracle"], "oracle_sigma_px": 0.1, "overrides": {"poses": {"views": 5}}})
    rec = run_trial(study.trial_list()[0])
    assert rec["status"] == "ok" and rec["scores"]["zhang"]["status"] == "ok", rec


@needs_mrcal
def test_threads_share_the_resident_server_safely(truth):
    # Dask runs trials in threads: requests from two threads take turns on the one pipe,
    # and each gets its own answer (bit for bit the answer it gets alone).
    import concurrent.futures as cf

    obs = [_obs(truth, noise_px=0.5, seed=s) for s in (11, 12, 13, 14)]
    alone = [_everything(mrcal_ref.calibrate_mrcal(o, {})) for o in obs]
    # Without the turn-taking, a thread often reads another's answer (2 of 3 runs failed
    # when it was taken out); 3 rounds make a miss unlikely.
    for _ in range(3):
        with cf.ThreadPoolExecutor(4) as pool:
            together = list(pool.map(lambda o: _everything(mrcal_ref.calibrate_mrcal(o, {})), obs))
        for a, b in zip(alone, together):
            np.testing.assert_array_equal(a, b)
@needs_mrcal
def test_projection_uncertainty_is_mrcals_own(truth, tmp_path):
    # calib.uncertainty.projection's mean-pcam on mrcal's result (covariance computed at mrcal's solution
    # with our Jacobians and mrcal's sigma) against mrcal.projection_uncertainty on mrcal's own
    # .cameramodel, at four pixels, at infinity and at 1 m. The same J^T J at the same point and
    # the same propagation: equal to the solvers' stopping accuracy (measured 1e-7 relative).
    import json
    import subprocess

    from calib.uncertainty.parameters import covariance_at
    from calib.uncertainty.projection import projection_stdev

    obs = _obs(truth, noise_px=0.5, seed=1)
    res = mrcal_ref.calibrate_mrcal(obs, {}, keep_dir=tmp_path)
    res = dataclasses.replace(res, covariance=covariance_at(res, obs, sigma_rule="mrcal"))
    model_file = next(tmp_path.rglob("*.cameramodel"))
    w, h = obs.image_size
    pixels = [[w / 2, h / 2], [w / 3, h / 3], [50.0, 40.0], [w - 60.0, h - 30.0]]
    script = (
        "import sys, json, numpy as np, mrcal\n"
        "m = mrcal.cameramodel(sys.argv[1]); q = np.array(json.loads(sys.argv[2]))\n"
        "v = mrcal.unproject(q, *m.intrinsics(), normalize=True)\n"
        "print(json.dumps({'inf': mrcal.projection_uncertainty(v, model=m, atinfinity=True, "
        "what='worstdirection-stdev').tolist(), '1': mrcal.projection_uncertainty(v * 1.0, model=m, "
        "what='worstdirection-stdev').tolist()}))\n"
    )
    python = mrcal_ref._probe()[3]
    out = subprocess.run([python, "-c", script, str(model_file), json.dumps(pixels)], capture_output=True, text=True,
                         env=mrcal_ref.clean_env(), timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    theirs = json.loads(out.stdout.strip().splitlines()[-1])
    np.testing.assert_allclose(projection_stdev(res, pixels)[0], theirs["inf"], rtol=1e-5)
    np.testing.assert_allclose(projection_stdev(res, pixels, distance_m=1.0)[0], theirs["1"], rtol=1e-5)
