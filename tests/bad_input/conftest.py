"""Shared pieces of the bad-input suite: small valid inputs to break, and the checks every case
makes.

Every case builds a bad input in ``tmp_path`` from a small valid one and asserts the exception
type (API) or exit code 2 with exactly one stderr line ``prog: error: ...`` (CLI), that the
message names the culprit (file, view, frame, flag and value), and that nothing a later run
would trust is left behind (:func:`assert_nothing_trusted`).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import codebook.pool  # noqa: F401  imported at collection: stage functions bind ``log=sys.stderr``
import codebook.train  # noqa: F401  when imported, and a capsys stream imported under is closed later
import gen.views  # noqa: F401
import codebook.build  # noqa: F401
import codebook.maintain  # noqa: F401
import detect.run  # noqa: F401
from gen import presets, viewplan
from gen.conventions import backproject
from gen.formats import bop
from gen.formats.bopwrite import SceneWriter
from gen.formats.viewfile import write_view

# a closed tetrahedron, mm, with vertex colours (uchar)
VERTS = np.array([[0, 0, 0], [60, 0, 0], [0, 60, 0], [0, 0, 60]], np.float64)
FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int64)
COLORS = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [128, 128, 128]])


def ascii_ply(verts=VERTS, faces=FACES, colors=COLORS, n_verts=None, n_faces=None, color_type="uchar",
              extra_lines=(), vertex_lines=None, face_lines=None) -> str:
    """An ASCII PLY; the counts in the header may be given to disagree with the data."""
    head = ["ply", "format ascii 1.0", f"element vertex {len(verts) if n_verts is None else n_verts}",
            "property float x", "property float y", "property float z"]
    if colors is not None:
        head += [f"property {color_type} {c}" for c in ("red", "green", "blue")]
    head += [f"element face {len(faces) if n_faces is None else n_faces}",
             "property list uchar int vertex_indices", "end_header"]
    if vertex_lines is None:
        vertex_lines = [" ".join(f"{x:g}" for x in v) + ("" if colors is None else " " + " ".join(str(c) for c in col))
                        for v, col in zip(verts, colors if colors is not None else [None] * len(verts))]
    if face_lines is None:
        face_lines = ["3 " + " ".join(str(int(i)) for i in f) for f in faces]
    return "\n".join(head + list(vertex_lines) + list(face_lines) + list(extra_lines)) + "\n"


def binary_ply(verts=VERTS, faces=FACES, n_verts=None, n_faces=None, cut: int = 0, extra: bytes = b"") -> bytes:
    """A binary little-endian PLY (float xyz, uchar colours, uchar/int faces); ``cut`` bytes
    removed from the end, ``extra`` appended."""
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(verts) if n_verts is None else n_verts}",
            "property float x", "property float y", "property float z", "property uchar red",
            "property uchar green", "property uchar blue",
            f"element face {len(faces) if n_faces is None else n_faces}",
            "property list uchar int vertex_indices", "end_header"]
    va = np.zeros(len(verts), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    for i, k in enumerate("xyz"):
        va[k] = verts[:, i]
    va["r"], va["g"], va["b"] = COLORS[: len(verts)].T
    fa = np.zeros(len(faces), [("n", "u1"), ("i", "<i4", (3,))])
    fa["n"], fa["i"] = 3, faces
    data = ("\n".join(head) + "\n").encode() + va.tobytes() + fa.tobytes()
    return (data[:-cut] if cut else data) + extra


def write(path: Path, content) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


def leftovers(root: Path) -> list[str]:
    """Half-written files below ``root`` (``.tmp-*``, ``*.tmp``)."""
    return sorted(str(p) for p in Path(root).rglob("*") if p.name.startswith(".tmp") or p.name.endswith(".tmp"))


def assert_nothing_trusted(root: Path, *outputs: Path) -> None:
    """No half-written file below ``root``; each of ``outputs`` is absent, or an empty folder, or a
    views folder / training folder not marked complete."""
    assert leftovers(root) == []
    for out in outputs:
        out = Path(out)
        if not out.exists():
            continue
        assert out.is_dir(), f"{out} was written"
        for name in ("views.json", "train.json"):
            if (out / name).exists():
                try:
                    rec = json.loads((out / name).read_text())
                except ValueError:
                    continue  # the broken input itself
                assert not (isinstance(rec, dict) and rec.get("complete")), f"{out / name} is marked complete"
        for name in ("model.npz", "descriptor.safetensors"):
            assert not (out / name).exists(), f"{out / name} was written"


def cli_error(capsys, main, argv, prog: str, *culprits, progress: str | None = None) -> str:
    """Run a CLI ``main(argv)`` in-process; assert exit 2 and one stderr line ``prog: error: ...``
    naming every culprit. With ``progress``, the error may follow progress lines that start with it
    (a long job that found the problem part way). Returns the error line."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:   # argparse's own refusals (gen.command.ArgumentParser: one line, exit 2)
        code = e.code
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2, (code, err)
    assert "Traceback" not in err
    if progress is not None:
        assert all(line.startswith(progress) for line in lines[:-1]), err
        lines = lines[-1:]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{prog}: error: "), lines[0]
    for c in culprits:
        assert str(c) in lines[0], (c, lines[0])
    return lines[0]


