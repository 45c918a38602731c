"""EXR/PNG I/O."""
import numpy as np
import pytest

import thinlens as tl
from thinlens.imageio import linear_to_srgb, read_metadata, srgb_to_linear, write_png


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_exr_round_trip_keeps_pixels_and_metadata(tmp_path, channels):
    rng = np.random.default_rng(0)
    img = rng.random((7, 5, channels)).astype(np.float32) * 10
    meta = dict(focus_dist=3.25, defocus_angle=1.5, spp=2048, seed=7, aperture="concentric")
    p = tl.write_exr(tmp_path / "a.exr", img, meta)
    back = tl.read_image(p)
    want = img[..., :3] if channels == 4 else img
    assert back.dtype == np.float32 and np.array_equal(back, want)
    got = read_metadata(p)
    assert got["focus_dist"] == 3.25 and got["defocus_angle"] == 1.5 and got["spp"] == 2048
    assert got["seed"] == 7 and got["aperture"] == "concentric" and got["version"] == tl.__version__
    assert list(tmp_path.iterdir()) == [p]  # no temporary file left behind


def test_write_exr_rejects_bad_shape_and_leaves_no_file(tmp_path):
    with pytest.raises(ValueError, match="shape"):
        tl.write_exr(tmp_path / "b.exr", np.zeros((4, 4, 2), np.float32))
    assert list(tmp_path.iterdir()) == []


def test_png_is_decoded_from_srgb(tmp_path):
    lin = np.linspace(0, 1, 30, dtype=np.float32).reshape(5, 6, 1).repeat(3, -1)
    p = write_png(tmp_path / "a.png", lin)
    back = tl.read_image(p)
    assert back.shape == (5, 6, 3)
    assert np.abs(back - lin).max() < 0.02  # 8-bit quantisation in sRGB space
    x = np.linspace(0, 1, 101)
    assert np.allclose(srgb_to_linear(linear_to_srgb(x)), x, atol=1e-12)


def test_unreadable_images_raise_value_error(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        tl.read_image(tmp_path / "none.exr")
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an exr")
    with pytest.raises(ValueError, match="bad.exr"):
        tl.read_image(bad)
    other = tmp_path / "x.tiff"
    other.write_bytes(b"II*\0")
    with pytest.raises(ValueError, match="extension"):
        tl.read_image(other)
