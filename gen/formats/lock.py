"""One writer per output: a lock file created atomically, holding who writes and since when.

Blender-safe: standard library only. Every stage that writes a folder (render-views,
render-scenes, codebook pool, codebook train) runs its writes inside
``with output_lock(folder, what):``, which creates ``folder/.lock`` atomically (a hard link of a
complete temp file, which fails if the lock exists, as ``O_CREAT | O_EXCL`` does: of two writers
exactly one wins) holding JSON ``{"pid", "host", "started" (UTC ISO 8601),
"what"}``; the file is removed on exit. A second writer gets :class:`gen.errors.OutputError`
naming the folder, the holder and what to do. A lock left by a process that is gone (same host,
``os.kill(pid, 0)`` fails) is taken over with a note on ``log``. A lock from another host is never
taken over (its pid means nothing here): the message says to delete it.

Nesting: the host launcher takes the lock and starts the Blender script, which takes the same
lock again; it passes ``PATCHVOTE_LOCK_HOLDER=<its pid>`` in the environment, and a lock held by
that pid (the parent) is entered without taking it (and left in place on exit).
"""
from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time

from ..errors import OutputError
from .fileio import ensure_writable_dir

LOCK_NAME = ".lock"
HOLDER_ENV = "PATCHVOTE_LOCK_HOLDER"


def lock_path(target, is_file: bool = False) -> str:
    """The lock file of an output folder (``folder/.lock``) or of an output file (``file.lock``)."""
    target = os.path.abspath(os.fspath(target))
    return target + ".lock" if is_file else os.path.join(target, LOCK_NAME)


def read_lock(path) -> dict | None:
    """The holder record of lock file ``path`` ({'pid', 'host', 'started', 'what'}), None if the
    file is gone; a file that does not parse reads as {'pid': None, ...}."""
    try:
        with open(path, "rb") as fh:
            text = fh.read().decode("utf-8", "replace")
    except FileNotFoundError:
        return None
    try:
        rec = json.loads(text)
        if not isinstance(rec, dict):
            raise ValueError
    except ValueError:
        return {"pid": None, "host": None, "started": None, "what": None, "raw": text[:80]}
    return rec


def process_alive(pid) -> bool:
    """Whether process ``pid`` runs on this host (a process of another user counts as alive; a
    zombie, killed but not yet reaped by its parent, does not)."""
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:        # Linux: state after the ")" closing the command name
            if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                return False
    except (OSError, IndexError):
        pass
    return True


def _create(path: str, what: str) -> bool:
    """Create the lock file atomically with its whole record; False if it exists.

    The record goes to a temp file first, which is then hard-linked to ``path`` (``link`` fails
    if ``path`` exists, like ``O_CREAT | O_EXCL``, and a reader never sees a half-written lock)."""
    rec = {"pid": os.getpid(), "host": socket.gethostname(),
           "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "what": what}
    tmp = f"{path}.new-{os.getpid()}"
    fd = os.open(tmp, os.O_CREAT | os.O_TRUNC | os.O_WRONLY, 0o644)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(json.dumps(rec))
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise
        except OSError:  # a file system without hard links: exclusive create, then write
            fd2 = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            with os.fdopen(fd2, "w") as fh:
                fh.write(json.dumps(rec))
    except FileExistsError:
        return False
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    return True


def _remove_stale(path: str, rec: dict) -> bool:
    """Remove the dead writer's lock ``rec`` at ``path``; False if it changed hands meanwhile.

    The file is first renamed aside (atomic: of two processes taking over, one gets it) and
    checked; a lock that is not the dead one (a live writer's, created since) is put back."""
    aside = f"{path}.stale-{os.getpid()}"
    try:
        os.rename(path, aside)
    except FileNotFoundError:
        return False
    if read_lock(aside) != rec:
        with contextlib.suppress(FileExistsError):
            os.link(aside, path)
        os.unlink(aside)
        return False
    os.unlink(aside)
    return True


@contextlib.contextmanager
def output_lock(target, what: str, is_file: bool = False, log=None):
    """Hold the lock of output folder ``target`` (or output file, ``is_file=True``) for the block.

    what: the stage and its command, e.g. 'render-views' (written into the lock for the next
    writer's message). The folder is created if needed. Raises OutputError if another live
    process holds it. Yields the lock file's path.
    """
    log = sys.stderr if log is None else log
    path = lock_path(target, is_file)
    ensure_writable_dir(os.path.dirname(path))
    parent = os.environ.get(HOLDER_ENV, "")
    for _ in range(3):
        if _create(path, what):
            break
        rec = read_lock(path)
        if rec is None:  # released between our try and the read: try again
            continue
        pid, host = rec.get("pid"), rec.get("host")
        if parent.isdigit() and pid == int(parent) and host == socket.gethostname():
            yield path  # our parent (the host launcher) holds it for us
            return
        if host == socket.gethostname() and not process_alive(pid):
            if _remove_stale(path, rec):
                print(f"note: {path}: taking over the lock of process {pid} ({rec.get('what')}, started "
                      f"{rec.get('started')}), which is no longer running", file=log)
            continue
        where = f"process {pid} on {host}" if pid is not None else f"an unreadable lock ({rec.get('raw')!r})"
        raise OutputError(
            f"{os.path.dirname(path) if not is_file else path[:-5]}: another writer is at work "
            f"({where}, {rec.get('what')}, since {rec.get('started')}); wait for it to finish or stop it, "
            f"or choose another output; if no such process runs any more, delete {path}")
    else:
        raise OutputError(f"{path}: cannot take the lock (it keeps changing hands); try again")
    try:
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            rec = read_lock(path)
            if rec is not None and rec.get("pid") == os.getpid():
                os.unlink(path)
