"""[sensor] bayer / demosaic / jpeg_quality: the colour mosaic, OpenCV's demosaic, the JPEG views and their readers."""

from __future__ import annotations

import numpy as np
import pytest

from renderer import noise, pipeline
from scenes.spec import BAYER_PATTERNS, DEMOSAIC_METHODS, SensorSpec

#: libjpeg's standard luminance quantisation table (ITU-T T.81 Annex K.1), natural (row-major) order.
ANNEX_K_LUMA = np.array([
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56,
    14, 17, 22, 29, 51, 87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92,
    49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99])
#: The JPEG zig-zag scan: position k of a DQT table is natural index ZIGZAG[k].
ZIGZAG = np.array([
    0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20, 13, 6, 7, 14,
    21, 28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59, 52, 45, 38, 31, 39, 46, 53,
    60, 61, 54, 47, 55, 62, 63])


def ijg_table(base: np.ndarray, quality: int) -> np.ndarray:
    """libjpeg's jpeg_quality_scaling + jpeg_add_quant_table (baseline: clamped to 1..255)."""
    scale = 5000 // quality if quality < 50 else 200 - 2 * quality
    return np.clip((base * scale + 50) // 100, 1, 255)


def dqt_tables(data: bytes) -> dict[int, np.ndarray]:
    """The 8-bit quantisation tables of a JPEG's DQT segments, by table id, natural order."""
    tables, i = {}, 2
    while i < len(data) - 4:
        assert data[i] == 0xFF, "not at a marker"
        marker, length = data[i + 1], int.from_bytes(data[i + 2:i + 4], "big")
        if marker == 0xDB:
            seg = data[i + 4:i + 2 + length]
            j = 0
            while j < len(seg):
                precision, tid = seg[j] >> 4, seg[j] & 15
                assert precision == 0
                table = np.zeros(64, int)
                table[ZIGZAG] = np.frombuffer(seg[j + 1:j + 65], np.uint8)
                tables[tid] = table
                j += 65
        if marker == 0xDA:
            break
        i += 2 + length
    return tables


@pytest.mark.parametrize("pattern", BAYER_PATTERNS)
@pytest.mark.parametrize("method", DEMOSAIC_METHODS)
def test_mosaic_and_opencv_demosaic_agree_on_the_pattern(pattern, method):
    """A flat colour, mosaicked by our pattern and demosaicked by OpenCV's code of the same name, comes back
    (inside the image, to one 8-bit raw step: VNG works on the raw's top 8 bits): the names mean the same tile."""
    rgb = np.array([0.7, 0.35, 0.15])
    linear = np.broadcast_to(rgb, (24, 32, 3))
    m = pipeline.mosaic(linear, pattern, (1.0, 1.0, 1.0))
    raw = np.rint(m * ((1 << pipeline.RAW_BITS) - 1)).astype(np.uint16)
    out = pipeline.demosaic(raw, pattern, method)[4:-4, 4:-4]
    assert np.abs(out - rgb).max() < 1.5 / 255, (pattern, method, out[0, 0])


def test_channel_response_and_white_balance():
    """Each pixel records its channel times its response; the white-balanced, noise-free colour image of a grey
    render is grey and equals the grey sensor's image to one code (raw and demosaic round-off)."""
    rng = np.random.default_rng(4)
    grey = np.kron(rng.uniform(0.05, 0.85, (6, 8)), np.ones((8, 8)))  # flat 8 x 8 patches
    linear = np.repeat(grey[:, :, None], 3, axis=2)
    response = (0.55, 1.0, 0.7)
    m = pipeline.mosaic(linear, "GRBG", response)
    ch = pipeline.channel_index("GRBG", grey.shape)
    assert ch[0, 0] == 1 and ch[0, 1] == 0 and ch[1, 0] == 2 and ch[1, 1] == 1
    assert np.allclose(m, grey * np.asarray(response)[ch])
    sensor = SensorSpec(noise=False, bayer="GRBG", channel_response=response)
    colour = pipeline.simulate_view(linear, sensor, None)
    mono = noise.simulate(grey, SensorSpec(noise=False), None)
    assert colour.shape == grey.shape + (3,) and colour.dtype == np.uint8
    inner = np.zeros(grey.shape, bool)
    inner[2:-2, 2:-2] = True
    flat = inner & (np.kron(np.ones((6, 8)), np.pad(np.ones((4, 4)), 2)) > 0)  # away from patch edges
    assert np.abs(colour[flat].astype(int) - mono[flat, None].astype(int)).max() <= 1


def test_shot_noise_follows_each_channel_s_signal():
    """With noise, a flat grey patch's R pixels (response 0.55) are noisier after white balance than its G pixels,
    as their fewer electrons say: the variance ratio of the raw fractions is 1 / 0.55 within 10 % (10^4 pixels each:
    the ratio's standard error is ~2 %)."""
    n = 200
    linear = np.full((n, n, 3), 0.5)
    sensor = SensorSpec(read_noise_e=0.0, bayer="RGGB", channel_response=(0.55, 1.0, 0.7))
    y = noise.expose(pipeline.mosaic(linear, sensor.bayer, sensor.channel_response), sensor, np.random.default_rng(2))
    ch = pipeline.channel_index("RGGB", (n, n))
    wb_r, wb_g = y[ch == 0] / 0.55, y[ch == 1]
    assert abs(wb_r.var() / wb_g.var() / (1 / 0.55) - 1) < 0.10


@pytest.mark.parametrize("quality", [1, 30, 75, 100])
@pytest.mark.parametrize("colour", [False, True])
def test_jpeg_uses_the_standard_ijg_tables(quality, colour):
    """The JPEG's luminance table is Annex K's scaled by libjpeg's quality rule, computed here independently."""
    rng = np.random.default_rng(quality)
    image = rng.integers(0, 256, (32, 48, 3) if colour else (32, 48), dtype=np.uint8)
    suffix, data = pipeline.encode_view(image, SensorSpec(jpeg_quality=quality))
    assert suffix == ".jpg" and data[:2] == b"\xff\xd8"
    tables = dqt_tables(data)
    assert np.array_equal(tables[0], ijg_table(ANNEX_K_LUMA, quality))
    assert (1 in tables) == colour  # a chroma table only for colour
    import cv2

    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert decoded.shape == image.shape


def test_a_jpeg_dataset_is_written_detected_and_replaced(variant_llvm, tmp_path):
    """sensor.jpeg_quality: images/<view>.jpg (no .png), bit for bit reproducible, read by detect, and the folder
    is recognised as ours (a second render replaces it); the truth's EXR stays."""
    from calib.detection.detect import detect_dataset
    from renderer.dataset import render_dataset
    from renderer.writers import not_our_dataset
    from scenes.spec import load_spec, parse_spec
    from scenes.truth import view_image_path

    d = load_spec().with_overrides(views=2, size=(640, 480), spp=4).to_dict()
    d["sensor"].update(bayer="BGGR", demosaic="vng", jpeg_quality=80)
    spec = parse_spec(d)
    out = tmp_path / "ds"
    render_dataset(spec, out, progress=False)
    names = sorted(p.name for p in (out / "images").iterdir())
    assert names == ["view_000.exr", "view_000.jpg", "view_001.exr", "view_001.jpg"]
    assert view_image_path(out, "view_000").suffix == ".jpg"
    assert not_our_dataset(out) == ""
    first = (out / "images" / "view_001.jpg").read_bytes()
    render_dataset(spec, out, progress=False)  # replaces our own dataset
    assert (out / "images" / "view_001.jpg").read_bytes() == first
    obs = detect_dataset(out, "sb")
    assert [v.name for v in obs.views] == ["view_000", "view_001"]


def test_a_dataset_with_a_png_and_a_jpg_of_one_view_is_not_ours(tmp_path):
    from renderer.writers import not_our_dataset
    from scenes.spec import load_spec
    from scenes.truth import make_ground_truth, write_ground_truth

    spec = load_spec().with_overrides(views=1)
    (tmp_path / "images").mkdir()
    (tmp_path / "spec.toml").write_text(spec.to_toml())
    write_ground_truth(tmp_path / "ground_truth.json", make_ground_truth(spec))
    (tmp_path / "images" / "view_000.jpg").write_bytes(b"x")
    assert not_our_dataset(tmp_path) == ""
    (tmp_path / "images" / "view_000.png").write_bytes(b"x")
    assert "both" in not_our_dataset(tmp_path)
