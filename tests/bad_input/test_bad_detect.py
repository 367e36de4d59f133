"""Bad detector inputs: ``detect`` flags and stages, results CSVs and datasets of ``detect eval``."""
from __future__ import annotations

import pytest
from conftest import ascii_ply, cli_error, write

from detect import cli as detect_cli

ROW = "1,2,1,0.5,1 0 0 0 1 0 0 0 1,0 0 700,0.1\n"
HEAD = "scene_id,im_id,obj_id,score,R,t,time\n"


def test_no_stage_and_an_unknown_stage(capsys):
    cli_error(capsys, detect_cli.main, [], "detect", "no stage given")
    cli_error(capsys, detect_cli.main, ["find"], "detect", "unknown stage 'find'")


def test_run_without_a_frame_or_dataset(tmp_path, capsys):
    cli_error(capsys, detect_cli.main, ["run", "--codebook", tmp_path, "--out", tmp_path / "o"], "detect run",
              "give --dataset DIR, or --rgb, --depth and --K")


def test_run_with_a_folder_that_is_no_codebook(scene, tmp_path, capsys):
    (tmp_path / "nocb").mkdir()
    cli_error(capsys, detect_cli.main, ["run", "--codebook", tmp_path / "nocb", "--dataset", scene, "--out",
                                        tmp_path / "o"], "detect run", tmp_path / "nocb" / "manifest.json")
    assert not (tmp_path / "o" / "results.csv").exists()


@pytest.mark.parametrize("text,words", [
    (None, "cannot read the results"), ("scene_id,im_id,obj_id\n", "missing columns ['score', 'R', 't', 'time']"),
    (HEAD + "1,2,1,0.5,1 0 0 0 1 0 0 0 1,0 0,0.1\n", "line 2: not a BOP result row"),
    (HEAD + "1,2,1,high,1 0 0 0 1 0 0 0 1,0 0 700,0.1\n", "line 2: not a BOP result row"),
    (HEAD + "1,2,1,0.5,1 0 0 0 1 0 0 0 2,0 0 700,0.1\n", "line 2: R is not a rotation"),
    (HEAD + "5,0,1,0.5,1 0 0 0 1 0 0 0 1,0 0 700,0.1\n", "frames are not in"),
])
def test_eval_refuses_bad_results(scene, tmp_path, capsys, text, words):
    write(scene.parents[1] / "models" / "obj_000001.ply", ascii_ply())   # the fixture's dataset has none
    f = tmp_path / "results.csv"
    if text is not None:
        f.write_text(text)
    line = cli_error(capsys, detect_cli.main, ["eval", "--results", f, "--dataset", scene.parents[1]], "detect eval", f)
    assert words in line
    assert not (tmp_path / "report.json").exists()


def test_eval_needs_the_models(scene, tmp_path, capsys):
    f = tmp_path / "results.csv"
    f.write_text(HEAD + ROW.replace("1,2,1", "0,0,1", 1))
    info = scene.parents[1] / "models" / "models_info.json"
    info.unlink()
    cli_error(capsys, detect_cli.main, ["eval", "--results", f, "--dataset", scene.parents[1], "--json",
                                        tmp_path / "report.json"], "detect eval", "no models/models_info.json")
    assert not (tmp_path / "report.json").exists()
