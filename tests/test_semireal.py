"""``gen semireal``: real RGB frames with ground-truth poses completed into BOP scenes (LM-O
scene 2 of ``../shared/data``): the split rule, the plane under the objects, masks against the
rendered silhouettes, object coordinates, resuming. The refusals: tests/bad_input/test_bad_semireal.py."""
from __future__ import annotations

import json

import numpy as np
import pytest
from gen import semireal
from gen.errors import InputError
from gen.formats.bopscene import BopScene


def test_the_split_is_two_contiguous_halves():
    ids = [7, 3, 11, 5, 9]
    assert semireal.split_ids(ids, "train") == [3, 5, 7]
    assert semireal.split_ids(ids, "eval") == [9, 11]
    assert semireal.split_ids(ids, "all") == [3, 5, 7, 9, 11]
    with pytest.raises(InputError, match="split 'test'"):
        semireal.split_ids(ids, "test")


@pytest.fixture(scope="module")
def lmo_scene(shared_data):
    return shared_data / "lmo" / "test" / "000002"


@pytest.mark.slow
def test_semireal_frames_are_full_bop_frames_and_resume(lmo_scene, shared_data, tmp_path):
    """Two eval frames: the real RGB unchanged, depth on the objects within the sensor's noise of
    their rendered surface and the table under them, visib_fract in [0, 1], the masks inside the
    silhouettes and px_count_all the whole silhouette's, as the dataset's own gt info; a second run
    does nothing more and ends with the same files."""
    from gen.formats.png import read_png

    out = tmp_path / "sr"
    logs = []

    class Log:
        def write(self, s):
            logs.append(s)

        def flush(self):
            pass

    d = semireal.main({"split": "eval", "frames": 2}, lmo_scene, shared_data / "lmo" / "models", out, log=Log())
    ids = semireal.split_ids(json.loads((lmo_scene / "scene_gt.json").read_text()), "eval")[:2]
    sc = BopScene(d)
    assert sc.image_ids() == ids
    split = json.loads((out / "split.json").read_text())
    assert split["split"] == "eval" and split["image_ids"] == ids
    bop_info = json.loads((lmo_scene / "scene_gt_info.json").read_text())
    for im in ids:
        f = sc.frame(im)
        assert np.array_equal(f["rgb"], read_png(lmo_scene / "rgb" / f"{im:06d}.png")[..., :3])
        assert (f["depth"] > 0).mean() > 0.5                       # objects and table
        infos = json.loads((d / "scene_gt_info.json").read_text())[str(im)]
        for j, inf in enumerate(infos):
            full = read_png(d / "mask" / f"{im:06d}_{j:06d}.png") > 0
            vis = read_png(d / "mask_visib" / f"{im:06d}_{j:06d}.png") > 0
            assert 0 <= inf["visib_fract"] <= 1 and not (vis & ~full).any()
            # the whole silhouette, the image's cut included (mask/ holds the part inside the image), as
            # bop_toolkit's calc_gt_info counts it: within 1.5 % of the dataset's own count
            assert inf["px_count_all"] >= int(full.sum()) > 0
            assert inf["px_count_all"] == pytest.approx(bop_info[str(im)][j]["px_count_all"], rel=0.015)
        # the object coordinates put back at the GT pose land on the measured depth (sensor noise: mm)
        from gen.formats.bopwrite import read_xyz
        xyz, inst = read_xyz(d / "xyz" / f"{im:06d}.exr")
        err = np.concatenate([np.abs((xyz[inst == j + 1] @ e["R"].T + e["t"])[:, 2] - f["depth"][inst == j + 1])
                              for j, e in enumerate(sc.gt[im])])
        assert np.median(err) < 3.0      # pooled: at the objects' edges the sensor model moves depth sideways
    assert (out / "models" / "models_info.json").is_file()
    assert any("table spread" in s for s in logs)
    before = {p.name: p.read_bytes() for p in (d / "depth").iterdir()}
    semireal.main({"split": "eval", "frames": 2}, lmo_scene, shared_data / "lmo" / "models", out, log=Log())
    assert {p.name: p.read_bytes() for p in (d / "depth").iterdir()} == before
