"""The codebook manifest: ``<codebook>/manifest.json``, the one file that says what a codebook holds.

::

    {"format": "patchvote-codebook", "format_version": 2,
     "descriptor": {"architecture", "feature_dim", "patch" (metric size, 32, channels,
                    normalisation), "features": "unit", "feature_dtype", "sha256", "weights"},
     "config": the resolved build configuration (codebook.build.DEFAULTS),
     "objects": {"<obj_id>": {"source": {"kind", "path", "sha256"} (what the object was built from),
                 "views": folder the entries were cut from ("" when it was a Ray worker's),
                 "views_sha256": sha256 of its views.json, "model_sha256": sha256 of its model.npz
                 (None where there was none), "centre": [x, y, z] mm (model frame: the point the
                 votes point at), "diameter": mm, "views_used": n, "entries": n,
                 "shards": [file, ...], and, in codebooks built since they were added: "name" (the
                 object's name: --names or its mesh's file stem), "obj_id_from" (where its id came
                 from: --ids, model_info.json, a BOP file name, a position), "mesh_sha256" (sha256
                 of the mesh file it was made from, None where unknown)}},
     "shards": [{"file", "obj_id", "entries", "bytes", "sha256"}, ...]   (sorted by obj_id, file),
     "index": None or {"type", "params", "file", "bytes", "sha256", "entries",
                       "shards": digest of the shard records (:func:`shards_digest`)},
     "digest": sha256 of the canonical JSON of everything else (:func:`digest`)}

The chain of trust: the manifest's digest covers every record; each shard record's sha256 covers
the shard's bytes, whose header repeats its obj_id; the index record's digest covers the shard
records with their obj_ids; each object record's checksums cover the views and the mesh the
detector verifies with. :func:`read` refuses a manifest that is malformed, out of range,
inconsistent or changed since it was written, one line naming the file and the key.

Entry ids run over the shards in manifest order. The manifest is written atomically after each
shard, so an interrupted build leaves a manifest listing only shards that are complete.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from gen.errors import FormatError
from gen.formats.fileio import atomic_write_bytes, sha256_file
from gen.formats.jsonfile import parse_json

from .manifest_check import check, shards_digest  # noqa: F401  (shards_digest: part of this module's API)

FORMAT = "patchvote-codebook"
FORMAT_VERSION = 2
NAME = "manifest.json"
DESCRIPTOR_KEYS = ("architecture", "feature_dim", "patch", "features", "feature_dtype", "sha256")
# Keys of ``config`` that change the entries of a shard: an object built with other values is another object.
ENTRY_KEYS = ("step", "feature_dtype", "shard_entries", "inplane")
# what a codebook built before a key existed was built with
ENTRY_KEY_BEFORE = {"inplane": [0.0]}


def entry_settings(config: dict) -> dict:
    """A codebook configuration's :data:`ENTRY_KEYS` values, a key absent from an older codebook's
    taken as what it was built with (:data:`ENTRY_KEY_BEFORE`)."""
    return {k: config.get(k, ENTRY_KEY_BEFORE.get(k)) for k in ENTRY_KEYS}


def empty(descriptor: dict, config: dict) -> dict:
    """A manifest with no objects yet."""
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "descriptor": descriptor, "config": config,
            "objects": {}, "shards": [], "index": None}


def object_record(source: dict, views, centre, diameter: float, views_used: int, entries: int,
                  shards: list[str], hashed=None, name: str | None = None, obj_id_from: str | None = None,
                  mesh_sha256: str | None = None) -> dict:
    """The manifest record of one built object (the one place it is made). source: {kind, path,
    sha256} of what it was built from; views: the views folder its entries were cut from ('' or
    None: none kept); centre (3,) mm; diameter mm; shards: its shard file names. Records the sha256
    of the folder's ``views.json`` and ``model.npz`` (None where absent) as they are now, read from
    ``hashed`` when the files are elsewhere while the record is made (views a build renders into its
    staging folder, recorded where they will be after the swap). name, obj_id_from, mesh_sha256:
    recorded where given (the module docstring)."""
    views_sha, model_sha = views_checksums(views if hashed is None else hashed)
    rec = {"source": dict(source), "views": str(views or ""), "views_sha256": views_sha, "model_sha256": model_sha,
           "centre": [float(x) for x in centre], "diameter": float(diameter), "views_used": int(views_used),
           "entries": int(entries), "shards": list(shards)}
    extra = {"name": name, "obj_id_from": obj_id_from, "mesh_sha256": mesh_sha256}
    return dict(rec, **{k: v for k, v in extra.items() if v is not None})


def object_name(manifest: dict, oid: int) -> str:
    """Object ``oid``'s name: the one its record holds, else (codebooks built before names were
    recorded) the stem of its source (mesh file or views folder), else ``str(oid)``."""
    rec = manifest["objects"][str(oid)]
    if isinstance(rec.get("name"), str) and rec["name"]:
        return rec["name"]
    path = (rec.get("source") or {}).get("path")
    stem = (Path(path).stem if rec["source"].get("kind") == "models" else Path(path).name) if path else ""
    return stem or str(oid)


def object_names(manifest: dict) -> dict[int, str]:
    """{obj_id: name} of every object of ``manifest`` (:func:`object_name`)."""
    return {int(o): object_name(manifest, int(o)) for o in sorted(manifest["objects"], key=int)}


def views_checksums(views) -> tuple[str | None, str | None]:
    """sha256 of ``views/views.json`` and ``views/model.npz`` as they are now (None where absent,
    both None for no folder)."""
    def sha(name):
        p = Path(views) / name if views else None
        return sha256_file(p) if p is not None and p.is_file() else None

    return sha("views.json"), sha("model.npz")


def digest(manifest: dict) -> str:
    """sha256 of the canonical JSON (sorted keys, no spaces) of ``manifest`` without its 'digest'."""
    body = {k: v for k, v in manifest.items() if k != "digest"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def recognised(folder) -> int | None:
    """The format version of the patchvote codebook manifest in ``folder`` (any version, checked no
    further), None when there is none or it is foreign: what ``--overwrite`` may remove (a version-1
    codebook too, as the refusal of one advises)."""
    try:
        m = parse_json((Path(folder) / NAME).read_bytes())
    except (OSError, ValueError):
        return None
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        return None
    v = m.get("format_version")
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def read(folder) -> dict:
    """Read and check ``folder/manifest.json``: FormatError, one line naming the file (and the key
    where one is wrong), for a foreign, malformed, older or newer manifest, a value of the wrong
    type or out of range, records that disagree with each other, or one changed since written."""
    path = Path(folder) / NAME
    if not path.is_file():
        raise FormatError(f"{path}: no codebook manifest; expected a folder made by 'codebook build'")
    try:
        m = parse_json(path.read_bytes())
    except ValueError as exc:   # not UTF-8, not JSON, an integer of > 4300 digits, too deep
        raise FormatError(f"{path}: not valid JSON ({exc}); the manifest is corrupt: rebuild the codebook") from None
    except OSError as exc:
        raise FormatError(f"{path}: cannot be read ({exc})") from None
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        got = m.get("format") if isinstance(m, dict) else type(m).__name__
        raise FormatError(f"{path}: not a patchvote codebook manifest (format {got!r}, expected {FORMAT!r})")
    version = m.get("format_version")
    if version == 1:
        raise FormatError(f"{path}: codebook format version 1, which records no checksums of the views, meshes "
                          f"and object ids; this patchvote reads version {FORMAT_VERSION}: rebuild the codebook "
                          f"with 'codebook build --overwrite'")
    if version != FORMAT_VERSION:
        raise FormatError(f"{path}: codebook format version {version!r}; this patchvote reads "
                          f"version {FORMAT_VERSION}: rebuild the codebook with this version")
    check(m, str(path))
    if m.get("digest") != digest(m):
        what = "has no digest" if "digest" not in m else "does not match its digest"
        raise FormatError(f"{path}: {what}: it was changed since 'codebook build' wrote it; never edit a manifest "
                          f"by hand: restore it, or rebuild the codebook (codebook build --overwrite)")
    return m


def write(folder, manifest: dict) -> Path:
    """Write the manifest atomically (shards sorted by object id and file, its digest updated),
    checked first as :func:`read` checks it (FormatError, nothing written)."""
    manifest["shards"] = sorted(manifest["shards"], key=lambda s: (int(s["obj_id"]), s["file"]))
    manifest["digest"] = digest(manifest)
    path = Path(folder) / NAME
    text = json.dumps(manifest, indent=1, sort_keys=True) + "\n"
    check(json.loads(text), str(path), "not written: a manifest read would refuse (a bug: please report it)")
    atomic_write_bytes(path, text.encode())
    return path


def differences(a: dict, b: dict) -> list[str]:
    """What makes two descriptor records incompatible (different model, F, patches, features)."""
    return [f"{k}: {a.get(k)!r} vs {b.get(k)!r}" for k in DESCRIPTOR_KEYS if a.get(k) != b.get(k)]
