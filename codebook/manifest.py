"""The codebook manifest: ``<codebook>/manifest.json``, the one file that says what a codebook holds.

::

    {"format": "patchvote-codebook", "format_version": 1,
     "descriptor": {"architecture", "feature_dim", "patch" (metric size, 32, channels,
                    normalisation), "features": "unit", "feature_dtype", "sha256", "weights"},
     "config": the resolved build configuration (codebook.build.DEFAULTS),
     "objects": {"<obj_id>": {"views": folder, "centre": [x, y, z] mm (model frame: the point
                 the votes point at), "diameter": mm, "views_used": n, "entries": n,
                 "shards": [file, ...]}},
     "shards": [{"file", "obj_id", "entries", "bytes", "sha256"}, ...]   (sorted by obj_id, file),
     "index": {"type", "params", "file", "sha256", "shards": digest of the shard records}}

Entry ids run over the shards in manifest order. The manifest is written atomically after each
shard, so an interrupted build leaves a manifest listing only shards that are complete.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from gen.errors import FormatError
from gen.formats.fileio import atomic_write_bytes

FORMAT = "patchvote-codebook"
FORMAT_VERSION = 1
NAME = "manifest.json"
DESCRIPTOR_KEYS = ("architecture", "feature_dim", "patch", "features", "feature_dtype", "sha256")


def empty(descriptor: dict, config: dict) -> dict:
    """A manifest with no objects yet."""
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "descriptor": descriptor, "config": config,
            "objects": {}, "shards": [], "index": None}


def read(folder) -> dict:
    """Read and check ``folder/manifest.json``; FormatError naming the file for a foreign,
    malformed or newer manifest."""
    path = Path(folder) / NAME
    if not path.is_file():
        raise FormatError(f"{path}: no codebook manifest; expected a folder made by 'codebook build'")
    try:
        m = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{path}: not valid JSON ({exc}); the manifest is corrupt: rebuild the codebook") from exc
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        got = m.get("format") if isinstance(m, dict) else type(m).__name__
        raise FormatError(f"{path}: not a patchvote codebook manifest (format {got!r}, expected {FORMAT!r})")
    if m.get("format_version") != FORMAT_VERSION:
        raise FormatError(f"{path}: codebook format version {m.get('format_version')!r}; this patchvote reads "
                          f"version {FORMAT_VERSION}: rebuild the codebook with this version")
    for key, typ in (("descriptor", dict), ("config", dict), ("objects", dict), ("shards", list)):
        if not isinstance(m.get(key), typ):
            raise FormatError(f"{path}: '{key}' must be a JSON {typ.__name__}, got {type(m.get(key)).__name__}")
    missing = [k for k in DESCRIPTOR_KEYS if k not in m["descriptor"]]
    if missing:
        raise FormatError(f"{path}: descriptor record lacks {missing}")
    for i, s in enumerate(m["shards"]):
        if not isinstance(s, dict) or not {"file", "obj_id", "entries", "bytes", "sha256"} <= set(s):
            raise FormatError(f"{path}: shards[{i}] must hold file, obj_id, entries, bytes and sha256; got {s!r}")
    return m


def write(folder, manifest: dict) -> Path:
    """Write the manifest atomically (shards sorted by object id and file)."""
    manifest["shards"] = sorted(manifest["shards"], key=lambda s: (int(s["obj_id"]), s["file"]))
    path = Path(folder) / NAME
    atomic_write_bytes(path, (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode())
    return path


def shards_digest(shards: list[dict]) -> str:
    """A digest of the shard records (files, entries, checksums), in manifest order: an index
    built from other shards carries another digest and is not trusted."""
    text = json.dumps([[s["file"], int(s["entries"]), s["sha256"]] for s in shards])
    return hashlib.sha256(text.encode()).hexdigest()


def differences(a: dict, b: dict) -> list[str]:
    """What makes two descriptor records incompatible (different model, F, patches, features)."""
    return [f"{k}: {a.get(k)!r} vs {b.get(k)!r}" for k in DESCRIPTOR_KEYS if a.get(k) != b.get(k)]
