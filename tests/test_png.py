import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from gen.formats.png import FILTERS, PngError, read_png, write_png


def _images(rng, h=23, w=37):
    yy, xx = np.mgrid[0:h, 0:w]
    smooth = np.stack([xx * 6, yy * 9, xx + yy], -1) + rng.integers(0, 4, (h, w, 3))
    return {
        "gray8": rng.integers(0, 256, (h, w)).astype(np.uint8),
        "rgb8": np.clip(smooth, 0, 255).astype(np.uint8),
        "rgba8": rng.integers(0, 256, (h, w, 4)).astype(np.uint8),
        "ga8": rng.integers(0, 256, (h, w, 2)).astype(np.uint8),
        "depth16": np.where(rng.random((h, w)) < 0.1, 0, 600 + 40 * xx + yy).astype(np.uint16),
        "gray16": rng.integers(0, 65536, (h, w)).astype(np.uint16),
        "rgb16": rng.integers(0, 65536, (h, w, 3)).astype(np.uint16),
    }


@pytest.mark.parametrize("filt", sorted(FILTERS))
def test_round_trip_is_bit_exact_and_pil_agrees(tmp_path, filt):
    for name, img in _images(np.random.default_rng(0)).items():
        f = tmp_path / f"{name}.png"
        write_png(f, img, filter=filt, level=1)
        back = read_png(f)
        assert back.dtype == img.dtype and back.shape == img.shape, name
        np.testing.assert_array_equal(back, img, err_msg=name)
        with Image.open(f) as im:
            if name in ("depth16", "gray16"):
                assert im.mode in ("I;16", "I;16B", "I")
            if name == "rgb16":
                continue  # PIL reduces 16-bit RGB to 8 bits
            np.testing.assert_array_equal(np.asarray(im).astype(img.dtype), img, err_msg=name)


def test_reads_pil_written_files(tmp_path):
    imgs = _images(np.random.default_rng(1), 31, 45)
    for name, mode in (("rgb8", "RGB"), ("gray8", "L"), ("rgba8", "RGBA"), ("depth16", "I;16"), ("gray16", "I;16")):
        img = imgs[name]
        f = tmp_path / f"pil_{name}.png"
        Image.fromarray(img, mode=mode if mode != "I;16" else None).save(f)
        back = read_png(f)
        assert back.dtype == img.dtype, name
        np.testing.assert_array_equal(back, img, err_msg=name)
    # PIL's optimiser picks per-row filters, including average and Paeth
    f = tmp_path / "opt.png"
    Image.fromarray(imgs["rgb8"]).save(f, optimize=True)
    np.testing.assert_array_equal(read_png(f), imgs["rgb8"])


def test_each_row_may_use_another_filter(tmp_path):
    # hand-made file: rows cycle through filter types 0..4 (what encoders with adaptive filtering do)
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (10, 7, 3)).astype(np.uint8)
    from gen.formats.png import _chunk, _encode, SIGNATURE
    raw = img.reshape(10, -1)
    rows = [_encode(raw, 3, t)[r] for r, t in zip(range(10), [0, 1, 2, 3, 4, 4, 3, 2, 1, 0])]
    data = (SIGNATURE + _chunk(b"IHDR", struct.pack(">IIBBBBB", 7, 10, 8, 2, 0, 0, 0))
            + _chunk(b"IDAT", zlib.compress(np.concatenate(rows).tobytes())) + _chunk(b"IEND", b""))
    (tmp_path / "mix.png").write_bytes(data)
    np.testing.assert_array_equal(read_png(tmp_path / "mix.png"), img)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "mix.png")), img)


def test_refusals_name_the_file(tmp_path):
    with pytest.raises(PngError, match="uint8 or uint16"):
        write_png(tmp_path / "a.png", np.zeros((4, 4), np.float32))
    with pytest.raises(PngError, match="shape"):
        write_png(tmp_path / "a.png", np.zeros((4, 4, 5), np.uint8))
    (tmp_path / "x.png").write_bytes(b"GIF89a")
    with pytest.raises(PngError, match=r"x\.png: not a PNG"):
        read_png(tmp_path / "x.png")
    Image.fromarray(np.zeros((8, 8), np.uint8)).convert("P").save(tmp_path / "p.png")
    with pytest.raises(PngError, match=r"p\.png: palette"):
        read_png(tmp_path / "p.png")
    from gen.formats.png import _chunk, SIGNATURE
    ihdr = struct.pack(">IIBBBBB", 8, 8, 8, 0, 0, 0, 1)  # Adam7
    (tmp_path / "i.png").write_bytes(SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(b"\0" * 80))
                                     + _chunk(b"IEND", b""))
    with pytest.raises(PngError, match=r"i\.png: interlaced"):
        read_png(tmp_path / "i.png")
    Image.fromarray(np.zeros((8, 8), bool)).save(tmp_path / "b.png")
    with pytest.raises(PngError, match="bit depth 1"):
        read_png(tmp_path / "b.png")
    write_png(tmp_path / "t.png", np.zeros((8, 8), np.uint8))
    data = (tmp_path / "t.png").read_bytes()
    (tmp_path / "t2.png").write_bytes(data[: len(data) - 20])
    with pytest.raises(PngError, match="truncated|CRC"):
        read_png(tmp_path / "t2.png")
    bad = bytearray(data)
    bad[30] ^= 0xFF
    (tmp_path / "c.png").write_bytes(bytes(bad))
    with pytest.raises(PngError, match="CRC"):
        read_png(tmp_path / "c.png")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]  # atomic writes leave no temp
