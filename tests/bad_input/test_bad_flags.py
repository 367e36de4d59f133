"""Bad flags: values out of range are refused where the conf is resolved (gen.presets.resolve and
resolve_scenes), so the API, ``gen`` and the Blender scripts all refuse them with one line naming
the flag and the value, before any output folder is made (no Blender needed)."""
from __future__ import annotations

import pytest
from conftest import cli_error

from gen import cli as gen_cli
from gen import presets
from gen import render_scenes, render_views
from gen.errors import ConfError

SMALL = ["--width", "160", "--height", "120", "--K", "200", "200", "79.5", "59.5"]

# (flags, what the one line must name)
SCENE_FLAGS = {
    "frames_zero": (["--frames", "0"], "--frames 0"),
    "frames_negative": (["--frames", "-3"], "--frames -3"),
    "samples_negative": (["--samples", "-1"], "--samples -1"),
    "samples_zero": (["--samples", "0"], "--samples 0"),
    "width_tiny": (["--width", "8"], "--width 8"),
    "height_tiny": (["--height", "4"], "--height 4"),
    "seed_negative": (["--seed", "-1"], "--seed -1"),
    "scene_id_negative": (["--scene-id", "-2"], "--scene-id -2"),
    "K_zero_focal": (["--K", "0", "500", "80", "60"], "--K 0.0 500.0 80.0 60.0"),
}
VIEW_FLAGS = {
    "radii_nan": (["--radii", "nan"], "--radii NaN"),
    "radii_inf": (["--radii", "800", "inf"], "--radii 800.0 Infinity"),
    "radii_negative": (["--radii", "-5"], "--radii -5.0"),
    "radii_zero": (["--radii", "0"], "--radii 0.0"),
    "inplane_nan": (["--inplane", "0", "nan"], "--inplane 0.0 NaN"),
    "inplane_inf": (["--inplane=-inf"], "--inplane -Infinity"),
    "threads_negative": (["--threads", "-1"], "--threads -1"),
    "width_tiny": (["--width", "8"], "--width 8"),
    "height_tiny": (["--height", "10"], "--height 10"),
    "level_too_big": (["--level", "9"], "--level 9"),
    "level_negative": (["--level", "-1"], "--level -1"),
    "K_zero_focal": (["--K", "500", "0", "80", "60"], "--K 500.0 0.0 80.0 60.0"),
}


@pytest.mark.parametrize("case", sorted(SCENE_FLAGS))
def test_gen_render_scenes_refuses(case, tmp_path, capsys):
    flags, words = SCENE_FLAGS[case]
    out = tmp_path / "ds"
    cli_error(capsys, gen_cli.main, ["render-scenes", "--out", out, *flags], "gen render-scenes", words)
    assert not out.exists()


@pytest.mark.parametrize("case", ["frames_zero", "samples_negative", "width_tiny"])
def test_render_scenes_script_refuses(case, good_ply, tmp_path, capsys):
    flags, words = SCENE_FLAGS[case]
    out = tmp_path / "ds"
    cli_error(capsys, render_scenes.cli, ["--models", good_ply, "--out", out, *flags], "render_scenes", words)
    assert not out.exists()


def test_distractor_models_need_randomise_and_must_exist(good_ply, tmp_path, capsys):
    """--distractor-models: refused without --randomise, a missing mesh named; no dataset made."""
    out = tmp_path / "ds"
    cli_error(capsys, gen_cli.main, ["render-scenes", "--out", out, "--distractor-models", good_ply],
              "gen render-scenes", "--distractor-models", "--randomise")
    assert not out.exists()
    missing = tmp_path / "nosuch.ply"
    cli_error(capsys, gen_cli.main, ["render-scenes", "--out", out, "--randomise", "--distractor-models", missing],
              "gen render-scenes", missing)
    assert not out.exists()
    cli_error(capsys, render_scenes.cli, ["--models", good_ply, "--out", out, "--distractor-models", good_ply],
              "render_scenes", "--distractor-models", "--randomise")
    assert not out.exists()
    cli_error(capsys, gen_cli.main, ["render-scenes", "--out", out, "--roll", "-30", "30"],
              "gen render-scenes", "--roll -30 30", "--randomise")
    assert not out.exists()


@pytest.mark.parametrize("case", sorted(VIEW_FLAGS))
def test_gen_render_views_refuses(case, good_ply, tmp_path, capsys):
    flags, words = VIEW_FLAGS[case]
    out = tmp_path / "views"
    argv = ["render-views", "--model", good_ply, "--out", out, "--level", "0", *SMALL, *flags]
    cli_error(capsys, gen_cli.main, argv, "gen render-views", words)
    assert not out.exists()


@pytest.mark.parametrize("case", ["radii_nan", "inplane_nan", "threads_negative", "width_tiny"])
def test_render_views_script_refuses(case, good_ply, tmp_path, capsys):
    flags, words = VIEW_FLAGS[case]
    out = tmp_path / "views"
    cli_error(capsys, render_views.cli, ["--model", good_ply, "--out", out, "--level", "0", *SMALL, *flags],
              "render_views", words)
    assert not out.exists()


