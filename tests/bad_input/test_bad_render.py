"""The few bad-input cases that need Blender (level 0, 160x120): the Blender script itself
refuses a broken views.json when resuming, names it in one line, and ``--overwrite`` replaces it."""
from __future__ import annotations

import io
import json

import pytest
from conftest import ascii_ply, write

from gen import presets, views
from gen.errors import BlenderError
from gen.formats.viewfile import read_views_index
from gen.launcher import run_script

pytestmark = pytest.mark.blender

SMALL = ["--level", "0", "--width", "160", "--height", "120", "--K", "200", "200", "79.5", "59.5",
         "--radii", "400"]


@pytest.mark.parametrize("index", ['{"K": [[200', '{"views": []}'])
def test_render_views_script_refuses_a_broken_index(index, tmp_path, blender_backend):
    model = write(tmp_path / "m.ply", ascii_ply())
    out = tmp_path / "views"
    write(out / "views.json", index)
    with pytest.raises(BlenderError) as e:
        run_script("gen/render_views.py", ["--model", model, "--out", out, *SMALL], blender=blender_backend,
                   echo=None)
    assert "\n" not in str(e.value) and str(out / "views.json") in str(e.value) and "--overwrite" in str(e.value)
    assert "Traceback" not in e.value.output
    assert (out / "views.json").read_text() == index and not list(out.glob("*.exr"))


def test_overwrite_replaces_a_broken_index(tmp_path, blender_backend):
    out = tmp_path / "views"
    write(out / "views.json", "[]")
    conf = presets.resolve(level=0, width=160, height=120, K=presets.K_from_flags([200, 200, 79.5, 59.5]),
                           radii=[400.0])
    model = write(tmp_path / "m.ply", ascii_ply())
    views.main(conf, model, out, overwrite=True, blender=blender_backend, log=io.StringIO())
    p = read_views_index(out)
    assert p["complete"] and len(list(out.glob("*.exr"))) == 12
    assert json.loads((out / "views.json").read_text())["width"] == 160
