"""The camera's image pipeline after the linear render: colour mosaic, demosaic, JPEG.

A grey sensor (``sensor.bayer`` unset) is :func:`renderer.noise.simulate`. A
colour sensor (``sensor.bayer = "RGGB"`` etc.) does what a camera's ISP does:

1. Mosaic: pixel ``(u, v)`` sees one channel ``c`` of the RGB render (the
   colour of the 2 x 2 tile at ``(u mod 2, v mod 2)``, row by row from pixel
   (0, 0)) times ``channel_response[c]``. The board and the lights are
   achromatic, so one RGB render holds every channel's exact signal: the
   mosaic costs no extra render.
2. Exposure, shot and read noise per pixel in electrons (:func:`renderer.noise.expose`),
   then a :data:`RAW_BITS`-bit linear raw.
3. OpenCV's demosaic (``cv2.cvtColor``, ``COLOR_Bayer<pattern>2BGR`` with
   ``_VNG`` or ``_EA``). OpenCV's VNG takes 8-bit input only: for ``vng`` the
   raw's top 8 bits are demosaiced, as a pipeline built on OpenCV's VNG must.
4. White balance (divide by ``channel_response``: grey stays grey), sRGB,
   quantised to ``sensor.bits``: an RGB image, stored in colour; readers
   convert it to grey (``cv2.COLOR_BGR2GRAY``), as a user's code would.

With ``sensor.jpeg_quality`` the stored file is a JPEG (OpenCV's encoder:
libjpeg's standard IJG tables scaled to that quality, baseline, 4:2:0 chroma
for colour), ``images/<view>.jpg``; else a PNG.
"""

from __future__ import annotations

import numpy as np

from renderer import noise

#: Bits of the raw (a typical sensor's ADC), held in uint16 for OpenCV's demosaic.
RAW_BITS = 12
#: cv2.cvtColor code suffix of each demosaic method.
_DEMOSAIC_SUFFIX = {"bilinear": "", "vng": "_VNG", "ea": "_EA"}
_CHANNEL = {"R": 0, "G": 1, "B": 2}


def channel_index(pattern: str, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) int array: the channel (0 R, 1 G, 2 B) each pixel of a ``pattern`` mosaic sees."""
    h, w = shape
    tile = np.array([[_CHANNEL[pattern[0]], _CHANNEL[pattern[1]]], [_CHANNEL[pattern[2]], _CHANNEL[pattern[3]]]])
    return np.tile(tile, ((h + 1) // 2, (w + 1) // 2))[:h, :w]


def mosaic(linear: np.ndarray, pattern: str, response) -> np.ndarray:
    """The radiance each mosaic pixel records: its channel of the render times that channel's response.

    Parameters
    ----------
    linear : (H, W, 3) or (H, W) ndarray
        Linear RGB render (a grey render stands for all three channels).
    pattern : str
        One of :data:`scenes.spec.BAYER_PATTERNS`.
    response : (3,) sequence of float
        R, G, B response.

    Returns
    -------
    (H, W) float64 ndarray
    """
    linear = np.asarray(linear, dtype=np.float64)
    if linear.ndim == 2:
        linear = linear[:, :, None].repeat(3, axis=2)
    ch = channel_index(pattern, linear.shape[:2])
    per_pixel = np.take_along_axis(linear, ch[:, :, None], axis=2)[:, :, 0]
    return per_pixel * np.asarray(response, dtype=np.float64)[ch]


def demosaic(raw: np.ndarray, pattern: str, method: str) -> np.ndarray:
    """OpenCV's demosaic of a :data:`RAW_BITS`-bit raw -> (H, W, 3) linear RGB in [0, 1] (float64)."""
    import cv2

    full = (1 << RAW_BITS) - 1
    if method == "vng":  # OpenCV's VNG is 8-bit only
        shift = RAW_BITS - 8
        src, scale = (raw >> shift).astype(np.uint8), 255.0
    else:
        src, scale = raw.astype(np.uint16), float(full)
    code = getattr(cv2, f"COLOR_Bayer{pattern}2BGR{_DEMOSAIC_SUFFIX[method]}")
    bgr = cv2.cvtColor(np.ascontiguousarray(src), code)
    return bgr[:, :, ::-1].astype(np.float64) / scale


def simulate_colour(linear: np.ndarray, sensor, rng: np.random.Generator | None) -> np.ndarray:
    """The RGB image a colour camera stores (steps 1-4 above).

    Returns
    -------
    (H, W, 3) uint8 or uint16 ndarray, RGB
    """
    response = np.asarray(sensor.channel_response, dtype=np.float64)
    y = noise.expose(mosaic(linear, sensor.bayer, response), sensor, rng)
    raw = np.rint(y * ((1 << RAW_BITS) - 1)).astype(np.uint16)
    rgb = demosaic(raw, sensor.bayer, sensor.demosaic) / response
    return noise.encode_srgb(rgb, int(sensor.bits))


def simulate_view(linear: np.ndarray, sensor, rng: np.random.Generator | None) -> np.ndarray:
    """The stored image of a view: grey (:func:`renderer.noise.simulate`) or colour (:func:`simulate_colour`)."""
    if getattr(sensor, "bayer", None):
        return simulate_colour(linear, sensor, rng)
    return noise.simulate(linear, sensor, rng)


def jpeg_bytes(image: np.ndarray, quality: int) -> bytes:
    """Baseline JPEG bytes of a uint8 image ((H, W) grey or (H, W, 3) RGB) at IJG ``quality`` (1..100)."""
    import cv2

    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise ValueError(f"a JPEG holds 8-bit images, got {a.dtype}")
    if a.ndim == 3:
        a = a[:, :, ::-1]  # OpenCV stores BGR
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality), cv2.IMWRITE_JPEG_OPTIMIZE, 0, cv2.IMWRITE_JPEG_PROGRESSIVE, 0]
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(a), params)
    if not ok:
        raise RuntimeError("OpenCV could not encode the JPEG")
    return buf.tobytes()


def encode_view(image: np.ndarray, sensor) -> tuple[str, bytes]:
    """``(suffix, bytes)`` of the stored file: ``.jpg`` with ``sensor.jpeg_quality``, else ``.png``."""
    from renderer.writers import png_bytes  # noqa: PLC0415

    quality = getattr(sensor, "jpeg_quality", None)
    if quality is not None:
        return ".jpg", jpeg_bytes(image, quality)
    return ".png", png_bytes(image)
