"""The training-patch pool, the training noise and the shipped default weights."""
import json

import numpy as np
import pytest

from codebook import pool
from codebook.descriptors import DEFAULT_WEIGHTS, load_descriptor
from codebook.augment import add_noise
from gen.formats.bopwrite import SceneWriter

K = np.array([[500.0, 0, 79.5], [0, 500.0, 59.5], [0, 0, 1]])


def _scene(d, frames=3):
    rng = np.random.default_rng(0)
    with SceneWriter(d, K, 160, 120) as w:
        for _ in range(frames):
            rgb = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
            depth = np.full((120, 160), 800.0, np.float32)
            depth[:, :20] = 0  # no depth on the left
            mask = np.zeros((120, 160), bool)
            mask[40:80, 60:100] = True
            depth[mask] = 700.0
            inst = mask.astype(np.int32)
            w.add_frame(rgb, depth, [{"obj_id": 1, "R": np.eye(3), "t": [0, 0, 700.0], "mask": mask}], inst)
    return d


def test_pool_cuts_patches_from_scenes(tmp_path):
    s = _scene(tmp_path / "ds" / "test" / "000000")
    out = pool.main({"patches_per_frame": 200, "object_share": 0.5}, [tmp_path / "ds"], tmp_path / "p.npy")
    x = np.load(out)
    assert x.shape == (600, 4, 32, 32) and x.dtype == np.float32
    assert x.min() >= -1 and x.max() <= 1
    rec = json.loads((tmp_path / "p.json").read_text())
    assert rec["frames"] == 3 and rec["patches"] == 600 and rec["inputs"] == [str((tmp_path / "ds").resolve())]
    # depth is de-meaned by the centre depth (patches at depth edges excepted)
    centre_depth = x[:, 3, 15:17, 15:17].mean((1, 2))
    assert (abs(centre_depth) < 0.05).mean() > 0.8
    # up to date: a second call skips; other settings are refused
    assert pool.main({"patches_per_frame": 200, "object_share": 0.5}, [tmp_path / "ds"], out) == out
    with pytest.raises(FileExistsError, match="other inputs or settings"):
        pool.main({"patches_per_frame": 100}, [s], out)


def test_centres_have_depth_and_the_object_share():
    rng = np.random.default_rng(1)
    depth = np.full((100, 100), 800.0, np.float32)
    depth[:, :30] = 0
    obj = np.zeros((100, 100), bool)
    obj[10:20, 50:60] = True  # 1.4 % of the valid pixels
    c = pool.sample_centres(depth, obj, 2000, 0.5, rng)
    assert len(c) == 2000 and (depth[c[:, 1], c[:, 0]] > 0).all()
    assert 0.48 < obj[c[:, 1], c[:, 0]].mean() < 0.55


def test_pool_refuses_folders_without_frames(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no usable RGB-D frames"):
        pool.main({}, [tmp_path / "empty"], tmp_path / "p.npy")
    with pytest.raises(ValueError, match="unknown pool setting"):
        pool.main({"patches": 3}, [tmp_path / "empty"], tmp_path / "p.npy")


def test_training_noise_is_sensor_like():
    rng = np.random.default_rng(0)
    x = np.zeros((64, 4, 32, 32), np.float32)
    y = add_noise(x, rng, {"color_sigma": 0.02, "depth_sigma": 0.05, "holes": 0.01})
    assert y[:, :3].std() == pytest.approx(0.02, rel=0.1)
    holes = y[:, 3] == 1.0
    assert 0.005 < holes.mean() < 0.02
    assert y[:, 3][~holes].std() == pytest.approx(0.05, rel=0.1)
    np.testing.assert_array_equal(add_noise(x, rng, None), x)


def test_default_weights_ship_and_load():
    if not DEFAULT_WEIGHTS.exists():
        pytest.fail(f"{DEFAULT_WEIGHTS} must ship with the repository")
    assert DEFAULT_WEIGHTS.stat().st_size < 10 * 2**20
    m = load_descriptor()
    assert m.feature_dim == 128
    f = m.encode(np.zeros((5, 4, 32, 32), np.float32))
    assert f.shape == (5, 128) and f.dtype == np.float32 and np.isfinite(f).all()