def views_index(level: int = 0) -> dict:
    """A valid views.json (level 0, 160x120) for the tetrahedron, as the renderer writes it."""
    conf = presets.resolve(level=level, width=160, height=120, K=presets.K_from_flags([200, 200, 79.5, 59.5]))
    model = {"vertices": VERTS, "faces": FACES, "colors": None}
    p = viewplan.plan(conf, model)
    return json.loads(json.dumps(dict(p, complete=True)))


@pytest.fixture
def good_ply(tmp_path) -> Path:
    return write(tmp_path / "good.ply", ascii_ply())


@pytest.fixture
def views_folder(tmp_path):
    """(folder, index): a views folder holding only its valid views.json and empty EXR stand-ins;
    write a changed index to break it."""
    d = tmp_path / "views"
    d.mkdir()
    p = views_index()
    for v in p["views"]:
        (d / v["file"]).write_bytes(b"")
    (d / "views.json").write_text(json.dumps(p))
    return d, p


K = np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]])
R90 = [0, -1, 0, 1, 0, 0, 0, 0, 1]


@pytest.fixture
def scene(tmp_path):
    """A valid two-frame BOP scene (160x120, one annotated object) and a models_info.json."""
    d = tmp_path / "ds" / "test" / "000000"
    rng = np.random.default_rng(0)
    with SceneWriter(d, K, 160, 120) as w:
        for _ in range(2):
            depth = np.full((120, 160), 800.0, np.float32)
            mask = np.zeros((120, 160), bool)
            mask[40:80, 60:100] = True
            depth[mask] = 700.0
            w.add_frame(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), depth,
                        [{"obj_id": 1, "R": np.array(R90, float).reshape(3, 3), "t": [0, 0, 700.0], "mask": mask}],
                        mask.astype(np.int32))
    (tmp_path / "ds" / "models").mkdir()
    bop.write_models_info(tmp_path / "ds" / "models" / "models_info.json",
                          {1: {"diameter": 80.0, "min_x": -40.0, "min_y": -40.0, "min_z": 0.0,
                               "size_x": 80.0, "size_y": 80.0, "size_z": 40.0}})
    write(tmp_path / "ds" / "camera.json", json.dumps({"fx": 200.0, "fy": 200.0, "cx": 79.5, "cy": 59.5,
                                                       "width": 160, "height": 120, "depth_scale": 1.0}))
    return d


def box_model(folder, size=(60.0, 50.0, 20.0)):
    """Write ``folder/model.npz``: a box of ``size`` (mm) centred at the origin, as the renderer's
    prepared model (the mesh the detector verifies with)."""
    import trimesh

    from gen.models import Model, save_prepared
    box = trimesh.creation.box(size)
    save_prepared(Model(np.asarray(box.vertices), np.asarray(box.faces), None), Path(folder) / "model.npz")


def synthetic_views(folder, seed: int = 0, obj_id=None, mesh: str | None = None):
    """A complete views folder (level 0, 160x120) whose views show a 60x50 px card through the
    look-at point, facing the camera, with random colours; xyz = R^T (P - t) exactly. With
    ``obj_id`` and/or ``mesh`` (a tag standing for the mesh's content), a minimal
    ``model_info.json`` records the id (as ``gen render-views --obj-id``) and the mesh's sha256
    (``made_from``); with ``mesh``, ``model.npz`` is a box (:func:`box_model`) of a height that the
    tag decides."""
    folder.mkdir(parents=True)
    p = views_index()
    K = np.asarray(p["K"])
    rng = np.random.default_rng(seed)
    for v in p["views"]:
        R, t = np.reshape(v["R"], (3, 3)), np.asarray(v["t"])
        z = float((R @ np.asarray(p["centre"]) + t)[2])
        depth = np.zeros((120, 160), np.float32)
        depth[35:85, 50:110] = z
        P = backproject(depth, K)
        xyz = ((P - t) @ R).astype(np.float32)
        rgba = np.zeros((120, 160, 4), np.float32)
        rgba[..., :3] = rng.random((120, 160, 3))
        rgba[..., 3] = depth > 0
        write_view(folder / v["file"], {"rgba": rgba, "z": depth, "xyz": xyz}, (0, 0), (160, 120), v["id"])
    (folder / "views.json").write_text(json.dumps(p))
    info = {}
    if obj_id is not None:
        info.update(obj_id=obj_id, obj_id_from="--obj-id")
    if mesh is not None:   # a box mesh (model.npz) whose height depends on the tag: one tag, one mesh
        import hashlib
        sha = hashlib.sha256(mesh.encode()).hexdigest()
        info["made_from"] = {"path": f"{mesh}.ply", "sha256": sha}
        box_model(folder, (60.0, 50.0, 21.0 + int(sha[:6], 16) % 4000 / 100))
    if info:
        (folder / "model_info.json").write_text(json.dumps(info))
    return folder
