"""Every command's ``--help`` (gen, codebook, detect, each stage): each flag says what it is and
names its default, the help ends with an example whose command lines parse; ``detect run``,
``detect linemod`` and ``detect eval`` take one protocol vocabulary."""
from __future__ import annotations

import argparse
import json
import shlex

import pytest

from codebook import cli as codebook_cli
from detect import cli as detect_cli
from gen import cli as gen_cli

TOOLS = {"gen": gen_cli, "codebook": codebook_cli, "detect": detect_cli}
STAGES = [(tool, stage) for tool, mod in TOOLS.items() for stage in mod.STAGES]


def _names(value) -> list[str]:
    """How a default may be written in a help text: 1.0 as '1.0' or '1', a list as its items."""
    if isinstance(value, (list, tuple)):
        return [" ".join(n[-1] for n in map(_names, value))]
    if isinstance(value, float):
        return [str(value), f"{value:g}"]
    return [str(value)]


def help_problems(ap: argparse.ArgumentParser) -> list[str]:
    """What is wrong with the help of each of ``ap``'s arguments (all but -h): no help, or only the
    flag's own name; a default (other than None, False or an empty list) the help does not name
    after the word 'default'; a required flag or argument whose help does not say 'required'."""
    problems = []
    for act in ap._actions:
        if isinstance(act, argparse._HelpAction):
            continue
        name = act.option_strings[-1] if act.option_strings else act.dest
        text = " ".join((act.help or "").split())
        bare = {name, name.lstrip("-"), act.dest, act.dest.replace("_", " "), (act.metavar or "")}
        if not text or text.strip(" .").lower() in {b.lower() for b in bare if isinstance(b, str)}:
            problems.append(f"{name}: no help")
            continue
        d = act.default
        if d not in (None, False, [], argparse.SUPPRESS):
            at = text.find("default")
            if at < 0 or not any(n in text[at:] for n in _names(d)):
                problems.append(f"{name}: its default {d!r} is not named in {text!r}")
        if act.required and "required" not in text:
            problems.append(f"{name}: required, and its help does not say so")
    return problems


def examples(text: str) -> list[str]:
    """The command lines of the ``example:`` section a help text ends with ([] when it has none)."""
    lines = text.rstrip().splitlines()
    if "example:" not in lines:
        return []
    tail = lines[len(lines) - lines[::-1].index("example:"):]
    return [line.strip() for line in tail] if all(line.startswith("  ") and line.strip() for line in tail) else []


def _parser(tool: str, stage: str) -> argparse.ArgumentParser:
    return TOOLS[tool].PARSERS[stage](f"{tool} {stage}")


def _parses(tool: str, line: str) -> None:
    """``line`` (``tool stage flags ...``) is accepted by that stage's parser."""
    words = shlex.split(line)
    assert words[0] == tool and words[1] in TOOLS[tool].STAGES, line
    _parser(tool, words[1]).parse_args(words[2:])


def test_every_stage_has_a_parser_function():
    for tool, mod in TOOLS.items():
        assert set(mod.PARSERS) == set(mod.STAGES), tool


@pytest.mark.parametrize("tool, stage", STAGES)
def test_every_flag_says_what_it_is_and_names_its_default(tool, stage):
    assert help_problems(_parser(tool, stage)) == []


@pytest.mark.parametrize("tool, stage", STAGES)
def test_a_stage_help_ends_with_an_example_that_parses(tool, stage):
    ap = _parser(tool, stage)
    lines = examples(ap.format_help())
    assert lines, ap.format_help()[-400:]
    for line in lines:
        assert line.startswith(f"{tool} {stage} "), line
        _parses(tool, line)


@pytest.mark.parametrize("tool", TOOLS)
def test_a_tool_help_lists_its_stages_and_ends_with_an_example(tool, capsys):
    assert TOOLS[tool].main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(f"  {stage}  " in out for stage in TOOLS[tool].STAGES), out
    lines = examples(out)
    assert lines, out
    for line in lines:
        _parses(tool, line)


def test_the_help_check_finds_a_missing_help_and_an_unnamed_default():
    ap = _parser("detect", "eval")
    km = next(a for a in ap._actions if a.dest == "km")
    km.help = "the error factor (default 0.2)"                # names another value than its default 0.1
    top = next(a for a in ap._actions if a.dest == "top")
    top.help = None
    res = next(a for a in ap._actions if a.dest == "results")
    res.help = "--results"
    assert help_problems(ap) == ["--results: no help", "--km: its default 0.1 is not named in "
                                 "'the error factor (default 0.2)'", "--top: no help"]
    ap.epilog = None
    assert examples(ap.format_help()) == []


def _protocol(stage: str) -> argparse.Action:
    return next(a for a in _parser("detect", stage)._actions if a.dest == "protocol")


