"""gen catalogue: every refusal is one line naming the culprit, exit 2, and leaves nothing behind."""
import json

from conftest import cli_error

from gen import cli as gen_cli


def test_bad_catalogue_flags_and_folders_are_one_line_and_write_nothing(capsys, tmp_path):
    out = tmp_path / "cat"
    for flags, words in ((["--count", "0"], ("count=0",)), (["--set", "max_size=big"], ("max_size='big'",)),
                         (["--set", "colour=1"], ("colour",)), (["--seed", "-2"], ("seed=-2",))):
        cli_error(capsys, gen_cli.main, ["catalogue", "--out", out, *flags], "gen catalogue", *words)
    empty = tmp_path / "empty"
    empty.mkdir()
    cli_error(capsys, gen_cli.main, ["catalogue", "--out", out, "--models", empty], "gen catalogue", empty,
              "no obj_<id>.ply meshes")
    odd = tmp_path / "odd"
    odd.mkdir()
    (odd / "obj_12.ply").write_bytes(b"ply")
    cli_error(capsys, gen_cli.main, ["catalogue", "--out", out, "--models", odd], "gen catalogue",
              odd / "obj_12.ply", "obj_NNNNNN.ply")
    bad_info = tmp_path / "badinfo"
    bad_info.mkdir()
    (bad_info / "obj_000001.ply").write_bytes(b"ply")
    (bad_info / "models_info.json").write_text(json.dumps({"one": {"diameter": 1}}))
    cli_error(capsys, gen_cli.main, ["catalogue", "--out", out, "--models", bad_info], "gen catalogue",
              bad_info / "models_info.json", "'one'")
    assert not out.exists()
    theirs = tmp_path / "dataset"
    (theirs / "models").mkdir(parents=True)
    (theirs / "models" / "obj_000001.ply").write_bytes(b"theirs")
    cli_error(capsys, gen_cli.main, ["catalogue", "--out", theirs, "--count", "2"], "gen catalogue", theirs,
              "no catalogue.json")
    assert [p.name for p in (theirs / "models").iterdir()] == ["obj_000001.ply"]


def test_set_keys_are_not_overridden_by_flags_left_out(capsys, tmp_path):
    """--set count=2 seed=4 without --count or --seed: the catalogue has 2 objects of seed 4; a flag
    given beside wins."""
    assert gen_cli.main(["catalogue", "--out", str(tmp_path / "a"), "--set", "count=2", "seed=4"]) == 0
    rec = json.loads((tmp_path / "a" / "catalogue.json").read_text())
    assert rec["config"]["count"] == 2 and rec["config"]["seed"] == 4 and sorted(rec["objects"]) == ["1", "2"]
    assert gen_cli.main(["catalogue", "--out", str(tmp_path / "b"), "--set", "count=2", "--count", "3"]) == 0
    assert json.loads((tmp_path / "b" / "catalogue.json").read_text())["config"]["count"] == 3
    capsys.readouterr()
