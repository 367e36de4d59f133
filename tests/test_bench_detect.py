"""benchmarks/detect.py: codebooks timed on the same frames in turn, their sizes from their folders."""
from __future__ import annotations

import shutil

import pytest


def test_each_codebook_detects_every_frame_each_round_and_its_size_is_its_folders(tmp_path, builtin_frame,
                                                                                  monkeypatch, capsys):
    import detect
    from benchmarks import detect as bench_detect
    from codebook.search import Codebook
    from gen.formats.bopscene import BopScene, find_scenes

    a, b = builtin_frame["codebook"], tmp_path / "cb-copy"
    shutil.copytree(a, b)
    calls = []
    call = detect.Detector.__call__

    def spy(self, rgb, depth, K, objects=None, info=None):
        calls.append((id(self), objects))
        return call(self, rgb, depth, K, objects=objects, info=info)

    monkeypatch.setattr(detect.Detector, "__call__", spy)
    assert bench_detect.main(["--codebook", str(a), str(b), "--dataset", str(builtin_frame["dataset"]),
                            "--rounds", "2", "--objects", "named"]) == 0
    sc = BopScene(find_scenes(builtin_frame["dataset"])[0])
    frames = sc.image_ids()
    named = [sorted({g["obj_id"] for g in sc.gt[im]}) for im in frames]
    # one warm-up each, then 2 rounds of every frame, codebook a's round before b's
    assert len(calls) == 2 + 2 * 2 * len(frames)
    assert [o for _, o in calls[2:]] == named * 4
    who = [i for i, _ in calls[2:]]
    assert who[0] != who[len(frames)] and who[0] == who[2 * len(frames)]
    out = capsys.readouterr().out
    n = len(Codebook.open(a))
    size = sum(p.stat().st_size for p in a.rglob("*") if p.is_file())
    rows = [line for line in out.splitlines() if line.startswith(f"| {a} |")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cells[1:4] == ["3", f"{n:,}", f"{size / n:.0f}"]
    assert float(cells[5]) > 0                        # loading it took memory
    assert 0 < float(cells[7]) <= float(cells[8]) < 600     # median and p90 times, in seconds, were measured
    assert "machine: " in out


def test_a_scene_not_in_the_dataset_and_a_codebook_named_twice_are_refused(builtin_frame, capsys):
    from benchmarks import detect as bench_detect

    ds, cb = str(builtin_frame["dataset"]), str(builtin_frame["codebook"])
    with pytest.raises(SystemExit):
        bench_detect.main(["--codebook", cb, "--dataset", ds, "--scene", "999"])
    assert f"--scene 999: not in {ds}" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench_detect.main(["--codebook", cb, cb, "--dataset", ds])
    assert "a codebook named twice" in capsys.readouterr().err
