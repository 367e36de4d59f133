"""gen catalogue: a seeded catalogue of distinct procedural objects, the given meshes first."""
import json

import numpy as np
import pytest

from gen import catalogue
from gen.errors import ConfError, InputError
from gen.models import load_model


@pytest.fixture(scope="module")
def cat(tmp_path_factory):
    out = tmp_path_factory.mktemp("cat")
    return catalogue.main({"count": 40, "seed": 5}, out)


def test_objects_are_seeded_sized_and_varied(cat, tmp_path):
    rec = json.loads((cat / "catalogue.json").read_text())
    info = json.loads((cat / "models" / "models_info.json").read_text())
    assert sorted(map(int, rec["objects"])) == list(range(1, 41)) == sorted(map(int, info))
    recipes = [rec["objects"][str(i)]["recipe"] for i in range(1, 41)]
    assert len({r["family"] for r in recipes}) >= 6 and {r["texture"] for r in recipes} == set(catalogue.TEXTURES)
    sizes = np.array([r["size_mm"] for r in recipes])
    assert sizes.min() >= 40 and sizes.max() <= 250 and len(np.unique(sizes)) == 40
    for i in (1, 7, 23):
        m = load_model(cat / "models" / f"obj_{i:06d}.ply")
        # mm, centred, the bounding box's diagonal the recipe's size (PLY float32), no edge above max_edge
        np.testing.assert_allclose(np.linalg.norm(np.ptp(m.vertices, 0)), recipes[i - 1]["size_mm"], rtol=1e-4)
        np.testing.assert_allclose((m.vertices.min(0) + m.vertices.max(0)) / 2, 0, atol=1e-3 * recipes[i - 1]["size_mm"])
        e = np.linalg.norm(m.vertices[m.faces[:, [1, 2, 0]]] - m.vertices[m.faces], axis=2)
        assert e.max() <= 4.0 + 1e-3
        assert info[str(i)]["diameter"] <= recipes[i - 1]["size_mm"] + 1e-3
    # the same seed: the same bytes; a larger count keeps the first objects as they are (not rewritten)
    again = catalogue.main({"count": 3, "seed": 5}, tmp_path / "a")
    for i in (1, 2, 3):
        assert (again / "models" / f"obj_{i:06d}.ply").read_bytes() == (cat / "models" / f"obj_{i:06d}.ply").read_bytes()
    first = (again / "models" / "obj_000001.ply").stat().st_mtime_ns
    catalogue.main({"count": 5, "seed": 5}, again)
    assert (again / "models" / "obj_000001.ply").stat().st_mtime_ns == first
    assert (again / "models" / "obj_000005.ply").read_bytes() == (cat / "models" / "obj_000005.ply").read_bytes()
    catalogue.main({"count": 2, "seed": 5}, again)      # a smaller catalogue leaves no stale mesh behind
    assert sorted(p.name for p in (again / "models").glob("obj_*.ply")) == ["obj_000001.ply", "obj_000002.ply"]
    other = catalogue.main({"count": 1, "seed": 6}, tmp_path / "b")
    assert (other / "models" / "obj_000001.ply").read_bytes() != (cat / "models" / "obj_000001.ply").read_bytes()


def test_colours_vary_within_a_patch_and_no_turn_maps_an_object_onto_itself(cat):
    from scipy.spatial import cKDTree
    rec = json.loads((cat / "catalogue.json").read_text())["objects"]
    checked = 0
    for i in range(1, 41):
        m = load_model(cat / "models" / f"obj_{i:06d}.ply")
        v, c = m.vertices, m.colors
        tree = cKDTree(v)
        # within 25 mm of a vertex (a 5 cm patch), the colours differ
        centres = np.random.default_rng(i).choice(len(v), 20)
        spread = [c[tree.query_ball_point(v[j], 25.0)].std(0).sum() for j in centres]
        assert np.median(spread) > 0.02, (i, rec[str(i)]["recipe"])
        if rec[str(i)]["recipe"]["family"] in ("cylinder", "torus", "revolved", "capsule", "ellipsoid"):
            for ang in (np.pi / 2, np.pi):   # shapes turned about z onto themselves: the colours do not follow
                R = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
                d, j = tree.query(v @ R.T)
                near = d < 2.0
                if near.mean() > 0.5:
                    assert np.abs(c[near] - c[j[near]]).sum(1).mean() > 0.05, (i, ang)
                    checked += 1
    assert checked >= 3


