"""``gen semireal``: real RGB frames with ground-truth poses completed into BOP scenes (LM-O
scene 2 of ``../shared/data``): the split rule, the plane under the objects, masks against the
rendered silhouettes, resuming, and the refusals (a pose behind the camera or outside the image,
a missing model, an RGB frame of another size than the camera says)."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from bad_input.conftest import cli_error

from gen import cli as gen_cli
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
    their rendered surface and the table under them, visib_fract in [0, 1] and the masks inside
    the silhouettes; a second run does nothing more and ends with the same files."""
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
    for im in ids:
        f = sc.frame(im)
        assert np.array_equal(f["rgb"], read_png(lmo_scene / "rgb" / f"{im:06d}.png")[..., :3])
        assert (f["depth"] > 0).mean() > 0.5                       # objects and table
        infos = json.loads((d / "scene_gt_info.json").read_text())[str(im)]
        for j, inf in enumerate(infos):
            full = read_png(d / "mask" / f"{im:06d}_{j:06d}.png") > 0
            vis = read_png(d / "mask_visib" / f"{im:06d}_{j:06d}.png") > 0
            assert 0 <= inf["visib_fract"] <= 1 and not (vis & ~full).any()
            assert inf["px_count_all"] == int(full.sum()) > 0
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


def _copy_scene(src, dst, frames=1, edit=None):
    dst.mkdir(parents=True)
    gt = json.loads((src / "scene_gt.json").read_text())
    cam = json.loads((src / "scene_camera.json").read_text())
    keep = sorted(gt, key=int)[-frames:]                    # eval frames
    gt = {k: gt[k] for k in keep}
    if edit:
        edit(gt)
    (dst / "scene_gt.json").write_text(json.dumps(gt))
    (dst / "scene_camera.json").write_text(json.dumps({k: cam[k] for k in keep}))
    (dst / "rgb").mkdir()
    for k in keep:
        shutil.copyfile(src / "rgb" / f"{int(k):06d}.png", dst / "rgb" / f"{int(k):06d}.png")
    return keep


@pytest.mark.parametrize("case", ["behind", "outside", "model", "size"])
def test_bad_semireal_input_is_refused_naming_frame_and_object(case, lmo_scene, shared_data, tmp_path, capsys):
    scene = tmp_path / "src" / "000002"
    models = shared_data / "lmo" / "models"

    def edit(gt):
        e = next(iter(gt.values()))[0]
        if case == "behind":
            e["cam_t_m2c"] = [0.0, 0.0, -500.0]
        if case == "outside":
            e["cam_t_m2c"] = [5000.0, 0.0, 800.0]

    keep = _copy_scene(lmo_scene, scene, edit=edit)
    shutil.copyfile(lmo_scene.parents[1] / "camera.json", scene.parents[0] / "camera.json")   # the camera: 640x480
    im = int(keep[0])
    oid = json.loads((scene / "scene_gt.json").read_text())[keep[0]][0]["obj_id"]
    if case == "model":
        models = tmp_path / "models"
        models.mkdir()
        for p in (shared_data / "lmo" / "models").glob("*.ply"):
            if p.name != f"obj_{oid:06d}.ply":
                (models / p.name).symlink_to(p)
    if case == "size":
        from gen.formats.png import read_png, write_png
        p = scene / "rgb" / f"{im:06d}.png"
        write_png(p, read_png(p)[:400])
    want = {"behind": (f"image {im}", f"object {oid}", "behind the camera"),
            "outside": (f"image {im}", f"object {oid}", "outside the image"),
            "model": (f"object {oid}", f"obj_{oid:06d}.ply"),
            "size": (f"{im:06d}.png", "640x400", "640x480")}[case]
    cli_error(capsys, gen_cli.main, ["semireal", "--scene", scene, "--models", models, "--out", tmp_path / "out",
                                     "--split", "all"], "gen semireal", *want, progress="gen semireal")