@pytest.mark.parametrize("case", ["radii_nan", "threads_negative"])
def test_gen_demo_refuses(case, tmp_path, capsys):
    flags, words = VIEW_FLAGS[case]
    out = tmp_path / "demo"
    cli_error(capsys, gen_cli.main, ["demo", "--out", out, "--level", "0", *SMALL, *flags], "gen demo", words)
    assert not out.exists()


def test_render_views_script_refuses_bad_poses_json(good_ply, tmp_path, capsys):
    poses = tmp_path / "poses.json"
    poses.write_text('[{"R": [1, 0, 0')
    cli_error(capsys, render_views.cli, ["--model", good_ply, "--out", tmp_path / "v", "--poses", poses],
              "render_views", poses, "not valid JSON")


@pytest.mark.parametrize("overrides, words", [
    ({"radii": [float("nan")]}, "radii=[NaN]"),
    ({"inplane": [float("nan")]}, "inplane=[NaN]"),
    ({"threads": -4}, "threads=-4"),
    ({"width": 16}, "width=16"),
    ({"radii": []}, "radii=[]"),
    ({"exr_level": 12}, "exr_level=12"),
    ({"ambient": -0.5}, "ambient=-0.5"),
    ({"centre": "middle"}, "centre=\"middle\""),
])
def test_resolve_views_api_refuses(overrides, words):
    with pytest.raises(ConfError) as e:
        presets.resolve(**overrides)
    assert words in str(e.value)


@pytest.mark.parametrize("overrides, words", [
    ({"frames": 0}, "frames=0"),
    ({"samples": -8}, "samples=-8"),
    ({"threads": -1}, "threads=-1"),
    ({"height": 2}, "height=2"),
    ({"depth_scale": 0.001}, "depth_scale=0.001"),
    ({"depth_scale": -1.0}, "depth_scale=-1.0"),
    ({"layout": {"min_visib": 1.5}}, "layout.min_visib=1.5"),
    ({"layout": {"distance": [900.0, 600.0]}}, "layout.distance=[900.0, 600.0]"),
    ({"frames": True}, "frames=true"),
])
def test_resolve_scenes_api_refuses(overrides, words):
    with pytest.raises(ConfError) as e:
        presets.resolve_scenes(**overrides)
    assert words in str(e.value)


def _leaves(d: dict, path: tuple = ()) -> dict:
    """{(key, subkey, ...): value} of every non-dict value of a nested conf."""
    out = {}
    for k, v in d.items():
        out.update(_leaves(v, path + (k,)) if isinstance(v, dict) and v else {path + (k,): v})
    return out


# views each view preset renders (gen.viewsampling.sample_views of its level and hemisphere)
PRESET_VIEWS = {"default": 162, "fast": 42, "paper": 337, "codebook": 162}   # view directions (codebook: at two distances)


@pytest.mark.parametrize("name", sorted(presets.PRESETS))
def test_every_view_preset_resolves_to_the_defaults_with_its_own_values(name):
    from gen.viewsampling import sample_views

    c = presets.resolve(name)
    assert _leaves(c) == {**_leaves(presets.RENDER_VIEWS), **_leaves(presets.PRESETS[name])}
    assert len(sample_views(level=c["level"], hemisphere=c["hemisphere"])["R"]) == PRESET_VIEWS[name]
    assert set(PRESET_VIEWS) == set(presets.PRESETS)


@pytest.mark.parametrize("name", sorted(presets.SCENE_PRESETS))
def test_every_scene_preset_resolves_to_the_defaults_with_its_values_and_the_flags(name):
    c = presets.resolve_scenes(name, width=160, height=120, frames=1)
    want = {**_leaves(presets.RENDER_SCENES), **_leaves(presets.SCENE_PRESETS[name])}
    want.update({("width",): 160, ("height",): 120, ("frames",): 1})
    K = c.pop("K")
    assert _leaves(c) == {k: v for k, v in want.items() if k != ("K",)} and c["preset"] == name
    # a quarter of the image without --K: the default camera's intrinsics scaled with it
    (fx, _, cx), (_, fy, cy), _ = presets.LINEMOD_K
    assert sum(K, []) == pytest.approx([fx / 4, 0, (cx + 0.5) / 4 - 0.5, 0, fy / 4, (cy + 0.5) / 4 - 0.5, 0, 0, 1])


