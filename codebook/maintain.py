"""Checking and reshaping built codebooks: ``verify`` (:mod:`codebook.verify`), ``merge`` and ``remove``.

``merge`` and ``remove`` check all their inputs first, write the new codebook into a staging
folder beside the output and swap it in when complete (:mod:`codebook.staging`), holding the same
lock as ``codebook build`` (the sibling file ``<codebook>.lock``), so a codebook is whole at every
instant and a failure leaves the old one as it was.
"""
from __future__ import annotations

import sys
from pathlib import Path

from gen.errors import FormatError, InputError, OutputError
from gen.formats.lock import output_lock

from . import manifest as mf
from .build import write_index
from .shard import read_shard
from .staging import aside_path, carry, existing, open_staging, recover, swap
from .verify import verify  # noqa: F401  (codebook verify: codebook.verify, kept importable from here)


def merge(sources: list, output, log=None) -> Path:
    """Join codebooks of the same descriptor and patch settings into a new folder ``output``.
    Refuses (naming the difference) other descriptors or settings and objects present twice;
    every source shard's sha256 and its ``obj_id`` inside are checked before anything is written,
    and the result appears whole (staging and swap, :mod:`codebook.staging`) or not at all."""
    log = sys.stderr if log is None else log
    output = Path(output).resolve()
    if len(sources) < 2:
        raise InputError("merge needs at least two codebooks")
    if existing(output, "codebook merge"):
        raise OutputError(f"{output} already holds a codebook; merge into a new folder")
    books = [(Path(s).resolve(), mf.read(s)) for s in sources]
    first_dir, first = books[0]
    out = mf.empty(first["descriptor"], dict(first["config"]))
    files: dict[str, Path] = {}
    for d, m in books:
        diff = mf.differences(first["descriptor"], m["descriptor"])
        a, b = mf.entry_settings(first["config"]), mf.entry_settings(m["config"])
        diff += [f"{k}: {a[k]!r} vs {b[k]!r}" for k in mf.ENTRY_KEYS if a[k] != b[k]]
        if diff:
            raise InputError(f"{first_dir} and {d} differ ({'; '.join(diff)}); only codebooks of one descriptor and "
                             f"patch settings can be merged")
        twice = sorted(set(m["objects"]) & set(out["objects"]), key=int)
        if twice:
            raise InputError(f"{d}: objects {twice} are also in another of the codebooks; remove them from one "
                             f"first (codebook remove)")
        for s in m["shards"]:
            p = d / "shards" / s["file"]
            if s["file"] in files:
                raise InputError(f"{p}: a shard of that name comes from {files[s['file']]} too; the manifests of "
                                 f"{first_dir} and {d} overlap: run codebook verify on both")
            files[s["file"]] = d
            meta, _ = read_shard(p, s["sha256"])   # never copy a corrupt shard
            if meta.get("obj_id") != str(int(s["obj_id"])):
                raise FormatError(f"{p}: holds object {meta.get('obj_id')}, but {d / mf.NAME} lists it as object "
                                  f"{s['obj_id']}; run codebook verify on {d}")
        out["objects"].update(m["objects"])
        out["shards"] += m["shards"]
    with output_lock(output, "codebook merge", is_file=True, log=log):
        recover(output, log)
        if existing(output, "codebook merge"):
            raise OutputError(f"{output} already holds a codebook; merge into a new folder")
        staging, _ = open_staging(output, "codebook merge")
        for d, m in books:
            carry(d, staging, [s["file"] for s in m["shards"]], views=False)
        write_index(staging, out, log)
        swap(staging, output)
    print(f"merge: {len(out['objects'])} objects from {len(books)} codebooks -> {output}", file=log)
    return output


def remove(folder, objects: list[int], log=None) -> Path:
    """Remove ``objects`` from codebook ``folder``: a new codebook without them is written beside
    it and swapped in (:mod:`codebook.staging`), its other shards hard-linked, its index rebuilt.
    Refuses an id given twice, an unknown id, removing every object, and a manifest whose record
    of a removed object names a shard that is not that object's (by the manifest's shard list
    and by the ``obj_id`` inside the shard)."""
    from gen.formats.bop import check_object_id

    log = sys.stderr if log is None else log
    folder = Path(folder).resolve()
    seen = set()
    for o in objects:
        check_object_id(o, "--objects")
        if o in seen:
            raise InputError(f"--objects: object {o} given twice; give each object once")
        seen.add(o)
    if not aside_path(folder).is_dir():   # (a swap a kill left half done is recovered under the lock)
        mf.read(folder)   # a folder that is no codebook is named before a lock is made beside it
    with output_lock(folder, "codebook remove", is_file=True, log=log):
        recover(folder, log)
        return _remove(folder, [int(o) for o in objects], log)


def removable_shards(folder: Path, m: dict, objects: list[int]) -> set[str]:
    """The shard files of ``objects``: every file their records name must be listed for that
    object in the manifest's shard list and carry its id inside (FormatError naming the manifest
    and the shard otherwise), and every shard listed for them must be named by their records."""
    path = folder / mf.NAME
    listed = {s["file"]: int(s["obj_id"]) for s in m["shards"]}
    files = set()
    for o in objects:
        named = m["objects"][str(o)].get("shards", [])
        for f in named:
            p = folder / "shards" / f
            if listed.get(f) != o:
                raise FormatError(f"{path}: object {o}'s record names shard {p}, which the shard list gives to "
                                  f"object {listed.get(f)}; the manifest is inconsistent: nothing removed (run "
                                  f"codebook verify, rebuild the codebook)")
            if p.is_file():
                meta, _ = read_shard(p)
                if meta.get("obj_id") != str(o):
                    raise FormatError(f"{path}: object {o}'s record names shard {p}, which holds object "
                                      f"{meta.get('obj_id')}; the manifest is inconsistent: nothing removed (run "
                                      f"codebook verify, rebuild the codebook)")
            files.add(f)
        stray = sorted(f for f, oid in listed.items() if oid == o and f not in named)
        if stray:
            raise FormatError(f"{path}: shards {stray} are listed for object {o} but its record does not name them; "
                              f"the manifest is inconsistent: nothing removed (run codebook verify)")
    return files


def _remove(folder: Path, objects: list[int], log) -> Path:
    m = mf.read(folder)
    missing = [o for o in objects if str(o) not in m["objects"]]
    if missing:
        raise InputError(f"objects {missing} are not in {folder} (it holds {sorted(int(k) for k in m['objects'])})")
    if len(objects) == len(m["objects"]):
        raise InputError(f"removing objects {objects} would leave {folder} empty; delete the folder instead")
    files = removable_shards(folder, m, objects)
    for o in objects:
        del m["objects"][str(o)]
    m["shards"] = [s for s in m["shards"] if s["file"] not in files]
    m["index"] = None
    staging, _ = open_staging(folder, "codebook remove")
    carry(folder, staging, [s["file"] for s in m["shards"]])
    write_index(staging, m, log)
    swap(staging, folder)
    print(f"remove: {len(objects)} objects removed from {folder}; {len(m['objects'])} left", file=log)
    return folder
