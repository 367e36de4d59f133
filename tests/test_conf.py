"""The one conf merge (gen.conf) and the one CLI wrapper (gen.command)."""
import numpy as np
import pytest

from gen import command, conf, presets
from gen.errors import ConfError, FormatError, PatchvoteError


def test_merge_is_nested_names_unknown_keys_and_leaves_the_defaults_alone():
    base = {"a": 1, "group": {"x": 1.0, "y": [1, 2]}, "open": {}, "maybe": None}
    out = conf.merge(base, {"group": {"y": np.array([3, 4])}, "open": {"anything": 1}, "maybe": None, "a": None})
    assert out == {"a": 1, "group": {"x": 1.0, "y": [3, 4]}, "open": {"anything": 1}, "maybe": None}
    assert base["group"]["y"] == [1, 2] and base["open"] == {}
    with pytest.raises(ConfError, match=r"unknown thing setting 'group\.z'; expected one of \['x', 'y'\]"):
        conf.merge(base, {"group": {"z": 1}}, "thing")
    with pytest.raises(ConfError, match=r"'group': expected an object of settings"):
        conf.merge(base, {"group": 3})
    with pytest.raises(ConfError, match="expected a JSON object"):
        conf.merge(base, [1, 2])


def test_resolve_applies_the_preset_then_the_overrides():
    c = conf.resolve({"level": 2, "hemisphere": False}, {"paper": {"level": 3, "hemisphere": True}}, "paper",
                     {"level": 1}, "render")
    assert c == {"level": 1, "hemisphere": True}
    with pytest.raises(ConfError, match=r"unknown render preset 'nope'; expected one of \['paper'\]"):
        conf.resolve({}, {"paper": {}}, "nope", None, "render")
    # both rendering stages follow it: --preset names a partial configuration
    assert presets.resolve("paper")["level"] == 3
    s = presets.resolve_scenes("lm", layout={"clutter": 2})
    assert s["preset"] == "lm" and s["layout"]["targets"] == 1 and s["layout"]["clutter"] == 2


def test_parse_sets_reads_json_strings_and_nested_keys():
    assert conf.parse_sets(["lr=0.001", "w=[8,16]", "p=a/b.safetensors", "depth.axial.scale=2"]) == {
        "lr": 0.001, "w": [8, 16], "p": "a/b.safetensors", "depth": {"axial": {"scale": 2}}}
    with pytest.raises(ConfError, match="'foo': expected KEY=VALUE"):
        conf.parse_sets(["foo"])
    # null would keep a preset's value without a word (None means "not given" to merge): refused, named
    for item in ("max_per_object=null", 'filtering={"max_candidates": null}', "w=[1,null]"):
        with pytest.raises(ConfError, match=r"null cannot be set.*leave \S+ out"):
            conf.parse_sets([item])
    assert conf.parse_sets(['name="null"']) == {"name": "null"}     # the string is a string


def test_run_turns_bad_input_into_one_line_and_exit_2_and_keeps_bugs_loud(capsys):
    def bad():
        raise FormatError("x.png: truncated\nsecond line")

    assert command.run("prog", bad) == 2
    assert capsys.readouterr().err == "prog: error: x.png: truncated\n"
    assert command.run("prog", lambda: (_ for _ in ()).throw(FileNotFoundError("no such file: y"))) == 2
    assert "prog: error: no such file: y" in capsys.readouterr().err
    assert command.run("prog", lambda: 3) == 3 and command.run("prog", lambda: None) == 0
    with pytest.raises(ZeroDivisionError):
        command.run("prog", lambda: 1 / 0)
    assert issubclass(ConfError, PatchvoteError) and issubclass(ConfError, ValueError)
