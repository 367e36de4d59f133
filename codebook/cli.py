"""``codebook``: the command line of the codebook stages.

    codebook pool  --inputs DIR [DIR ...] --out pool.npy [--set KEY=VALUE ...] [--overwrite]
    codebook train --inputs pool.npy [...] --out DIR [--conf conf.json] [--set KEY=VALUE ...]
                   [--overwrite] [--max-steps N]

Each subcommand only maps its flags onto the stage's ``main(conf, inputs, output, overwrite)``
(:mod:`codebook.pool`, :mod:`codebook.train`); ``python3 -m codebook.pool`` and ``python3 -m
codebook.train`` are the same commands. ``--set`` values are JSON (``lr=0.001``,
``widths=[8,16,32]``, ``device='"cuda"'``); a value that is not JSON is taken as a string
(``init_weights=out/w/descriptor.safetensors``).
"""
from __future__ import annotations

import sys

from gen.command import run
from gen.conf import parse_sets  # noqa: F401  (the --set parser, re-exported for the stages' users)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    stages = {"pool": "cut random training patches from RGB-D frames",
              "train": "train (or fit) a descriptor"}
    usage = __doc__.split("\n\n")[1] + "\n" + "\n".join(f"  {k:6s} {v}" for k, v in stages.items())
    if argv[:1] in (["-h"], ["--help"]):
        print(usage)
        return 0
    if not argv or argv[0] not in stages:
        what = f"unknown stage {argv[0]!r}" if argv else "no stage given"
        print(f"codebook: error: {what}; expected one of {sorted(stages)} (see codebook --help)", file=sys.stderr)
        return 2
    if argv[0] == "pool":
        from codebook.pool import cli
    else:
        from codebook.train import cli
    return run(f"codebook {argv[0]}", cli, argv[1:], prog=f"codebook {argv[0]}")


if __name__ == "__main__":
    sys.exit(main())
