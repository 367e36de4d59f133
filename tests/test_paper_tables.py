"""benchmarks/paper_tables.py: the report names what is missing, and on the
tiny sets it measures every part, writes its tables and plots, and reuses what it measured."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks import paper_tables  # noqa: E402


def _args(tmp_path, *extra):
    return ["--sets", str(tmp_path / "sets"), "--views", str(tmp_path / "views"), "--weights",
            str(tmp_path / "weights"), "--work", str(tmp_path / "work"), "--report", str(tmp_path / "report"), *extra]


def test_a_missing_set_is_named_with_the_command_that_makes_it(tmp_path):
    rc = paper_tables.main(_args(tmp_path, "--parts", "lm13", "bop"))
    assert rc == 1
    md = (tmp_path / "report" / "paper_tables.md").read_text()
    sets = tmp_path / "sets"
    assert f"benchmark set 'lm13' is missing ({sets / 'lm13'}/benchmark_set.json not found)" in md
    assert f"`.venv/bin/python benchmarks/sets.py --out {sets} --sets lm13`" in md
    assert "benchmark set 'occlusion' is missing" in md  # bop needs occlusion first
    assert "| lm13 LineMOD-protocol rate, mean over the objects (%) | not measured |" in md
    rep = json.loads((tmp_path / "report" / "paper_tables.json").read_text())
    assert set(rep) == {"lm13", "bop"} and all("result" not in v for v in rep.values())


def test_missing_views_are_named_with_the_render_command(tmp_path):
    root = tmp_path / "sets" / "tejani"
    root.mkdir(parents=True)
    (root / "benchmark_set.json").write_text(json.dumps({"name": "tejani", "objects": [1, 5]}))
    rc = paper_tables.main(_args(tmp_path, "--parts", "tejani"))
    assert rc == 1
    md = (tmp_path / "report" / "paper_tables.md").read_text()
    views = tmp_path / "views" / "obj_000001"
    assert f"no views of object 1 ({views}/views.json not found)" in md
    assert f"gen render-views --model ../shared/data/lmo/models/obj_000001.ply --out {views} --level 2" in md


@pytest.mark.slow
@pytest.mark.blender
def test_report_on_the_tiny_sets(tmp_path, tiny_sets, shared_data):
    from benchmarks._paper_parts import LMO_IDS
    views = tmp_path / "views"
    for oid in (1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15):
        src = shared_data / ("lmo/models" if oid in LMO_IDS else "lm_extra_models") / f"obj_{oid:06d}.ply"
        r = subprocess.run([str(REPO / ".venv/bin/gen"), "render-views", "--model", str(src), "--out",
                            str(views / f"obj_{oid:06d}"), "--level", "0"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr[-1500:]
    args = ["--sets", str(tiny_sets), "--views", str(views), "--weights", str(tmp_path / "weights"), "--work",
            str(tmp_path / "work"), "--report", str(tmp_path / "report"), "--tiny", "--subset", "2"]
    assert paper_tables.main(args) == 0
    rep = json.loads((tmp_path / "report" / "paper_tables.json").read_text())
    assert set(rep) == {"retrieval", "lm13", "tejani", "bop", "descriptors", "sweeps", "runtime"}
    rt = rep["runtime"]["result"]
    assert [v["frames"] for v in rt.values()] == [3, 3, 13]
    for v in rt.values():
        for m in ("ours", "linemod"):
            assert v[m]["total"] > 0 and v[m]["total"] >= v[m]["verification"]
    lm = rep["lm13"]["result"]
    assert sorted(map(int, lm["ours"]["per_object"])) == [1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15]
    assert lm["ours"]["targets"] == lm["linemod"]["targets"] == 13   # both methods on the same frames
    for m in ("ours", "linemod"):
        assert 0 <= lm[m]["rate"] <= 1 and lm[m]["speed"]["frames"] == 13
        assert rep["tejani"]["result"][m]["frames"] == 3
        assert rep["tejani"]["result"][m]["tp"] + rep["tejani"]["result"][m]["fn"] == 12  # 4 instances x 3 frames
    for name in ("occlusion", "lmo-semireal"):
        for setting in ("known", "open"):
            b = rep["bop"]["result"][name][setting]
            assert 0 <= b["AR"] <= 1 and abs(b["AR"] - (b["AR_VSD"] + b["AR_MSSD"] + b["AR_MSPD"]) / 3) < 1e-9
    d = rep["descriptors"]["result"]
    assert list(d["rows"]) == ["shipped_cae128"] and len(d["missing"]) == 12 and d["images"] == [0, 1]
    assert [x["value"] for x in rep["sweeps"]["result"]["k"]] == [1, 2, 3, 5, 8]
    md = (tmp_path / "report" / "paper_tables.md").read_text()
    for title in ("## Targets", "## Retrieval", "## LineMOD protocol on `lm13`", "## Multi-instance F1",
                  "## Runtime per stage", "## BOP average recall", "## Descriptors", "## Parameter sweeps"):
        assert title in md
    assert "real RGB" in md and "not trained" in md
    for png in ("lm13.png", "retrieval.png", "sweeps.png"):
        assert (tmp_path / "report" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a second run reuses every part (even with the work folder gone: from the report's own JSON)
    import shutil
    shutil.rmtree(tmp_path / "work")
    assert paper_tables.main(args) == 0
    again = json.loads((tmp_path / "report" / "paper_tables.json").read_text())
    assert again == rep
    assert not (tmp_path / "work").exists() or not any((tmp_path / "work").rglob("*.csv"))
    # a descriptor row is kept only for the frames it was measured on: one recorded on another tejani
    # (other ground truth) is measured again
    gt = d["set_gt_sha256"]
    assert len(gt) == 64 and d["rows"]["shipped_cae128"]["set_gt_sha256"] == gt
    assert rep["descriptors"]["settings"]["tejani_gt_sha256"] == gt
    other = json.loads((tmp_path / "report" / "paper_tables.json").read_text())
    other["descriptors"]["settings"]["tejani_gt_sha256"] = "0" * 64
    other["descriptors"]["result"]["rows"]["shipped_cae128"].update(set_gt_sha256="0" * 64, f1=-1.0)
    (tmp_path / "report" / "paper_tables.json").write_text(json.dumps(other))
    shutil.rmtree(tmp_path / "work", ignore_errors=True)
    assert paper_tables.main(args + ["--parts", "descriptors"]) == 0
    row = json.loads((tmp_path / "report" / "paper_tables.json").read_text())["descriptors"]["result"]["rows"]
    assert row["shipped_cae128"]["set_gt_sha256"] == gt and row["shipped_cae128"]["f1"] == d["rows"]["shipped_cae128"]["f1"]
    # a part measured with other default weights than today's is measured again, and says which it used
    assert rep["lm13"]["descriptor"] == rep["lm13"]["settings"]["descriptor"] == paper_tables.default_descriptor()
    other = json.loads((tmp_path / "report" / "paper_tables.json").read_text())
    other["lm13"]["settings"]["descriptor"] = "cae128.safetensors (daf4414a2125)"
    other["lm13"]["result"]["ours"]["rate"] = -1.0
    (tmp_path / "report" / "paper_tables.json").write_text(json.dumps(other))
    shutil.rmtree(tmp_path / "work", ignore_errors=True)
    assert paper_tables.main(args + ["--parts", "lm13"]) == 0
    lm13 = json.loads((tmp_path / "report" / "paper_tables.json").read_text())["lm13"]
    assert lm13["result"]["ours"]["rate"] == lm["ours"]["rate"] and lm13["descriptor"] == rep["lm13"]["descriptor"]
    md = (tmp_path / "report" / "paper_tables.md").read_text()
    assert f"| {paper_tables.default_descriptor()} |" in md


def test_the_default_weights_are_named_by_their_checksum():
    from codebook.descriptors import DEFAULT_WEIGHTS
    from gen.formats.fileio import sha256_file

    assert paper_tables.default_descriptor() == f"{DEFAULT_WEIGHTS.name} ({sha256_file(DEFAULT_WEIGHTS)[:12]})"
    assert paper_tables.weights_named(sha256_file(DEFAULT_WEIGHTS)) == f"`{DEFAULT_WEIGHTS.name}`"
    assert paper_tables.weights_named("ab" * 32) == "weights of sha256 abababababab (no longer shipped)"
