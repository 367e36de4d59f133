"""Writing files so that nothing is half-written: a temp file in the same folder, then an atomic
rename, with the permissions a plain ``open`` would give. Standard library only (Blender-safe)."""
from __future__ import annotations

import contextlib
import os
import threading
import tempfile


def ensure_writable_dir(path):
    """Create folder ``path`` if needed and check that files can be written in it; returns ``path``.
    Raises PermissionError naming the folder otherwise."""
    try:
        os.makedirs(path, exist_ok=True)
        # one per process and thread: several may probe at once
        probe = os.path.join(path, f".write-test-{os.getpid()}-{threading.get_ident()}")
        with open(probe, "wb"):
            pass
        os.unlink(probe)
    except OSError as exc:
        raise PermissionError(f"output folder {path} cannot be created or written ({exc}); "
                              f"choose another --out") from exc
    return path


def new_file_mode() -> int:
    """The permission bits a plain ``open(path, "w")`` would give a new file: 0o666 less the
    umask (temp files from :func:`tempfile.mkstemp` are 0o600, which would hide outputs from
    other users after the rename)."""
    try:  # Linux: read the umask without changing it
        with open("/proc/self/status") as fh:
            mask = next(int(line.split()[1], 8) for line in fh if line.startswith("Umask:"))
    except (OSError, StopIteration, ValueError):
        mask = os.umask(0o022)  # elsewhere: set and restore (not thread-safe for that instant)
        os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path):
    """Context manager for writers that need a file name (``np.save``, safetensors, Blender):
    yields a temp path in the same folder; on a clean exit the file gets the usual permissions
    (:func:`new_file_mode`) and is renamed onto ``path`` atomically; on any error it is removed,
    so ``path`` is never half-written."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=folder)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, new_file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temp file in the same folder and an atomic rename; the
    file gets the usual permissions (:func:`new_file_mode`)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)


def sha256_file(path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's content, read in chunks."""
    import hashlib
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(chunk), b""):
            h.update(block)
    return h.hexdigest()
