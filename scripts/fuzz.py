"""The long fuzz run of the project's file readers.

    python scripts/fuzz.py --examples 20000 [--reader NAME ...] [--seed 1] [--deadline-ms 5000]

Runs the properties of ``tests/test_fuzz.py`` (defined in ``tests/_fuzz*.py``) with many more
examples, seeded (``--seed``; the CI run is derandomised), and prints per reader the examples
run, how many files were read and how many refused with the project's error, and each failure:
the exception escaping the reader and hypothesis's minimal list of edits (printed above it).
``--deadline-ms`` also fails an example whose read takes longer (slow or looping readers).
Exit status 1 when a reader failed, 0 otherwise.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import _fuzz  # noqa: E402


def _quiet(fn):
    """fn() with file descriptors 1 and 2 sent to /dev/null: the OpenEXR library writes lines for
    every corrupt file it refuses (the refusals are counted, not printed; failures are printed
    after the run from hypothesis's notes)."""
    sys.stdout.flush()
    sys.stderr.flush()
    keep = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.dup2(null, 2)
    try:
        return fn()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(keep[0], 1)
        os.dup2(keep[1], 2)
        for fd in (null, *keep):
            os.close(fd)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--examples", type=int, default=20000, help="examples per reader (default 20000)")
    ap.add_argument("--reader", nargs="*", default=None, help="readers to fuzz (default: all)")
    ap.add_argument("--seed", type=int, default=1, help="hypothesis seed (default 1)")
    ap.add_argument("--deadline-ms", type=float, default=None, help="fail an example that runs longer")
    ap.add_argument("--list", action="store_true", help="list the readers and exit")
    a = ap.parse_args(argv)
    targets = _fuzz.targets()
    if a.list:
        print("\n".join(targets))
        return 0
    names = a.reader or list(targets)
    unknown = [n for n in names if n not in targets]
    if unknown:
        ap.error(f"unknown readers {unknown}; expected some of {list(targets)}")
    failed = []
    for name in names:
        t0 = time.perf_counter()
        out = _quiet(lambda: _fuzz.run(targets[name], a.examples, seed=a.seed, deadline_ms=a.deadline_ms))
        secs = time.perf_counter() - t0
        print(f"{name}: {out.examples} examples ({out.accepted} read, {out.refused} refused), "
              f"{'FAILED' if out.failure else 'no failure'}, {secs:.1f} s", flush=True)
        if out.failure is not None:
            failed.append(name)
            errs = getattr(out.failure, "exceptions", [out.failure])
            for e in errs:
                print(f"  {name}: {type(e).__name__}: {str(e)[:300]}")
                for note in getattr(e, "__notes__", [])[:1]:
                    print("    " + note.replace("\n", "\n    "))
                tb = traceback.extract_tb(e.__traceback__)[-1]
                print(f"    raised at {tb.filename}:{tb.lineno} ({tb.name})")
    print(f"fuzz: {len(names) - len(failed)} of {len(names)} readers found nothing"
          + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