def test_given_meshes_come_first_under_their_ids(tmp_path):
    src = catalogue.main({"count": 2, "seed": 1}, tmp_path / "src")
    (src / "models" / "obj_000002.ply").rename(src / "models" / "obj_000009.ply")
    out = catalogue.main({"count": 4}, tmp_path / "out", models=[src / "models"])
    rec = json.loads((out / "catalogue.json").read_text())["objects"]
    assert sorted(map(int, rec)) == [1, 9, 10, 11]
    assert rec["1"]["recipe"]["kind"] == "mesh" and rec["10"]["recipe"] == {**rec["10"]["recipe"], "index": 0}
    assert (out / "models" / "obj_000009.ply").is_file()
    # the given meshes keep their BOP symmetries
    info = json.loads((src / "models" / "models_info.json").read_text())
    info["9"] = dict(info.pop("2"), symmetries_continuous=[{"axis": [0, 0, 1], "offset": [0, 0, 0]}])
    (src / "models" / "models_info.json").write_text(json.dumps(info))
    out2 = catalogue.main({"count": 3}, tmp_path / "out2", models=[src / "models"])
    got = json.loads((out2 / "models" / "models_info.json").read_text())
    assert got["9"]["symmetries_continuous"] == info["9"]["symmetries_continuous"] and "symmetries_continuous" not in got["1"]
    # a finer max_edge makes the procedural meshes again
    before = (out2 / "models" / "obj_000010.ply").read_bytes()
    catalogue.main({"count": 3, "max_edge": 2.0}, out2, models=[src / "models"])
    assert len((out2 / "models" / "obj_000010.ply").read_bytes()) > len(before)


def test_bad_catalogue_input_is_named(tmp_path):
    for bad, key in (({"count": 0}, "count"), ({"count": 2.5}, "count"), ({"seed": -1}, "seed"),
                     ({"max_size": "big"}, "max_size"), ({"min_size": 300, "max_size": 100}, "min_size"),
                     ({"colour": 1}, "colour")):
        with pytest.raises(ConfError, match=key):
            catalogue.main(bad, tmp_path / "x")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="empty: no obj_<id>.ply meshes"):
        catalogue.main({"count": 3}, tmp_path / "y", models=[tmp_path / "empty"])
    src = catalogue.main({"count": 2}, tmp_path / "src")
    with pytest.raises(InputError, match="more than count=1"):
        catalogue.main({"count": 1}, tmp_path / "z", models=[src / "models"])
    with pytest.raises(InputError, match="object 1 is in"):
        catalogue.main({"count": 5}, tmp_path / "w", models=[src / "models", src / "models"])
    (tmp_path / "ds" / "models").mkdir(parents=True)          # a dataset's folder: never written into
    (tmp_path / "ds" / "models" / "obj_000001.ply").write_bytes(b"theirs")
    with pytest.raises(InputError, match="holds files but no catalogue.json"):
        catalogue.main({"count": 1}, tmp_path / "ds")
    assert (tmp_path / "ds" / "models" / "obj_000001.ply").read_bytes() == b"theirs"
    with pytest.raises(InputError, match="the catalogue's own models folder"):
        catalogue.main({"count": 3}, src, models=[src / "models"])
    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "catalogue.json").write_text("[1, 2]")
    with pytest.raises(InputError, match="catalogue.json: not a catalogue record"):
        catalogue.main({"count": 1}, tmp_path / "v")
