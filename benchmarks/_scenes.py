"""The detector benchmarks' inputs: a scene of the generated detection sets and the codebook."""
from __future__ import annotations

import sys
from pathlib import Path

MAKE = ("make the inputs first: .venv/bin/python benchmarks/codebook_size.py (the codebook) and "
        "bash scripts/make_detect_sets.sh (the scenes)")


def detect_inputs(prog: str, dataset, scene: int, codebook):
    """(BopScene of scene ``scene`` below ``dataset``, codebook folder Path); exits naming what to
    make when either is missing."""
    from gen.formats.bopscene import BopScene

    folder = next(iter(sorted(Path(dataset).glob(f"*/{scene:06d}"))), None)
    if folder is None:
        sys.exit(f"{prog}: {dataset} has no scene {scene}; {MAKE}")
    if not (Path(codebook) / "manifest.json").is_file():
        sys.exit(f"{prog}: no codebook at {codebook}; {MAKE}")
    return BopScene(folder), Path(codebook)
