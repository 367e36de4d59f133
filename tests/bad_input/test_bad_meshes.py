"""Bad meshes: each broken PLY is refused by the PLY reader, by the Blender renderer's model
loader and by ``gen prepare`` (exit 2, one line naming the file, no prepared model left)."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import (COLORS, FACES, VERTS, ascii_ply, assert_nothing_trusted, binary_ply, cli_error,
                      write)

from gen import cli as gen_cli
from gen import viewplan
from gen.errors import FormatError, ModelError, PatchvoteError
from gen.formats.ply import read_ply
from gen.models import Model, load_model, repair

BAD_PLY = {
    # name: (file content, words the message must hold besides the file name)
    "vertex_count_too_big": (ascii_ply(n_verts=6), "element 'vertex'"),     # face lines would read as vertices
    "vertex_count_too_small": (ascii_ply(n_verts=3), "element 'face'"),
    "face_count_too_big": (ascii_ply(n_faces=6), "ends inside element 'face'"),
    "face_count_too_small": (ascii_ply(n_faces=2), "after the declared elements"),
    "vertex_row_too_long": (ascii_ply(vertex_lines=["0 0 0 255 0 0 7", "60 0 0 0 255 0", "0 60 0 0 0 255",
                                                    "0 0 60 1 1 1"]), "has 7 values, expected 6"),
    "face_row_short": (ascii_ply(face_lines=["3 0 2 1", "3 0 1", "3 0 3 2", "3 1 2 3"]), "not a count"),
    "non_numeric": (ascii_ply(vertex_lines=["0 0 zero 255 0 0", "60 0 0 0 255 0", "0 60 0 0 0 255",
                                            "0 0 60 1 1 1"]), "not a number"),
    "binary_truncated_in_faces": (binary_ply(cut=10), "truncated binary PLY"),
    "binary_truncated_in_vertices": (binary_ply(cut=60), "truncated binary PLY"),
    "binary_count_too_small": (binary_ply(n_faces=3), "bytes after the declared elements"),
    "binary_count_too_big": (binary_ply(n_verts=5), "disagree with the data"),  # faces misread, then refused
    "face_index_too_big": (ascii_ply(faces=np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 9]])),
                           "outside 0..3"),
    "face_index_negative": (ascii_ply(faces=np.array([[0, 2, 1], [0, 1, -1], [0, 3, 2], [1, 2, 3]])),
                            "outside 0..3"),
    "binary_face_index_too_big": (binary_ply(faces=np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 4]])),
                                  "outside 0..3"),
    "colour_above_255": (ascii_ply(colors=np.array([[300, 0, 0], [0, 255, 0], [0, 0, 255], [1, 1, 1]]),
                                   color_type="int"), "outside 0..255"),
    "colour_negative": (ascii_ply(colors=np.array([[-4, 0, 0], [0, 255, 0], [0, 0, 255], [1, 1, 1]]),
                                  color_type="int"), "outside 0..255"),
    "float_colour_above_255": (ascii_ply(colors=np.array([[0.5, 0, 0], [0, 400.0, 0], [0, 0, 1], [1, 1, 1]]),
                                         color_type="float"), "outside 0..255"),
    "colour_nan": (ascii_ply(colors=np.array([[np.nan, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]]),
                             color_type="float"), "NaN"),
    "no_end_header": ("ply\nformat ascii 1.0\nelement vertex 0\n", "end_header"),
    "bad_element_line": (ascii_ply().replace("element face 4", "element face four"), "element NAME COUNT"),
    "unknown_property_type": (ascii_ply().replace("property float z", "property quad z"), "property quad z"),
    "not_a_ply": ("solid cube\nfacet normal 0 0 1\n", "not a PLY"),
}


@pytest.fixture(params=sorted(BAD_PLY))
def bad_ply(request, tmp_path):
    content, words = BAD_PLY[request.param]
    return write(tmp_path / f"in put/{request.param}.ply", content), words


def test_the_valid_mesh_reads(tmp_path):
    """The unbroken inputs the cases start from are accepted (so a refusal below is the break's)."""
    for name, content in (("a.ply", ascii_ply()), ("b.ply", binary_ply())):
        m = read_ply(write(tmp_path / name, content))
        assert np.array_equal(m["faces"], FACES) and np.allclose(m["vertices"], VERTS)
        assert np.allclose(m["colors"] * 255, COLORS, atol=0.5)
        assert viewplan.read_mesh(tmp_path / name)["faces"].shape == (4, 3)


def test_reader_refuses(bad_ply):
    path, words = bad_ply
    with pytest.raises(FormatError) as e:
        read_ply(path)
    assert str(path) in str(e.value) and words in str(e.value)


def test_renderer_loader_refuses(bad_ply):
    """gen/render_views.py and gen/render_scenes.py load PLYs through gen.viewplan.read_mesh."""
    path, words = bad_ply
    with pytest.raises(PatchvoteError) as e:
        viewplan.read_mesh(path)
    assert str(path) in str(e.value) and words in str(e.value)


def test_gen_prepare_refuses(bad_ply, tmp_path, capsys):
    path, words = bad_ply
    out = tmp_path / "prepared"
    cli_error(capsys, gen_cli.main, ["prepare", path, "--out", out], "gen prepare", path, words)
    assert_nothing_trusted(tmp_path, out)
    assert not out.exists()


def test_gen_render_views_refuses_before_rendering(tmp_path, capsys):
    """A bad PLY given to render-views names the user's file (not the prepared model.npz) and
    never reaches Blender."""
    path = write(tmp_path / "m.ply", BAD_PLY["face_index_too_big"][0])
    out = tmp_path / "views"
    line = cli_error(capsys, gen_cli.main, ["render-views", "--model", path, "--out", out, "--level", "0",
                                            "--width", "160", "--height", "120", "--K", "200", "200", "80", "60"], "gen render-views", path)
    assert "model.npz" not in line
    assert_nothing_trusted(tmp_path, out)


def _obj(tmp_path, image: str | None) -> object:
    write(tmp_path / "t.obj", "mtllib t.mtl\nv 0 0 0\nv 60 0 0\nv 0 60 0\nv 0 0 60\nvt 0 0\nvt 1 0\nvt 0 1\n"
          "usemtl skin\nf 1/1 3/3 2/2\nf 1/1 2/2 4/3\nf 1/1 4/3 3/3\nf 2/2 3/3 4/3\n")
    write(tmp_path / "t.mtl", "newmtl skin\nKd 1 1 1\n" + (f"map_Kd {image}\n" if image else ""))
    return tmp_path / "t.obj"


def test_obj_with_missing_texture_api(tmp_path):
    path = _obj(tmp_path, "wood.png")
    with pytest.raises(ModelError) as e:
        load_model(path)
    assert str(path) in str(e.value) and "'wood.png'" in str(e.value) and "missing" in str(e.value)


def test_obj_with_missing_texture_cli(tmp_path, capsys):
    path = _obj(tmp_path, "wood.png")
    out = tmp_path / "prepared"
    cli_error(capsys, gen_cli.main, ["prepare", path, "--out", out], "gen prepare", path, "wood.png")
    assert_nothing_trusted(tmp_path, out)


def test_obj_with_present_texture_still_bakes(tmp_path):
    from PIL import Image
    Image.fromarray(np.full((8, 8, 3), 200, np.uint8)).save(tmp_path / "wood.png")
    m = load_model(_obj(tmp_path, "wood.png"))
    assert m.colors is not None and np.allclose(m.colors, 200 / 255, atol=0.01)


def test_obj_face_index_out_of_range(tmp_path, capsys):
    path = write(tmp_path / "bad.obj", "v 0 0 0\nv 60 0 0\nv 0 60 0\nf 1 2 9\n")
    out = tmp_path / "prepared"
    cli_error(capsys, gen_cli.main, ["prepare", path, "--out", out], "gen prepare", path)
    assert_nothing_trusted(tmp_path, out)


COLLINEAR = np.array([[0, 0, 0], [50, 0, 0], [100, 0, 0], [0, 0, 0.0]])


def test_repair_of_an_unrepairable_mesh_api():
    m = Model(COLLINEAR, np.array([[0, 1, 2], [0, 0, 3]]), None, source="flat.ply")
    with pytest.raises(ModelError) as e:
        repair(m)
    assert "flat.ply" in str(e.value) and "--repair" in str(e.value)


def test_repair_of_an_unrepairable_mesh_cli(tmp_path, capsys):
    path = write(tmp_path / "flat.ply", ascii_ply(verts=COLLINEAR, faces=np.array([[0, 1, 2], [1, 2, 0]]),
                                                  colors=None))
    out = tmp_path / "prepared"
    cli_error(capsys, gen_cli.main, ["prepare", path, "--out", out, "--repair"], "gen prepare", path, "--repair")
    assert_nothing_trusted(tmp_path, out)
    assert not out.exists()


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 not really a zip", b"\x93NUMPY"])
def test_renderer_loader_refuses_a_broken_prepared_model(content, tmp_path):
    path = write(tmp_path / "model.npz", content)
    with pytest.raises(PatchvoteError) as e:
        viewplan.read_mesh(path)
    assert str(path) in str(e.value) and "gen prepare" in str(e.value)


def test_renderer_loader_refuses_a_prepared_model_without_faces(tmp_path):
    path = tmp_path / "model.npz"
    np.savez(path, vertices=VERTS.astype(np.float32))
    with pytest.raises(PatchvoteError, match="not a prepared model"):
        viewplan.read_mesh(path)


@pytest.mark.parametrize("case", ["vertex_count_too_big", "colour_above_255", "binary_truncated_in_faces"])
def test_gen_render_scenes_refuses_before_writing(case, good_ply, tmp_path, capsys):
    """A bad model among good ones stops render-scenes before the dataset root is made."""
    path = write(tmp_path / f"{case}.ply", BAD_PLY[case][0])
    out = tmp_path / "ds"
    cli_error(capsys, gen_cli.main, ["render-scenes", "--models", good_ply, path, "--out", out, "--frames", "1",
                                     "--width", "160", "--height", "120"], "gen render-scenes", path,
              BAD_PLY[case][1])
    assert not out.exists()


# an edge shared by four faces: pymeshlab cannot orient a mesh that is not 2-manifold
NON_MANIFOLD_V = np.array([[0, 0, 0], [100, 0, 0], [0, 100, 0], [0, -100, 0], [0, 0, 100], [50, 50, 50.0]])
NON_MANIFOLD_F = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4], [1, 0, 5]])


def test_repair_of_a_non_manifold_mesh_api():
    with pytest.raises(ModelError) as e:
        repair(Model(NON_MANIFOLD_V, NON_MANIFOLD_F, None, source="nm.ply"))
    assert "nm.ply" in str(e.value) and "pymeshlab" in str(e.value) and "manifold" in str(e.value)


def test_repair_of_a_non_manifold_mesh_cli(tmp_path, capsys):
    path = write(tmp_path / "nm.ply", ascii_ply(verts=NON_MANIFOLD_V, faces=NON_MANIFOLD_F, colors=None))
    out = tmp_path / "prepared"
    cli_error(capsys, gen_cli.main, ["prepare", path, "--out", out, "--repair"], "gen prepare", path,
              "--repair failed in pymeshlab")
    assert not out.exists()
    assert gen_cli.main(["prepare", str(path), "--out", str(out)]) == 0  # without --repair it prepares
    capsys.readouterr()
