"""Bad input for ``gen semireal``: a pose behind the camera or outside the image, a missing
model, an RGB frame of another size than the camera says. Each is refused (exit 2, one line
naming the frame and object), and no split.json or frame is left that a later run would trust."""
from __future__ import annotations

import json
import shutil

import pytest
from conftest import assert_nothing_trusted, cli_error

from gen import cli as gen_cli


@pytest.fixture(scope="module")
def lmo_scene(shared_data):
    return shared_data / "lmo" / "test" / "000002"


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
    out = tmp_path / "out"
    cli_error(capsys, gen_cli.main, ["semireal", "--scene", scene, "--models", models, "--out", out,
                                     "--split", "all"], "gen semireal", *want, progress="gen semireal")
    assert_nothing_trusted(tmp_path)
    assert not (out / "split.json").exists()
    cams = out / "test" / "000002" / "scene_camera.json"
    assert not cams.exists() or json.loads(cams.read_text()) == {}     # no frame listed
