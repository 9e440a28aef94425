"""The JPEG quality of a file, read from its quantization tables.

Method: parse the DQT markers (ITU-T T.81 B.2.4.1) up to the first SOS and
take the luminance table (id 0, stored in zig-zag order). libjpeg
(``jpeg_quality_scaling``) makes it from the Annex K luminance table ``T`` as
``clamp((T * s + 50) // 100, 1, 255)`` with ``s = 5000 / q`` below 50 and
``200 - 2 q`` from 50 on. The quality is the ``q`` in 1..100 whose table
matches best; ``mismatch`` is its mean absolute difference (0: an IJG table).
"""

from __future__ import annotations

import numpy as np

#: ITU-T T.81 Annex K.1, luminance, natural (row-major) order.
ANNEX_K_LUMA = np.array([
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55,
    14, 13, 16, 24, 40, 57, 69, 56, 14, 17, 22, 29, 51, 87, 80, 62,
    18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92,
    49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99], dtype=np.int64)

#: ZIGZAG[k] = natural index of the k-th coefficient in zig-zag order.
ZIGZAG = np.array([
    0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20, 13, 6, 7, 14,
    21, 28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59, 52, 45, 38, 31, 39, 46, 53, 60,
    61, 54, 47, 55, 62, 63], dtype=np.int64)


def luminance_table(data: bytes) -> np.ndarray | None:
    """The (64,) luminance quantization table of a JPEG file, natural order; None when it has none (not a JPEG)."""
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        length = int.from_bytes(data[i + 2:i + 4], "big")
        if marker == 0xDA or length < 2:  # start of scan: no tables after it that matter
            return None
        if marker == 0xDB:
            j, end = i + 4, i + 2 + length
            while j < end:
                precision, table_id = data[j] >> 4, data[j] & 15
                n = 128 if precision else 64
                raw = data[j + 1:j + 1 + n]
                if len(raw) < n:
                    return None
                values = np.frombuffer(raw, dtype=">u2" if precision else np.uint8).astype(np.int64)
                if table_id == 0:
                    table = np.empty(64, dtype=np.int64)
                    table[ZIGZAG] = values
                    return table
                j += 1 + n
        i += 2 + length
    return None


def ijg_table(quality: int) -> np.ndarray:
    """libjpeg's luminance table at ``quality`` (1..100), natural order."""
    q = int(quality)
    scale = 5000 // q if q < 50 else 200 - 2 * q
    return np.clip((ANNEX_K_LUMA * scale + 50) // 100, 1, 255)


def jpeg_quality(data: bytes) -> tuple[int, float] | None:
    """``(quality, mismatch)`` of a JPEG file's bytes, or None for a file that is not a JPEG with a luminance table."""
    table = luminance_table(data)
    if table is None:
        return None
    errors = [float(np.mean(np.abs(ijg_table(q) - table))) for q in range(1, 101)]
    best = int(np.argmin(errors))
    return best + 1, errors[best]
