"""OpenCV FileStorage YAML, as OpenCV's calibration sample (``samples/cpp/calibration.cpp``) writes it.

Fields written (``saveCameraParams`` of the sample): ``nframes``,
``image_width``, ``image_height``, ``flags`` (OpenCV's calibration flags
equivalent to our model, with the sample's comment), ``fisheye_model``
(0, or 1 for the fisheye), ``camera_matrix`` (3 x 3), ``distortion_coefficients``
(n x 1 in OpenCV's order: 5 k1 k2 p1 p2 k3; 8 with the rational k4 k5 k6; 12 with
the thin prism's s1..s4; 4 fisheye k1..k4, as the sample writes ``cv::fisheye``'s),
``avg_reprojection_error`` (our RMS, the sample's definition),
``per_view_reprojection_errors`` (V x 1, per-view RMS) and
``extrinsic_parameters`` (V x 6: rvec, tvec per view, board to camera), plus
``view_names`` (a sequence of strings, which OpenCV readers ignore) so a file
we wrote reads back with its views named. Written and read by
``cv2.FileStorage`` itself; numbers keep 17 significant digits.

Pixels and frames are OpenCV's, which are ours (:mod:`scenes.conventions`):
nothing is converted.
"""

from __future__ import annotations

import numpy as np

from calib.formats.common import FormatError, imported_result, make_camera, pinhole_family_coeffs
from calib.result import CalibrationResult
from scenes.camera import Camera

NAME = "opencv"
SUFFIX = ".yaml"


def opencv_flags(model: dict) -> tuple[int, list[str]]:
    """OpenCV's ``calibrateCamera`` flags for our model flags, and their names."""
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    names = []
    if model.get("fix_aspect"):
        names.append("CALIB_FIX_ASPECT_RATIO")
    if model.get("fix_principal_point"):
        names.append("CALIB_FIX_PRINCIPAL_POINT")
    if not model.get("tangential", True):
        names.append("CALIB_ZERO_TANGENT_DIST")
    lens = model.get("lens", "brown_conrady")
    n_radial = {"brown_conrady": 3, "fisheye": 4}.get(lens, 6)
    radial = int(model.get("radial", n_radial))
    if lens == "fisheye":  # cv::fisheye's flags (the sample writes those for its fisheye model)
        names = ["CALIB_RECOMPUTE_EXTRINSIC"] + ([] if model.get("skew") else ["CALIB_FIX_SKEW"])
        names += [f"CALIB_FIX_K{k}" for k in range(1, 5) if radial < k]
        names += ["CALIB_FIX_PRINCIPAL_POINT"] if model.get("fix_principal_point") else []
        flags = 0
        for n in names:
            flags |= int(getattr(cv2.fisheye, n))
        return flags, names
    if lens in ("rational", "thin_prism"):
        names.append("CALIB_RATIONAL_MODEL")
    if lens == "thin_prism":
        names.append("CALIB_THIN_PRISM_MODEL")
    names += [f"CALIB_FIX_K{k}" for k in range(1, n_radial + 1) if radial < k]
    flags = 0
    for n in names:
        flags |= int(getattr(cv2, n))
    return flags, names


def dumps(result: CalibrationResult, camera: Camera, camera_name: str) -> str:
    """The FileStorage YAML text of ``result`` with ``camera`` (skew already handled; no camera name in this format)."""
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    fs = cv2.FileStorage("calibration.yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    n = len(result.view_names)
    w, h = camera.image_size
    if n:
        fs.write("nframes", n)
    fs.write("image_width", int(w))
    fs.write("image_height", int(h))
    flags, names = opencv_flags(result.model)
    if names:
        fs.writeComment("flags: " + " + ".join(names))
    fs.write("flags", flags)
    fs.write("fisheye_model", int(camera.model == "fisheye"))
    fs.write("camera_matrix", np.asarray(camera.K, np.float64))
    fs.write("distortion_coefficients", np.asarray(camera.dist, np.float64).reshape(-1, 1))
    fs.write("avg_reprojection_error", float(result.rms))
    if n:
        fs.write("per_view_reprojection_errors", np.asarray(result.per_view_rms, np.float64).reshape(n, 1))
        fs.writeComment("a set of 6-tuples (rotation vector + translation vector) for each view")
        ext = np.hstack([np.asarray(result.rvecs, float).reshape(n, 3), np.asarray(result.tvecs, float).reshape(n, 3)])
        fs.write("extrinsic_parameters", ext)
        fs.write("view_names", [str(v) for v in result.view_names])
    return fs.releaseAndGetString()


def looks_like(text: str) -> bool:
    head = text.lstrip()[:4096]
    return head.startswith("%YAML") and "camera_matrix" in head and "!!opencv-matrix" in head


def loads(text: str, where: str, method: str) -> CalibrationResult:
    """A calibration from FileStorage text (OpenCV's sample, or our export)."""
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except cv2.error as exc:
        raise FormatError(f"{where}: not readable by cv2.FileStorage ({str(exc).strip().splitlines()[-1]})") from None
    try:
        def mat(key, required=True):
            node = fs.getNode(key)
            if node.empty():
                if required:
                    raise FormatError(f"{where}: missing field {key!r}")
                return None
            try:
                m = node.mat()
            except cv2.error:
                m = None
            if m is None:
                raise FormatError(f"{where}: field {key!r} is not a valid OpenCV matrix (rows, cols, dt, data)")
            return np.asarray(m, float)

        def number(key, required=True):
            node = fs.getNode(key)
            if node.empty():
                if required:
                    raise FormatError(f"{where}: missing field {key!r}")
                return None
            return node.real()

        K = mat("camera_matrix")
        if K.shape != (3, 3):
            raise FormatError(f"{where}: camera_matrix must be 3 x 3, got {K.shape[0]} x {K.shape[1]}")
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise FormatError(f"{where}: camera_matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
        d = mat("distortion_coefficients").ravel()
        size = (number("image_width"), number("image_height"))
        if number("fisheye_model", required=False):
            if d.size != 4:
                raise FormatError(f"{where}: a fisheye_model's distortion_coefficients are 4 (k1 k2 k3 k4), got {d.size}")
            lens, coeffs = "fisheye", tuple(d)
        else:
            lens, coeffs = pinhole_family_coeffs(d, "OpenCV", where)
        camera = make_camera(where, size, K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], coeffs, lens)
        rms = number("avg_reprojection_error", required=False)
        ext = mat("extrinsic_parameters", required=False)
        rvecs = tvecs = names = per_view = None
        if ext is not None:
            if ext.ndim != 2 or ext.shape[1] != 6:
                raise FormatError(f"{where}: extrinsic_parameters must be N x 6 (rvec, tvec per view), got {ext.shape}")
            rvecs, tvecs = list(ext[:, :3]), list(ext[:, 3:])
            node = fs.getNode("view_names")
            if not node.empty() and node.size() == len(ext):
                names = [node.at(i).string() for i in range(node.size())]
            pv = mat("per_view_reprojection_errors", required=False)
            if pv is not None and pv.size == len(ext):
                per_view = pv.ravel()
    finally:
        fs.release()
    return imported_result(camera, method, rms=rms if rms is not None else float("nan"), names=names, rvecs=rvecs,
                           tvecs=tvecs, per_view=per_view, message=f"imported from OpenCV FileStorage YAML {where}")
