"""Checking and reshaping built codebooks: ``verify`` (:mod:`codebook.verify`), ``merge`` and ``remove``.

Each changes a codebook folder only through its manifest and atomically written files, in the
order shard, then manifest, then index, so a codebook is consistent at every instant.
"""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

from gen.errors import ConfError, FormatError, InputError, OutputError
from gen.formats.fileio import atomic_path, sha256_file
from gen.formats.lock import output_lock

from . import index as cbindex
from . import manifest as mf
from .build import ENTRY_KEYS, write_index
from .shard import read_shard
from .verify import verify  # noqa: F401  (codebook verify: codebook.verify, kept importable from here)


def merge(sources: list, output, log=None) -> Path:
    """Join codebooks of the same descriptor and patch settings into a new folder ``output``.
    Refuses (naming the difference) other descriptors or settings and objects present twice."""
    log = sys.stderr if log is None else log
    output = Path(output).resolve()
    if (output / mf.NAME).exists():
        raise OutputError(f"{output} already holds a codebook; merge into a new folder")
    if len(sources) < 2:
        raise InputError("merge needs at least two codebooks")
    books = [(Path(s), mf.read(s)) for s in sources]
    first_dir, first = books[0]
    out = mf.empty(first["descriptor"], dict(first["config"]))
    for d, m in books:
        diff = mf.differences(first["descriptor"], m["descriptor"])
        diff += [f"{k}: {first['config'].get(k)!r} vs {m['config'].get(k)!r}" for k in ENTRY_KEYS
                 if first["config"].get(k) != m["config"].get(k)]
        if diff:
            raise InputError(f"{first_dir} and {d} differ ({'; '.join(diff)}); only codebooks of one descriptor and "
                             f"patch settings can be merged")
        twice = sorted(set(m["objects"]) & set(out["objects"]), key=int)
        if twice:
            raise InputError(f"{d}: objects {twice} are also in another of the codebooks; remove them from one "
                             f"first (codebook remove)")
        for s in m["shards"]:
            read_shard(d / "shards" / s["file"], s["sha256"])   # never copy a corrupt shard
        out["objects"].update(m["objects"])
        out["shards"] += m["shards"]
    with output_lock(output, "codebook merge", log=log):
        (output / "shards").mkdir(parents=True, exist_ok=True)
        for d, m in books:
            for s in m["shards"]:
                with atomic_path(output / "shards" / s["file"]) as tmp:
                    shutil.copyfile(d / "shards" / s["file"], tmp)
        write_index(output, out, log)
    print(f"merge: {len(out['objects'])} objects from {len(books)} codebooks -> {output}", file=log)
    return output


def remove(folder, objects: list[int], log=None) -> Path:
    """Remove ``objects`` from codebook ``folder`` (manifest first, then the shard files), then
    rebuild its index."""
    log = sys.stderr if log is None else log
    folder = Path(folder).resolve()
    mf.read(folder)   # a folder that is no codebook is named before a lock is made in it
    with output_lock(folder, "codebook remove", log=log):
        return _remove(folder, objects, log)


def _remove(folder: Path, objects: list[int], log) -> Path:
    m = mf.read(folder)
    missing = [o for o in objects if str(int(o)) not in m["objects"]]
    if missing:
        raise InputError(f"objects {missing} are not in {folder} (it holds {sorted(int(k) for k in m['objects'])})")
    files = [f for o in objects for f in m["objects"][str(int(o))]["shards"]]
    for o in objects:
        del m["objects"][str(int(o))]
    m["shards"] = [s for s in m["shards"] if s["file"] not in files]
    m["index"] = None
    mf.write(folder, m)
    for f in files:
        (folder / "shards" / f).unlink(missing_ok=True)
    write_index(folder, m, log)
    print(f"remove: {len(objects)} objects removed from {folder}; {len(m['objects'])} left", file=log)
    return folder