@pytest.mark.parametrize("poses, words", [
    ([{"R": [1, 0, 0, 0, 1, 0, 0, 0], "t": [0, 0, 500]}], "poses[0]: R must hold 9"),
    ([{"R": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t": [0, 0, float("nan")]}], "poses[0]: R must hold 9 finite numbers and t 3"),
    ([{"R": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t": [0, 0, 500]}, {"R": "identity", "t": [0, 0, 500]}], "poses[1]"),
    ([{"R": [2, 0, 0, 0, 2, 0, 0, 0, 2], "t": [0, 0, 500]}], "poses[0].R is not a rotation"),
])
def test_plan_refuses_bad_poses(poses, words):
    from conftest import FACES, VERTS

    from gen import viewplan
    from gen.errors import InputError
    conf = presets.resolve(width=160, height=120, K=presets.K_from_flags([200, 200, 79.5, 59.5]), poses=poses)
    with pytest.raises(InputError) as e:
        viewplan.plan(conf, {"vertices": VERTS, "faces": FACES, "colors": None})
    assert words in str(e.value)


def test_resolve_refuses_poses_that_are_not_a_list():
    with pytest.raises(ConfError, match="setting poses="):
        presets.resolve(poses={"R": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t": [0, 0, 500]})


@pytest.mark.parametrize("cmd, prog, words", [
    (["-m", "gen.cli", "render-scenes", "--out", "{tmp}/ds", "--frames", "0"], "gen render-scenes", "--frames 0"),
    (["-m", "codebook.cli", "pool", "--inputs", "{tmp}", "--out", "{tmp}/p.npy", "--set", "object_share=2"],
     "codebook pool", "object_share=2"),
    (["gen/render_views.py", "--", "--model", "{tmp}/m.ply", "--out", "{tmp}/v", "--radii", "nan"],
     "render_views", "--radii NaN"),
])
def test_real_process_exits_2_with_one_line(cmd, prog, words, tmp_path):
    """The same refusals from a real process: exit status 2, one stderr line, no traceback."""
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    argv = [sys.executable] + [c.replace("{tmp}", str(tmp_path)) for c in cmd]
    r = subprocess.run(argv, cwd=repo, capture_output=True, text=True, timeout=120)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"{prog}: error: ") and words in lines[0]
    assert list(tmp_path.iterdir()) == []


def _codebook(argv):
    from codebook import cli as codebook_cli
    return codebook_cli.main(argv)


@pytest.mark.parametrize("main, argv, prog, words", [
    (gen_cli.main, ["render-scenes", "--out", "x", "--frames", "abc"], "gen render-scenes", "--frames: invalid int"),
    (gen_cli.main, ["render-views", "--model", "m.ply", "--out", "x", "--radii", "far"], "gen render-views",
     "--radii: invalid float"),
    (gen_cli.main, ["prepare", "m.ply"], "gen prepare", "required: --out"),
    (_codebook, ["pool", "--out", "p.npy"], "codebook pool", "required: --inputs"),
    (_codebook, ["train", "--inputs", "p.npy", "--out", "o", "--max-steps", "ten"], "codebook train",
     "--max-steps: invalid int"),
    (render_views.cli, ["--model", "m.ply", "--out", "x", "--level", "two"], "render_views.py", "--level: invalid int"),
    (render_scenes.cli, ["--models", "m.ply", "--out", "x", "--mode", "bogus"], "render_scenes.py",
     "--mode: invalid choice"),
])
def test_unparsable_flags_are_one_line(main, argv, prog, words, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert e.value.code == 2 and len(lines) == 1, err
    assert lines[0].startswith(f"{prog}: error: ") and words in lines[0] and "--help" in lines[0]


@pytest.mark.parametrize("tool", ["gen", "codebook"])
@pytest.mark.parametrize("argv, words", [(["bogus"], "unknown stage 'bogus'"), ([], "no stage given")])
def test_a_tool_without_a_stage_is_one_line(tool, argv, words, capsys):
    assert {"gen": gen_cli.main, "codebook": _codebook}[tool](argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{tool}: error: ") and words in lines[0]


@pytest.mark.parametrize("stage, argv, words", [
    ("render-views", ["--model", "{tmp}/m.ply", "--out", "{tmp}/v", "--set", "ambeint=0.5"], "'ambeint'"),
    ("demo", ["--out", "{tmp}/demo", "--set", "levle=1"], "'levle'"),
    ("render-scenes", ["--out", "{tmp}/ds", "--set", "layout.cluter=2"], "'layout.cluter'"),
    ("render-scenes", ["--out", "{tmp}/ds", "--set", "layout=2"], "'layout'"),
    ("render-views", ["--model", "{tmp}/m.ply", "--out", "{tmp}/v", "--set", "crop_margin=-1"], "crop_margin=-1"),
    ("semireal", ["--scene", "{tmp}/s", "--models", "{tmp}/m", "--out", "{tmp}/o", "--set", "max_depth=9"],
     "'max_depth'"),
    ("render-scenes", ["--out", "{tmp}/ds", "--set", "frames"], "expected KEY=VALUE"),
])
def test_gen_set_refuses_an_unknown_key_or_a_bad_value_naming_it(stage, argv, words, tmp_path, capsys):
    """``gen STAGE --set KEY=VALUE``: a key the stage's configuration lacks, or a value out of range,
    is one line naming it before anything is written (the semireal scene does not even exist)."""
    cli_error(capsys, gen_cli.main, [stage, *(a.replace("{tmp}", str(tmp_path)) for a in argv)], f"gen {stage}",
              words)
    assert list(tmp_path.iterdir()) == []
