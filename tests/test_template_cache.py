"""Where an installed or checked-out patchvote finds its pieces: the Blender scripts (gen.launcher,
through importlib.resources) and the Blender template cache (gen.blender.runtime: built once per
Blender version and template source, outside the package, which may be read-only when installed,
and named in every error)."""
import io
from pathlib import Path

import pytest

from gen import presets, procedural, views
from gen.blender import runtime
from gen.errors import BlenderError
from gen.launcher import blender_version, script_path

SMALL = dict(level=0, width=160, height=120, K=presets.K_from_flags([143.0, 143.0, 80.0, 60.0]))


def _render(backend, out):
    return views.main(presets.resolve("default", **SMALL), procedural.make("block"), out, blender=backend,
                      log=io.StringIO())


def test_scripts_are_found_in_their_package():
    import gen as pkg
    assert script_path("gen/render_views.py") == Path(pkg.__file__).parent / "render_views.py"
    assert script_path("blend_templates/make_templates.py").is_file()
    with pytest.raises(BlenderError, match="no package 'nopackage'.*reinstall"):
        script_path("nopackage/x.py")
    with pytest.raises(BlenderError, match="gen/missing.py is missing from this patchvote; reinstall"):
        script_path("gen/missing.py")


def test_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("PATCHVOTE_CACHE", str(tmp_path / "pv"))
    assert runtime.cache_dir() == tmp_path / "pv"
    monkeypatch.delenv("PATCHVOTE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert runtime.cache_dir() == tmp_path / "xdg" / "patchvote"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")  # the XDG spec: relative values are ignored
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert runtime.cache_dir() == tmp_path / "home" / ".cache" / "patchvote"


def test_template_key_follows_its_sources(tmp_path, monkeypatch):
    """The cached template's name changes when its description or the code that builds it changes,
    and only then (so a changed source never loads a stale template, and an unchanged one is reused)."""
    assert runtime.SPEC.is_file() and all(s.is_file() for s in runtime.TEMPLATE_SOURCES)
    assert runtime.template_spec()["format"].startswith("patchvote-blend-template/")
    key = runtime.template_key()
    assert len(key) == 12 and key == runtime.template_key()
    copies = []
    for i, src in enumerate(runtime.TEMPLATE_SOURCES):
        copies.append(tmp_path / f"{i}_{src.name}")
        copies[-1].write_bytes(src.read_bytes())
    monkeypatch.setattr(runtime, "TEMPLATE_SOURCES", tuple(copies))
    monkeypatch.setenv("PATCHVOTE_CACHE", str(tmp_path / "cache"))

    class Blender:   # what template_path asks of the running Blender
        @staticmethod
        def version():
            return (5, 0, 1)
    assert runtime.template_key() == key                 # the same bytes elsewhere: the same key
    assert runtime.template_path(Blender).name == f"views_5.0-{key}.blend"
    seen = {key}
    for c in copies:
        text = c.read_bytes()
        c.write_bytes(text + b"\n")                      # one byte more in one source
        changed = runtime.template_key()
        assert changed not in seen and runtime.template_path(Blender).name == f"views_5.0-{changed}.blend"
        seen.add(changed)
        c.write_bytes(text)
        assert runtime.template_key() == key             # put back: the key is back


@pytest.mark.blender
def test_template_is_built_once_into_the_cache(tmp_path, monkeypatch, blender_backend):
    cache = tmp_path / "cache"
    monkeypatch.setenv("PATCHVOTE_CACHE", str(cache))
    _render(blender_backend, tmp_path / "a")
    v = blender_version(blender_backend).split(".")
    built = sorted((cache / "templates").iterdir())
    assert [f.name for f in built] == [f"views_{v[0]}.{v[1]}-{runtime.template_key()}.blend"]
    stamp = built[0].stat().st_mtime_ns
    _render(blender_backend, tmp_path / "b")
    assert sorted((cache / "templates").iterdir()) == built and built[0].stat().st_mtime_ns == stamp
    assert views.check(tmp_path / "b")["mask_is_depth"]


@pytest.mark.blender
def test_unwritable_cache_is_named(tmp_path, monkeypatch, blender_backend):
    (tmp_path / "file").write_text("x")
    monkeypatch.setenv("PATCHVOTE_CACHE", str(tmp_path / "file" / "cache"))
    with pytest.raises(BlenderError, match=r"file/cache/templates: cannot write the Blender template.*PATCHVOTE_CACHE"):
        _render(blender_backend, tmp_path / "views")


@pytest.mark.blender
def test_corrupt_cached_template_says_to_delete_it(tmp_path, monkeypatch, blender_backend):
    monkeypatch.setenv("PATCHVOTE_CACHE", str(tmp_path / "cache"))
    v = blender_version(blender_backend).split(".")
    bad = tmp_path / "cache" / "templates" / f"views_{v[0]}.{v[1]}-{runtime.template_key()}.blend"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"BLENDER-v304 not really")
    with pytest.raises(BlenderError, match=r"cannot use this cached Blender template.*delete the file"):
        _render(blender_backend, tmp_path / "views")
