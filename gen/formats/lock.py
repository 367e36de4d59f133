"""One writer per output: a lock file created atomically, holding who writes and since when.

Blender-safe: standard library only. Every stage that writes a folder (render-views,
render-scenes, codebook pool, codebook train) runs its writes inside
``with output_lock(folder, what):``, which creates ``folder/.lock`` with ``O_CREAT | O_EXCL``
(so of two writers exactly one wins) holding JSON ``{"pid", "host", "started" (UTC ISO 8601),
"what"}``; the file is removed on exit. A second writer gets :class:`gen.errors.OutputError`
naming the folder, the holder and what to do. A lock left by a process that is gone (same host,
``os.kill(pid, 0)`` fails) is taken over with a note on ``log``.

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


def _alive(pid) -> bool:
    """Whether process ``pid`` exists on this host (a process of another user counts as alive)."""
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _create(path: str, what: str) -> bool:
    """Create the lock file atomically; False if it exists."""
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    rec = {"pid": os.getpid(), "host": socket.gethostname(),
           "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "what": what}
    with os.fdopen(fd, "w") as fh:
        fh.write(json.dumps(rec))
    return True


@contextlib.contextmanager
def output_lock(target, what: str, is_file: bool = False, log=sys.stderr):
    """Hold the lock of output folder ``target`` (or output file, ``is_file=True``) for the block.

    what: the stage and its command, e.g. 'render-views' (written into the lock for the next
    writer's message). The folder is created if needed. Raises OutputError if another live
    process holds it. Yields the lock file's path.
    """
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
        if host == socket.gethostname() and not _alive(pid):
            print(f"note: {path}: taking over the lock of process {pid} ({rec.get('what')}, started "
                  f"{rec.get('started')}), which is no longer running", file=log)
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)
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
