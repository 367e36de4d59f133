"""A codebook's entries left in their memory-mapped shards (codebook.entrystore), the exact re-ranking
from them (codebook.rerank) and the memory check at opening (codebook.memory): on seeded synthetic shards."""
import numpy as np
import pytest

from codebook import memory
from codebook.entrystore import Entries
from codebook.rerank import EMPTY, inner_products
from codebook.shard import read_shard, write_shard
from gen.errors import FormatError, InputError

F = 16


def _arrays(rng, n, dtype=np.float32):
    f = rng.normal(size=(n, F))
    q = rng.normal(size=(n, 4))
    q[:, 0] = np.abs(q[:, 0])
    return {"features": (f / np.linalg.norm(f, axis=1, keepdims=True)).astype(dtype),
            "offsets": rng.normal(size=(n, 3)).astype(np.float32),
            "quaternions": (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
            "points": (rng.normal(size=(n, 3)) + [0, 0, 500]).astype(np.float32),
            "view_ids": rng.integers(0, 50, n).astype(np.int32), "pixels": rng.integers(0, 99, (n, 2)).astype(np.int32),
            "patch_px": rng.uniform(10, 30, n).astype(np.float32)}


@pytest.fixture()
def shards(tmp_path):
    """Four shard files of objects 3, 3, 7, 9 (sizes 40, 1, 25, 60, float32), memory-mapped, and the
    arrays they hold concatenated."""
    rng = np.random.default_rng(7)
    parts, objs, whole = [], [3, 3, 7, 9], []
    for i, (o, n) in enumerate(zip(objs, (40, 1, 25, 60))):
        a = _arrays(rng, n)
        write_shard(tmp_path / f"s{i}.safetensors", a, o, {})
        parts.append(read_shard(tmp_path / f"s{i}.safetensors")[1])
        whole.append(dict(a, obj_ids=np.full(n, o, np.int32)))
    cat = {k: np.concatenate([w[k] for w in whole]) for k in whole[0]}
    return Entries(parts, objs, F), cat


def test_columns_read_from_the_shards_equal_the_concatenated_arrays(shards):
    e, cat = shards
    assert len(e) == 126 and e.ranges == {3: (0, 41), 7: (41, 66), 9: (66, 126)}
    assert isinstance(e.parts[0]["features"], np.memmap)   # nothing read into memory at opening
    rows = np.random.default_rng(1).integers(0, 126, (7, 5))
    for k in e.keys():
        col = e[k]
        assert col.shape == cat[k].shape and col.dtype == cat[k].dtype and len(col) == 126
        np.testing.assert_array_equal(np.asarray(col), cat[k])
        np.testing.assert_array_equal(col[rows], cat[k][rows])           # any shape of rows, across parts
        np.testing.assert_array_equal(col[[-1, 0, 40, 41]], cat[k][[-1, 0, 40, 41]])
        for sl in (slice(0, 126), slice(30, 70), slice(40, 41), slice(50, 50), slice(100, None), slice(None, 5)):
            np.testing.assert_array_equal(col[sl], cat[k][sl])
        np.testing.assert_array_equal(col[cat["obj_ids"] != 7], cat[k][cat["obj_ids"] != 7])   # a mask
        assert int(np.asarray(col[3]).ravel()[0]) == int(np.asarray(cat[k][3]).ravel()[0])
    np.testing.assert_array_equal(e["points"][:, 2], cat["points"][:, 2])
    np.testing.assert_array_equal(e["points"][rows, 2], cat["points"][rows, 2])     # rows, then the column's axes
    np.testing.assert_array_equal(e["pixels"][[5, 70], 1:], cat["pixels"][[5, 70], 1:])
    assert e["features"][[5, 70], None].shape == cat["features"][[5, 70], None].shape == (2, 1, F)
    np.testing.assert_array_equal(e["points"][10:80, 1:], cat["points"][10:80, 1:])
    np.testing.assert_array_equal(e["obj_ids"] == 9, cat["obj_ids"] == 9)
    got = e.gather(("obj_ids", "offsets", "pixels"), rows)
    for k, v in got.items():
        np.testing.assert_array_equal(v, cat[k][rows])
    with pytest.raises(IndexError):
        e["features"][[126]]


def test_entries_of_whole_arrays_split_by_object_and_refuse_an_object_in_two_runs(shards):
    _, cat = shards
    e = Entries.from_arrays(cat)
    assert [len(p["features"]) for p in e.parts] == [41, 25, 60] and e.ranges == {3: (0, 41), 7: (41, 66), 9: (66, 126)}
    np.testing.assert_array_equal(np.asarray(e["offsets"]), cat["offsets"])
    mixed = {k: np.concatenate([v[:10], v[50:60], v[10:20]]) for k, v in cat.items()}   # object 3, 7, 3
    with pytest.raises(FormatError, match="object 3 are not contiguous"):
        Entries.from_arrays(mixed)
    empty = Entries.from_arrays({k: v[:0] for k, v in cat.items()})
    assert len(empty) == 0 and empty["features"].shape == (0, F) and empty.ranges == {}


def test_exact_inner_products_from_the_shards_equal_numpys(shards):
    e, cat = shards
    rng = np.random.default_rng(2)
    q = rng.normal(size=(30, F)).astype(np.float32)
    ids = rng.integers(-1, 126, (30, 9))
    ids[0] = -1
    got = inner_products(e, q, ids)
    want = np.einsum("qf,qkf->qk", q, cat["features"][np.maximum(ids, 0)])
    assert got.dtype == np.float32 and got.shape == ids.shape
    np.testing.assert_allclose(got[ids >= 0], want[ids >= 0], rtol=0, atol=1e-5)
    assert (got[ids < 0] == EMPTY).all()


def test_float16_shards_are_re_ranked_in_float32(tmp_path):
    rng = np.random.default_rng(3)
    a = _arrays(rng, 50, np.float16)
    write_shard(tmp_path / "h.safetensors", a, 1, {})
    e = Entries([read_shard(tmp_path / "h.safetensors")[1]], [1], F)
    q = rng.normal(size=(4, F)).astype(np.float32)
    ids = rng.integers(0, 50, (4, 6))
    want = np.einsum("qf,qkf->qk", q, a["features"].astype(np.float32)[ids])
    np.testing.assert_allclose(inner_products(e, q, ids), want, atol=1e-5)


def test_a_codebook_too_large_for_memory_is_refused_with_the_size_it_needs(monkeypatch):
    need = 3 * memory.GIB
    with pytest.raises(InputError, match=r"codebook X needs about 3.00 GiB of memory to open and this machine has "
                                         r"1.50 GiB available; buy more"):
        memory.check_fits("codebook X", need, "buy more", available=int(1.5 * memory.GIB))
    memory.check_fits("codebook X", need, "buy more", available=4 * memory.GIB)   # fits: nothing
    monkeypatch.setattr(memory, "available_bytes", lambda: None)
    memory.check_fits("codebook X", need, "buy more")   # unknown: nothing
    assert memory.open_bytes("/nonexistent", {"index": None, "shards": [{"entries": 1000}],
                                              "descriptor": {"feature_dim": 128}}) == 2 * 1000 * 128 * 4


def test_opening_counts_the_memory_of_an_index_rebuilt_when_the_stored_one_is_stale(tmp_path):
    from codebook import manifest as mf
    (tmp_path / "index.faiss").write_bytes(b"x")
    shards = [{"file": "a", "obj_id": 1, "entries": 1000, "bytes": 1, "sha256": "0" * 64}]
    m = {"index": {"file": "index.faiss", "bytes": 72_000, "shards": mf.shards_digest(shards)}, "shards": shards,
         "descriptor": {"feature_dim": 128}}
    assert memory.open_bytes(tmp_path, m) == 2 * 72_000
    m["index"]["shards"] = "f" * 64     # built from other shards: open rebuilds it from the features
    assert memory.open_bytes(tmp_path, m) == 2 * 1000 * 128 * 4


@pytest.mark.parametrize("dtype", [np.float32, np.float16])
def test_reranked_search_gives_the_exact_nearest_of_its_candidates(tmp_path, dtype):
    """Reranked over 3 shard parts: its k best are the candidates' exact best, largest inner product
    first; a base that returns fewer than k * refine candidates (ids -1) leaves -1 and EMPTY slots."""
    import faiss

    from codebook.rerank import Reranked
    rng = np.random.default_rng(4)
    parts, whole = [], []
    for i, n in enumerate((30, 7, 50)):
        a = _arrays(rng, n, dtype)
        write_shard(tmp_path / f"p{i}.safetensors", a, i + 1, {})
        parts.append(read_shard(tmp_path / f"p{i}.safetensors")[1])
        whole.append(a["features"].astype(np.float32))
    e = Entries(parts, [1, 2, 3], F)
    x = np.concatenate(whole)
    coarse = faiss.IndexFlatIP(F)        # a "base" whose own scores are thrown away: every id is re-scored
    coarse.add(np.round(x, 1))
    q = rng.normal(size=(40, F)).astype(np.float32)
    ip, ids = Reranked(coarse, e, 4).search(q, 5)
    _, cand = coarse.search(q, 20)
    exact = np.einsum("qf,qkf->qk", q, x[cand])
    want = np.take_along_axis(cand, np.argsort(-exact, axis=1, kind="stable")[:, :5], 1)
    np.testing.assert_array_equal(ids, want)
    np.testing.assert_allclose(ip, np.einsum("qf,qkf->qk", q, x[ids]), atol=1e-5)
    assert (np.diff(ip, axis=1) <= 1e-6).all()
    small = faiss.IndexFlatIP(F)
    small.add(x[:3])                      # 3 entries: 2 of the 5 slots stay empty
    ip, ids = Reranked(small, e, 4).search(q, 5)
    assert (ids[:, 3:] == -1).all() and (ip[:, 3:] == EMPTY).all() and set(ids[:, :3].ravel()) == {0, 1, 2}
