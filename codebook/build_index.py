"""Building a codebook's stored index: whether the stored one matches its shards, and (re)building it
from the shards' features (:mod:`codebook.index` makes the faiss index itself). Used by
``codebook build``, ``merge`` and ``remove`` (:mod:`codebook.build`, :mod:`codebook.maintain`)."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from . import index as cbindex
from . import manifest as mf



def index_current(output: Path, m: dict) -> bool:
    """Whether ``output``'s stored index was built from manifest ``m``'s shards with its settings."""
    digest = mf.shards_digest(sorted(m["shards"], key=lambda s: (int(s["obj_id"]), s["file"])))
    rec = m.get("index")
    total = sum(int(s["entries"]) for s in m["shards"])
    want = cbindex.resolved(m["config"]["index"], total)
    params = dict(rec.get("params") or {}) if rec else {}
    if params.get("type") in cbindex.IVF_TYPES and "quantizer" not in params:
        params["quantizer"] = "flat"   # recorded before the setting existed: every quantizer was exact
    return bool(rec and rec.get("shards") == digest and (output / rec["file"]).is_file()
                and cbindex.check_conf(params) == want
                # a fixed-cell index records where it re-ranks; one recorded before that holds its own copy
                and (want["type"] not in cbindex.FIXED_CELLS or rec.get("rerank", "copy") == want["rerank"]))


def write_index(output: Path, m: dict, log=None) -> None:
    """(Re)build the index over the manifest's shards unless the stored one matches them."""
    log = sys.stderr if log is None else log

    if index_current(output, m):
        mf.write(output, m)
        return
    digest = mf.shards_digest(sorted(m["shards"], key=lambda s: (int(s["obj_id"]), s["file"])))
    m["index"] = None
    mf.write(output, m)   # shards sorted, index cleared: the codebook opens without an index
    feats = shard_features(output, m)
    t0 = time.time()
    conf = cbindex.resolved(m["config"]["index"], len(feats))
    idx = cbindex.build(feats, conf, refine_copy=conf["rerank"] == "copy")
    del feats
    nbytes, sha = cbindex.save(idx, output / "index.faiss")
    m["index"] = {"type": conf["type"], "params": conf,
                  "file": "index.faiss",
                  "bytes": nbytes, "sha256": sha, "shards": digest, "entries": int(idx.ntotal)}
    if conf["type"] in cbindex.FIXED_CELLS:
        m["index"]["rerank"] = conf["rerank"]
    mf.write(output, m)
    print(f"build: index {m['index']['type']} over {idx.ntotal} entries in {time.time() - t0:.1f} s", file=log)


def shard_features(output: Path, m: dict):
    """(N, F) float32: the features of manifest ``m``'s shards in its order, each shard checked
    as :meth:`codebook.search.Codebook.open` checks it (size, sha256, header, values), without
    building the in-memory index an open codebook without a stored one would build."""
    import numpy as np

    from .verify import check_shard

    parts = [np.asarray(check_shard(output, m, s, sha=True, values=True)["features"], np.float32)
             for s in m["shards"]]
    F = int(m["descriptor"]["feature_dim"])
    return np.concatenate(parts) if parts else np.zeros((0, F), np.float32)
