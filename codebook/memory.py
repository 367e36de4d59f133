"""What opening a codebook costs in memory, and a clear refusal where the machine has too little.

An opened codebook keeps its index in memory (faiss reads the whole file) and its shards
memory-mapped (:mod:`codebook.entrystore`: pages the system may drop again). Loading an index reads
its file once to check its sha256 and hands faiss the bytes, so the peak is about twice the file.
A codebook whose index does not match its shards is indexed in memory: its features as float32
plus an index of about the same size.
"""
from __future__ import annotations

from pathlib import Path

from gen.errors import InputError

GIB = 1 << 30


def available_bytes() -> int | None:
    """The memory the system could give a new process now (Linux's MemAvailable), None where unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def open_bytes(folder, m: dict) -> int:
    """Bytes of memory opening codebook ``folder`` (manifest ``m``) needs at its peak (module docstring):
    its stored index's, or where that does not match the shards (it is rebuilt in memory) the features'."""
    from .verify import stored_index

    rec = stored_index(folder, m)
    if rec is not None:
        return 2 * int(rec["bytes"])
    entries = sum(int(s["entries"]) for s in m["shards"])
    return 2 * entries * int(m["descriptor"]["feature_dim"]) * 4


def check_fits(what: str, need: int, fix: str, available: int | None = None) -> None:
    """InputError naming ``what``, the bytes it needs and those available, when ``need`` exceeds the
    memory available (:func:`available_bytes`, or ``available``); nothing where that is unknown."""
    have = available_bytes() if available is None else available
    if have is not None and need > have:
        raise InputError(f"{what} needs about {need / GIB:.2f} GiB of memory to open and this machine has "
                         f"{have / GIB:.2f} GiB available; {fix}")
