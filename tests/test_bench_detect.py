"""benchmarks/detect.py: codebooks timed on the same frames in turn, their sizes from their folders."""
from __future__ import annotations

import shutil

import numpy as np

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
                            "--rounds", "2", "--objects", "named", "--profile"]) == 0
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
    assert cells[1:5] == ["3", f"{n:,}", f"{size / n:.0f}", f"{size / 3 / 1e6:.1f}"]
    # MiB that loading added: measured, but for this tiny codebook (whose files and imports an earlier
    # test may have loaded already) it can round to 0 or even fall, so only its form is checked
    assert np.isfinite(float(cells[5]))
    # the same per entry, in bytes: equal up to the roundings of the two cells (to a MiB and to a byte)
    assert abs(float(cells[6]) - float(cells[5]) * 2**20 / n) <= 0.5 * 2**20 / n + 0.5
    assert 0 < float(cells[7]) <= float(cells[8]) < 600     # median and p90 times, in seconds, were measured
    assert "machine: " in out
    from detect.pipeline import PROFILE
    lines = out.splitlines()
    for stage, steps in PROFILE.items():                # the profile: every stage and sub-step a row of numbers
        row = [line for line in lines if line.startswith(f"| **{stage}** |")]
        assert len(row) == 1
        whole = [float(c.strip().strip("*")) for c in row[0].strip("|").split("|")[1:]]
        assert len(whole) == 2
        for k in steps:
            row = [line for line in lines if line.startswith(f"| {k} |")]
            assert len(row) == 1, k
            part = [float(c) for c in row[0].strip("|").split("|")[1:]]     # "-" (never timed) fails here
            assert all(0 <= x for x in part), k


def test_the_profiles_sub_steps_lie_within_their_stage(builtin_frame):
    """info['profile']: every sub-step of :data:`detect.pipeline.PROFILE` timed, none negative, and
    a stage's sub-steps together no longer than the stage (they run inside its span)."""
    from detect import Detector
    from detect.pipeline import PROFILE
    from gen.formats.bopscene import BopScene, find_scenes

    sc = BopScene(find_scenes(builtin_frame["dataset"])[0])
    f = sc.frame(sc.image_ids()[0])
    info: dict = {}
    Detector(builtin_frame["codebook"])(f["rgb"], f["depth"], f["K"], info=info)
    assert set(info["profile"]) == {k for steps in PROFILE.values() for k in steps}
    assert all(v >= 0 for v in info["profile"].values())
    for stage, steps in PROFILE.items():
        assert sum(info["profile"][k] for k in steps) <= info["timings"][stage] + 1e-6, stage


def test_a_scene_not_in_the_dataset_and_a_codebook_named_twice_are_refused(builtin_frame, capsys):
    from benchmarks import detect as bench_detect

    ds, cb = str(builtin_frame["dataset"]), str(builtin_frame["codebook"])
    with pytest.raises(SystemExit):
        bench_detect.main(["--codebook", cb, "--dataset", ds, "--scene", "999"])
    assert f"--scene 999: not in {ds}" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench_detect.main(["--codebook", cb, cb, "--dataset", ds])
    assert "a codebook named twice" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench_detect.main(["--codebook", cb, "--dataset", ds, "--frames", "0"])
    assert "--frames 0 --rounds 2: expected whole numbers >= 1" in capsys.readouterr().err
