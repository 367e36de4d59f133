"""Staging and swap, the way ``codebook build``, ``merge`` and ``remove`` replace a codebook.

A command writes its new codebook into the sibling staging folder ``<parent>/.<name>.staging``
(:func:`open_staging`, marked by ``.staging.json`` {"command", "key"}: a killed run of the same
command, same key, continues in it; any other staging folder of ours is discarded; a foreign
folder in its place is refused). Unchanged shards, the index and ``views/`` of an existing
codebook are hard-linked in (:func:`carry`; a copy where links fail). When the staging folder is
complete, :func:`swap` renames the old codebook aside (``<parent>/.<name>.old``), renames the
staging folder in, and deletes the aside copy; :func:`recover`, run first by every command while
it holds the codebook's lock, completes or undoes a swap that a kill interrupted.
:func:`existing` says whether an output holds a codebook and refuses anything else (a file,
another ``manifest.json``, a non-empty folder without one, files no codebook command made), so
that nothing foreign is ever renamed or deleted.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

from gen.errors import FormatError, OutputError
from gen.formats.fileio import atomic_path, atomic_write_bytes

from . import manifest as mf

MARK = ".staging.json"   # in a staging folder: {"command", "key"}; removed just before the swap
OURS = {mf.NAME, "shards", "index.faiss", "build_log.json", "views", ".lock", MARK}   # what a codebook folder holds


def staging_path(output: Path) -> Path:
    return output.parent / f".{output.name}.staging"


def aside_path(output: Path) -> Path:
    return output.parent / f".{output.name}.old"


def _manifest_format(folder: Path):
    """The ``format`` of ``folder/manifest.json`` (None: no such file; '?': not a JSON object)."""
    p = folder / mf.NAME
    if not p.is_file():
        return None
    try:
        rec = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return "?"
    return rec.get("format", "?") if isinstance(rec, dict) else "?"


def _foreign(folder: Path) -> list[str]:
    """Entries of ``folder`` that a codebook command did not make (a codebook holds only OURS)."""
    return sorted(n for n in os.listdir(folder) if n not in OURS and not n.startswith(".tmp"))


def _ours(folder: Path) -> bool:
    """Whether ``folder`` (a staging or aside folder) is one a codebook command made."""
    return folder.is_dir() and not folder.is_symlink() and _manifest_format(folder) in (None, mf.FORMAT) \
        and not _foreign(folder)


def existing(output: Path, command: str) -> bool:
    """Whether ``output`` holds a codebook (False: absent or an empty folder). OutputError, the
    folder left untouched, for anything else: a file, a folder with some other ``manifest.json``,
    a non-empty folder without a manifest, a codebook holding files it did not make."""
    if not output.exists() and not output.is_symlink():
        return False
    if not output.is_dir():
        raise OutputError(f"{output}: not a folder; {command} writes a codebook folder: choose another --out")
    if not os.listdir(output):
        return False
    fmt = _manifest_format(output)
    if fmt is None:
        raise OutputError(f"{output}: not empty and holds no codebook manifest.json; {command} writes only into a "
                          f"new or empty folder or a codebook: choose another --out (the folder is left as it is)")
    if fmt != mf.FORMAT:
        raise OutputError(f"{output / mf.NAME}: not a patchvote codebook manifest (format {fmt!r}, expected "
                          f"{mf.FORMAT!r}); {output} is left as it is: choose another --out")
    foreign = _foreign(output)
    if foreign:
        raise OutputError(f"{output} holds {foreign[:3]}, which no codebook command made; move them out of the "
                          f"codebook folder first (they would not survive the rewrite)")
    return True


def recover(output: Path, log=None) -> None:
    """Complete or undo a swap a kill interrupted (call while holding the codebook's lock): an
    output missing but its aside copy there is completed from a finished staging folder, or
    restored from the aside copy; an aside copy left beside a swapped-in output is deleted."""
    log = sys.stderr if log is None else log
    aside, staging = aside_path(output), staging_path(output)
    if not aside.exists():
        return
    if not _ours(aside):
        raise OutputError(f"{aside}: a folder a codebook command did not make is in the way of {output}'s "
                          f"rewrite; move it away")
    if not output.exists():
        if staging.is_dir() and not (staging / MARK).exists() and _complete(staging):
            os.rename(staging, output)
            print(f"note: {output}: completed the swap a killed command left half done", file=log)
        else:
            os.rename(aside, output)
            print(f"note: {output}: restored from {aside}, which a killed command left", file=log)
    if aside.exists():
        shutil.rmtree(aside)


def _complete(folder: Path) -> bool:
    """Whether a staging folder holds a whole codebook (manifest, every shard, the index)."""
    try:
        m = mf.read(folder)
    except FormatError:
        return False
    rec = m.get("index") or {}
    return bool(rec.get("file")) and (folder / rec["file"]).is_file() and all(
        (folder / "shards" / s["file"]).is_file() for s in m["shards"])


def open_staging(output: Path, command: str, key: str | None = None) -> tuple[Path, bool]:
    """The staging folder of ``output``, ready to write in, and whether it was reused: one marked
    with the same command and key (a killed run of the same command) is continued; any other
    staging folder (ours) is discarded; a foreign folder in its place is refused."""
    st = staging_path(output)
    if st.exists() or st.is_symlink():
        try:
            mark = json.loads((st / MARK).read_text())
        except (OSError, UnicodeDecodeError, ValueError):
            mark = None
        if key is not None and mark == {"command": command, "key": key}:
            _sweep_temps(st)
            return st, True
        if not _ours(st):
            raise OutputError(f"{st}: a folder a codebook command did not make is in the way of {output}'s "
                              f"staging folder; move it away")
        shutil.rmtree(st)
    (st / "shards").mkdir(parents=True)
    atomic_write_bytes(st / MARK, json.dumps({"command": command, "key": key}).encode())
    return st, False


def _sweep_temps(folder: Path) -> None:
    """Delete the temp files (``.tmp*``) a killed writer left anywhere in ``folder``: called on a
    staging folder that is about to be continued, while its codebook's lock is held, so no live
    writer owns them; left alone they would be swapped into the codebook."""
    for d, dirs, files in os.walk(folder):
        for n in [n for n in dirs if n.startswith(".tmp")]:
            shutil.rmtree(Path(d) / n, ignore_errors=True)
            dirs.remove(n)
        for n in files:
            if n.startswith(".tmp"):
                (Path(d) / n).unlink(missing_ok=True)


def _link(src: Path, dst: Path) -> None:
    """Hard-link ``src`` to ``dst`` (a copy through a temp file where links fail); kept if there."""
    if dst.exists():
        return
    try:
        os.link(src, dst)
    except OSError:
        with atomic_path(dst) as tmp:
            shutil.copyfile(src, tmp)


def carry(source: Path, staging: Path, shards: list[str], index: dict | None = None, views: bool = True,
          skip_views: tuple = ()) -> None:
    """Link the unchanged parts of codebook ``source`` into ``staging``: the shard files named, the
    index file of record ``index``, and (views) its ``views/`` tree (views rendered from meshes)
    but for the object folders named in ``skip_views`` (objects rendered again)."""
    for f in shards:
        _link(source / "shards" / f, staging / "shards" / f)
    if index and (source / index["file"]).is_file():
        _link(source / index["file"], staging / index["file"])
    if views and (source / "views").is_dir():
        for d, _, files in os.walk(source / "views"):
            rel = Path(d).relative_to(source)
            if len(rel.parts) > 1 and rel.parts[1] in skip_views:
                continue
            (staging / rel).mkdir(parents=True, exist_ok=True)
            for f in files:
                if f != ".lock" and not f.startswith(".tmp"):
                    _link(Path(d) / f, staging / rel / f)


def swap(staging: Path, output: Path) -> None:
    """Replace ``output`` (absent, an empty folder or a codebook) by the finished ``staging``:
    rename the old aside, rename the staging folder in, delete the old (:func:`recover` finishes
    this after a kill)."""
    (staging / MARK).unlink(missing_ok=True)
    aside = aside_path(output)
    if output.exists():
        os.rename(output, aside)
    os.rename(staging, output)
    if aside.exists():
        shutil.rmtree(aside)
