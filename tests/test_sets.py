"""The fixed benchmark sets: made by benchmarks/sets.py, refused by training."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from codebook import pool
from gen.errors import InputError

REPO = Path(__file__).resolve().parents[1]


def test_pool_refuses_benchmark_sets_and_semireal_eval_splits(tmp_path):
    root = tmp_path / "sets" / "occlusion"
    (root / "test" / "000003").mkdir(parents=True)
    (root / "benchmark_set.json").write_text(json.dumps({"name": "occlusion"}))
    for where in (root, root / "test", root / "test" / "000003"):
        with pytest.raises(InputError, match="benchmark set .*never used in training"):
            pool.find_frames([where])
    real = tmp_path / "lmo_real_eval"
    (real / "test" / "000002").mkdir(parents=True)
    for split in ("eval", "all"):
        (real / "split.json").write_text(json.dumps({"split": split}))
        with pytest.raises(InputError, match=f"split '{split}'.*only the 'train' split"):
            pool.find_frames([real / "test" / "000002"])
    (real / "split.json").write_text(json.dumps({"split": "train"}))
    pool.refuse_benchmark(real / "test" / "000002")  # the training split may be pooled


def test_pool_command_names_the_benchmark_set(tmp_path):
    root = tmp_path / "lm13"
    root.mkdir()
    (root / "benchmark_set.json").write_text("{}")
    r = subprocess.run([sys.executable, "-m", "codebook.cli", "pool", "--inputs", str(root), "--out", str(tmp_path / "p.npy")],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and "benchmark set" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "p.npy").exists()
    # the old entry point says where the command went instead of doing nothing
    r = subprocess.run([sys.executable, "-m", "codebook.pool", "--inputs", str(root), "--out", str(tmp_path / "p.npy")],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 1 and "run 'codebook pool' instead" in r.stderr


@pytest.mark.slow
@pytest.mark.blender
def test_tiny_sets_are_made_resumed_and_counted(tiny_sets):
    from gen.formats import bop
    out = tiny_sets  # made by benchmarks/sets.py --tiny (conftest)
    cmd = [sys.executable, "benchmarks/sets.py", "--out", str(out), "--tiny"]
    want = {"lm13": 13, "tejani": 3, "occlusion": 2, "lmo-semireal": 3}
    for name, n in want.items():
        root = out / f"{name}-tiny"
        rec = json.loads((root / "benchmark_set.json").read_text())
        assert rec["frames"] == n and rec["tiny"] is True
        scene = next((root / "test").iterdir())
        gt = bop.read_scene_gt(scene / "scene_gt.json")
        assert len(gt) == n
        if name == "lm13":  # one target per frame, each of the 13 objects once
            assert sorted(e[0]["obj_id"] for e in gt.values()) == [1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15]
        if name == "tejani":
            assert all(len(v) == 4 and len({e["obj_id"] for e in v}) == 1 for v in gt.values())
        if name == "occlusion":
            assert all(sorted(e["obj_id"] for e in v) == [1, 5, 6, 8, 9, 10, 11, 12] for v in gt.values())
            meta = json.loads((scene / "scene_meta.json").read_text())
            assert meta["config"]["domain"]["enabled"] and all(f["walls"] >= 1 for f in meta["frames"].values())
            # the sets keep the camera roll they were defined with, not the randomisation's wider default
            assert meta["config"]["domain"]["roll"] == [-5.0, 5.0]
        with pytest.raises(InputError, match="benchmark set"):
            pool.find_frames([root])
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0 and r.stdout.count("done already") == 4
    seeds = {json.loads((out / f"{n}-tiny" / "benchmark_set.json").read_text())["seed"] for n in want}
    assert len(seeds) == 4  # a seed of its own per set
