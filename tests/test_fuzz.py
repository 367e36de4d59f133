"""Fuzz the readers: every file reader of the project, fed mutated copies of
files its own writers make, either reads them into well-formed results or refuses them with the
project's error naming the file; no other exception escapes. Derandomised and bounded here
(each target's ``ci_examples``, the whole file about a minute); ``scripts/fuzz.py`` runs the same
properties longer. The edits and property: ``tests/_fuzz.py``; the targets: ``tests/_fuzz_media.py``
(PLY, EXR, view files, PNG) and ``tests/_fuzz_records.py`` (views.json, BOP JSON, shards, index,
manifest, results.csv, frame records)."""
from __future__ import annotations

import pytest

import _fuzz
import _fuzz_records

TARGETS = _fuzz.targets()


@pytest.mark.parametrize("name", list(TARGETS))
def test_reader_fuzz(name):
    t = TARGETS[name]
    out = _fuzz.run(t, t.ci_examples)
    if out.failure is not None:
        raise out.failure
    assert out.examples >= t.ci_examples
    # the edits reach past the first check: some files still read, most are refused
    assert out.refused > 0 and out.accepted > 0, (out.refused, out.accepted)


def test_fuzz_finds_an_escape():
    """The property fails on a reader that lets a non-project exception escape (the fuzzer can fail)."""
    t = _fuzz_records.bop_target("scene_gt")
    broken = _fuzz.Target("broken", t.seeds, lambda p: int(p.read_bytes()[:1]), lambda r, p: None,
                          "x.json", edits=t.edits, make=t.make)
    out = _fuzz.run(broken, 20)
    assert isinstance(out.failure, ValueError)
