import numpy as np
import OpenEXR
import pytest

from gen.formats.exr import ExrError, read_exr, write_exr
from gen.formats.viewfile import read_view, write_view


def _channels(rng, h=37, w=53):
    ch = {"R": rng.random((h, w)).astype(np.float16), "xyz.X": rng.normal(size=(h, w)).astype(np.float32),
          "m": rng.integers(0, 3, (h, w)).astype(np.uint32)}
    ch["xyz.X"][:10] = np.nan
    return ch


@pytest.mark.parametrize("comp", ["ZIP", "NONE"])
def test_written_exr_reads_bit_exact_in_openexr_and_ours(tmp_path, comp):
    ch = _channels(np.random.default_rng(0))
    f = tmp_path / "a.exr"
    write_exr(f, ch, (640, 480), (100, 200), compression=comp, strings={"note": "hello"})
    ex = OpenEXR.File(str(f), separate_channels=True)
    assert [list(a) for a in ex.header()["dataWindow"]] == [[100, 200], [152, 236]]
    assert ex.header()["note"] == "hello"
    for k, v in ch.items():
        got = ex.channels()[k].pixels
        assert got.dtype == v.dtype
        assert got.tobytes() == v.tobytes()
    hdr, ours = read_exr(f)
    assert hdr["dataWindow"] == (100, 200, 152, 236)
    for k, v in ch.items():
        assert ours[k].tobytes() == v.tobytes()


@pytest.mark.parametrize("comp", ["ZIP_COMPRESSION", "ZIPS_COMPRESSION", "RLE_COMPRESSION", "NO_COMPRESSION"])
def test_reads_files_written_by_openexr(tmp_path, comp):
    ch = _channels(np.random.default_rng(1))
    f = OpenEXR.File({"compression": getattr(OpenEXR, comp), "type": OpenEXR.scanlineimage}, dict(ch))
    f.write(str(tmp_path / "b.exr"))
    _, ours = read_exr(tmp_path / "b.exr")
    for k, v in ch.items():
        assert ours[k].tobytes() == v.tobytes()


def test_truncated_and_foreign_files_are_refused(tmp_path):
    f = tmp_path / "a.exr"
    write_exr(f, _channels(np.random.default_rng(2)), (640, 480))
    data = f.read_bytes()
    (tmp_path / "t.exr").write_bytes(data[: len(data) // 2])
    with pytest.raises(ExrError, match="truncated"):
        read_exr(tmp_path / "t.exr")
    (tmp_path / "x.exr").write_bytes(b"not an exr at all")
    with pytest.raises(ExrError, match="not an OpenEXR file"):
        read_exr(tmp_path / "x.exr")


def test_write_refuses_bad_channels(tmp_path):
    with pytest.raises(ExrError, match="dtype float64"):
        write_exr(tmp_path / "a.exr", {"Z": np.zeros((2, 2))}, (4, 4))
    with pytest.raises(ExrError, match="has shape"):
        write_exr(tmp_path / "a.exr", {"Z": np.zeros((2, 2), np.float32), "Y": np.zeros((3, 2), np.float32)}, (4, 4))
    assert not list(tmp_path.iterdir())  # nothing half-written


def _raw_layers(rng, h=20, w=30):
    a = np.zeros((h, w), np.float32)
    a[5:15, 8:25] = 1
    return {"rgba": np.dstack([rng.random((h, w, 3)).astype(np.float32), a]),
            "z": np.where(a > 0, rng.uniform(700, 900, (h, w)), 0).astype(np.float32),
            "xyz": rng.normal(size=(h, w, 3)).astype(np.float32) * 50}


def test_view_file_round_trip_and_tight_window(tmp_path):
    raw = _raw_layers(np.random.default_rng(3))
    info = write_view(tmp_path / "v.exr", raw, (200, 100), (640, 480), 7)
    assert info["box"] == [208, 105, 224, 114]
    v = read_view(tmp_path / "v.exr")
    assert v["depth"].shape == (480, 640) and v["rgb"].shape == (480, 640, 3)
    m = raw["rgba"][..., 3] > 0
    np.testing.assert_array_equal(v["depth"][100:120, 200:230][m], raw["z"][m])  # float32 exact
    np.testing.assert_array_equal(v["xyz"][100:120, 200:230][m], raw["xyz"][m])
    assert np.isnan(v["xyz"][~v["mask"]]).all() and (v["depth"][~v["mask"]] == 0).all()
    np.testing.assert_array_equal(v["mask"], v["depth"] > 0)


def test_view_missing_channel_is_named(tmp_path):
    raw = _raw_layers(np.random.default_rng(4))
    write_view(tmp_path / "v.exr", raw, (0, 0), (640, 480), 0)
    _, ch = read_exr(tmp_path / "v.exr")
    del ch["xyz.Y"]
    write_exr(tmp_path / "bad.exr", ch, (640, 480), strings={"patchvote.format": "views-exr/1"})
    with pytest.raises(ExrError, match=r"missing channel 'xyz.Y'"):
        read_view(tmp_path / "bad.exr")
    write_exr(tmp_path / "foreign.exr", ch, (640, 480))
    with pytest.raises(ExrError, match="not a patchvote view file"):
        read_view(tmp_path / "foreign.exr")