def test_run_linemod_and_eval_take_one_protocol_vocabulary():
    from detect.protocols import PROTOCOLS, canonical
    run, lm, ev = _protocol("run"), _protocol("linemod"), _protocol("eval")
    assert run.choices == lm.choices == ev.choices == PROTOCOLS
    assert run.default == lm.default == ev.default == "instances"
    assert {old: canonical(old) for old in ("linemod", "all")} == {"linemod": "single", "all": "instances"}
    assert [canonical(p) for p in PROTOCOLS] == list(PROTOCOLS) and canonical(None) == "instances"


RUN = ["--codebook", "cb", "--dataset", "d", "--out", "o"]
EVAL = ["--results", "r.csv", "--dataset", "d"]
LINEMOD = ["--views", "v", "--dataset", "d", "--out", "o"]


@pytest.mark.parametrize("stage, argv", [("run", RUN), ("eval", EVAL), ("linemod", LINEMOD)])
def test_old_protocol_names_are_accepted_as_the_new_ones_but_not_listed(stage, argv, capsys):
    ap = _parser("detect", stage)
    got = {name: ap.parse_args(argv + ["--protocol", name]).protocol
           for name in ("single", "instances", "bop", "linemod", "all")}
    assert got == {"single": "single", "instances": "instances", "bop": "bop", "linemod": "single",
                   "all": "instances"}
    assert "[--protocol {single,instances,bop}]" in " ".join(ap.format_usage().split())
    words = set(_protocol(stage).help.replace(",", " ").replace(";", " ").split())
    assert not words & {"linemod", "all"}, _protocol(stage).help
    with pytest.raises(SystemExit):
        ap.parse_args(argv + ["--protocol", "tejani"])
    assert "invalid choice: 'tejani' (choose from 'single', 'instances', 'bop')" in capsys.readouterr().err


@pytest.mark.parametrize("stage, argv", [("run", RUN), ("linemod", LINEMOD)])
def test_the_old_preset_name_is_accepted_as_the_new_one_but_not_listed(stage, argv):
    from detect.pipeline import PRESETS
    ap = _parser("detect", stage)
    assert ap.parse_args(argv + ["--preset", "linemod-protocol"]).preset == "single-protocol"
    assert {p: ap.parse_args(argv + ["--preset", p]).preset for p in PRESETS} == {p: p for p in PRESETS}
    assert "linemod-protocol" not in ap.format_help()
    assert "single-protocol" in next(a for a in ap._actions if a.dest == "preset").help


# --- --set on the gen stages: under the flags, recorded with the output -------------------------
def test_gen_set_goes_under_the_view_flags():
    a = _parser("gen", "render-views").parse_args(["--model", "m.ply", "--out", "v", "--set", "crop_margin=5",
                                                    "level=3", "--level", "1"])
    conf = gen_cli._view_conf(a)
    assert (conf["crop_margin"], conf["level"]) == (5, 1)      # a flag given beside --set wins


def test_gen_set_goes_under_the_scene_flags_key_by_key():
    from gen import presets, scenes
    from gen.conf import overlay, parse_sets
    a = _parser("gen", "render-scenes").parse_args(["--out", "d", "--randomise", "--frames", "2", "--set",
                                                     "frames=7", "domain.walls=[0,0]", "layout.clutter=1"])
    flags, mode = presets.scene_overrides(a)
    conf = scenes.resolve(**overlay(parse_sets(a.set), flags))
    assert conf["frames"] == 2 and conf["domain"]["enabled"] is True and conf["domain"]["walls"] == [0, 0]
    assert conf["layout"]["clutter"] == 1 and mode == "new"


@pytest.mark.blender
def test_gen_render_views_records_what_set_set(tmp_path):
    from gen import procedural
    from gen.models import save_ply
    ply = tmp_path / "block.ply"
    save_ply(procedural.make("block"), ply)
    out = tmp_path / "v"
    assert gen_cli.main(["render-views", "--model", str(ply), "--out", str(out), "--level", "0", "--width", "160",
                         "--height", "120", "--K", "200", "200", "79.5", "59.5", "--set", "crop_margin=3",
                         "ambient=0.5"]) == 0
    conf = json.loads((out / "views.json").read_text())["config"]
    assert (conf["crop_margin"], conf["ambient"], conf["level"], conf["width"]) == (3, 0.5, 0, 160)


@pytest.mark.parametrize("script", ["render_views", "render_scenes"])
def test_the_blender_scripts_help_as_the_commands_do(script):
    """gen/render_views.py and gen/render_scenes.py, run in Blender, share gen's view and scene flags."""
    import importlib
    ap = importlib.import_module(f"gen.{script}").parser()
    assert help_problems(ap) == []
    lines = examples(ap.format_help())
    assert lines and all(f"gen/{script}.py -- " in line for line in lines)
    for line in lines:
        ap.parse_args(shlex.split(line.split(" -- ", 1)[1]))
