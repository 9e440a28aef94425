"""The observed images, as a user has them: files decoded to linear intensities.

:func:`read_image` reads a file as stored (the one image reader: detection and
the photometric calibrator use it). An 8- or 16-bit image (PNG, TIFF, JPEG, ...) is taken as sRGB-encoded
(``renderer.noise.encode_srgb`` writes them so, and most cameras do) and
decoded with the sRGB curve; a float image (EXR, float TIFF) is taken as
linear. Colour images are reduced to grey with OpenCV's weights. The result is
a fraction of the encoding's full scale, ``y`` in [0, 1] for integer images.

Nothing here reads a dataset's ``.exr`` (the noise-free render) or its ground
truth: the calibrator sees only what a camera would give.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from calib.errors import PhotometricError
from scenes.errors import InputError


#: Codes from either end of an integer encoding within which a pixel counts as clipped (:meth:`LinearImage.clipped`):
#: an 8-bit JPEG's ringing spreads a clipped white over 254 and 255.
CLIP_CODES = 1.5


@dataclasses.dataclass(frozen=True)
class LinearImage:
    """One decoded image.

    Attributes
    ----------
    y : (H, W) float64 ndarray
        Linear intensity, fraction of full scale.
    bits : int or None
        Bits of the stored integer codes (8, 16), None for a float image.
    srgb : bool
        Whether the codes were sRGB-encoded (and decoded here).
    """

    y: np.ndarray
    bits: int | None
    srgb: bool

    def quantisation_variance(self) -> np.ndarray | float:
        """(H, W) variance (linear units^2) of the rounding to integer codes: ``(dy/dcode)^2 / 12``.

        Zero for float images. For sRGB codes the step in ``y`` depends on the
        level (fine in the darks, coarse in the lights), so this is an image.
        """
        if self.bits is None:
            return 0.0
        step = 1.0 / float((1 << self.bits) - 1)
        if not self.srgb:
            return step * step / 12.0
        s = srgb_encode(self.y)
        return (srgb_decode_slope(s) * step) ** 2 / 12.0


    def clipped(self, codes: float = CLIP_CODES) -> np.ndarray | bool:
        """(H, W) bool: pixels within ``codes`` codes of the encoding's ends (0 or full scale), False for float images.

        Such a pixel was clipped by the sensor or the encoder (a saturated white, a black under the
        offset): its value bounds the light but does not measure it, so a fit to intensities leaves it out.
        """
        if self.bits is None:
            return False
        full = float((1 << self.bits) - 1)
        c = (srgb_encode(self.y) if self.srgb else np.clip(self.y, 0.0, 1.0)) * full
        return (c <= float(codes)) | (c >= full - float(codes))


def srgb_decode(s: np.ndarray) -> np.ndarray:
    """sRGB code fraction in [0, 1] -> linear (IEC 61966-2-1, as ``colour.cctf_decoding``)."""
    s = np.asarray(s, dtype=np.float64)
    return np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4)


def srgb_encode(y: np.ndarray) -> np.ndarray:
    """Linear in [0, 1] -> sRGB code fraction (the inverse of :func:`srgb_decode`)."""
    y = np.clip(np.asarray(y, dtype=np.float64), 0.0, 1.0)
    return np.where(y <= 0.0031308, 12.92 * y, 1.055 * y ** (1.0 / 2.4) - 0.055)


def srgb_decode_slope(s: np.ndarray) -> np.ndarray:
    """``d srgb_decode / d s`` at code fraction ``s``."""
    s = np.asarray(s, dtype=np.float64)
    return np.where(s <= 0.04045, 1.0 / 12.92, 2.4 / 1.055 * ((s + 0.055) / 1.055) ** 1.4)


def decode(image: np.ndarray, where: str = "image") -> LinearImage:
    """A stored image (as ``cv2.imread(..., IMREAD_UNCHANGED)`` gives it) -> :class:`LinearImage`."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3 and img.shape[2] == 3:
        w = np.array([0.114, 0.587, 0.299])  # OpenCV's BGR -> grey weights (on the codes, as cvtColor)
        grey = img.astype(np.float64) @ w
    elif img.ndim == 2:
        grey = img.astype(np.float64)
    else:
        raise PhotometricError(f"{where}: expected a grey or colour image, got shape {list(img.shape)}")
    if img.dtype == np.uint8 or img.dtype == np.uint16:
        bits = 8 if img.dtype == np.uint8 else 16
        return LinearImage(srgb_decode(grey / float((1 << bits) - 1)), bits, True)
    if np.issubdtype(img.dtype, np.floating):
        if not np.all(np.isfinite(grey)):
            raise PhotometricError(f"{where}: the image has non-finite pixels")
        return LinearImage(grey, None, False)
    raise PhotometricError(f"{where}: unsupported pixel type {img.dtype} (use 8/16-bit integers or floats)")


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as stored (8/16 bit, gray or BGR); an unreadable file raises naming it."""
    import cv2  # noqa: PLC0415 (measured cost: OpenCV takes ~0.4 s to import; only where it runs)

    path = Path(path)
    if not path.is_file():
        raise InputError(f"image not found: {path}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise InputError(f"{path}: cannot read the image (not an image file OpenCV can decode, or corrupt)")
    return img


def read_linear(path: str | os.PathLike) -> LinearImage:
    """Read and decode an image file; errors name the file."""
    path = Path(path)
    return decode(read_image(path), where=str(path))
