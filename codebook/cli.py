"""``codebook``: the command line of the codebook stages.

    codebook pool   --inputs DIR [DIR ...] --out pool.npy [--set KEY=VALUE ...] [--overwrite]
    codebook train  --inputs pool.npy [...] --out DIR [--conf conf.json] [--set KEY=VALUE ...]
                    [--overwrite] [--max-steps N]
    codebook build  (--views DIR ... | --models FILE ...) [--ids ID ...] [--names N ...] --out CB [--descriptor W]
                    [--step PX] [--index flat|ivf|hnsw|ivfpq|ivfsq|ivffs] [--executor local|ray] [--address A]
                    [--workers N] [--threads N] [--set KEY=VALUE ...] [--replace] [--overwrite]
    codebook info   CB
    codebook verify CB
    codebook merge  CB1 CB2 [...] --out CB
    codebook remove CB --objects ID [...]

Each subcommand only maps its flags onto a stage function (:mod:`codebook.pool`,
:mod:`codebook.train`, :mod:`codebook.build`, :mod:`codebook.maintain`); ``python3 -m
codebook.pool`` and ``python3 -m codebook.train`` are the same commands. ``--set`` values are JSON (``lr=0.001``,
``widths=[8,16,32]``, ``device='"cuda"'``); a value that is not JSON is taken as a string
(``init_weights=out/w/descriptor.safetensors``). Object ids of ``build``: :mod:`codebook.inputs`.
"""
from __future__ import annotations

import sys

from gen.command import ArgumentParser, run_stage
from gen.conf import parse_sets

from . import index as cbindex

STAGES = {"pool": "cut random training patches from RGB-D frames", "train": "train (or fit) a descriptor",
          "build": "build or extend a codebook from views or models", "info": "describe a codebook",
          "verify": "check a codebook's files (exit 1 naming what is wrong)",
          "merge": "join codebooks of one descriptor", "remove": "remove objects from a codebook"}


def _build(argv, prog):
    from codebook import build
    from codebook.inputs import object_ids_from, object_names
    from gen.formats.bop import ID_RULE
    ap = ArgumentParser(prog=prog, description=STAGES["build"])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--views", nargs="+", help="views folders (gen render-views), one per object")
    g.add_argument("--models", nargs="+", help="mesh files: their views are rendered first")
    ap.add_argument("--ids", type=int, nargs="+", help=f"object ids, one per input, recorded in the manifest with "
                    f"where each came from (default: {ID_RULE})")
    ap.add_argument("--names", nargs="+", help="object names, one per input, recorded in the manifest and shown "
                    "beside the ids in results (default: each mesh's file stem, e.g. obj_000005 or driller)")
    ap.add_argument("--out", required=True, help="codebook folder")
    ap.add_argument("--descriptor", help="weights file (default: the shipped CAE-128)")
    ap.add_argument("--step", type=int, help=f"pixels between patch centres (default {build.DEFAULTS['step']})")
    ap.add_argument("--index", choices=list(cbindex.TYPES), help="faiss index type (default flat)")
    ap.add_argument("--executor", choices=["local", "ray"])
    ap.add_argument("--address", help="Ray cluster address (default: a local Ray instance)")
    ap.add_argument("--workers", type=int)
    ap.add_argument("--threads", type=int)
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="build conf keys (JSON values; index.nprobe=16, render.level=1, feature_dtype=float16)")
    ap.add_argument("--replace", action="store_true", help="rebuild objects already in the codebook")
    ap.add_argument("--overwrite", action="store_true", help="start the codebook afresh")
    a = ap.parse_args(argv)
    conf = parse_sets(a.set)
    for k in ("step", "executor", "address", "workers", "threads"):
        if getattr(a, k) is not None:
            conf[k] = getattr(a, k)
    if a.index:
        conf.setdefault("index", {})["type"] = a.index
    conf["inputs"] = "models" if a.models else "views"
    ids = object_ids_from(a.models or a.views, a.ids, conf["inputs"])
    inputs = {oid: p for oid, (p, _) in ids.items()}
    names = object_names(a.names, inputs, conf["inputs"]) if a.names is not None else None
    build.main(conf, inputs, a.out, overwrite=a.overwrite, replace=a.replace, descriptor=a.descriptor, names=names,
               id_from={oid: where for oid, (_, where) in ids.items()})


def _info(argv, prog):
    from codebook import build
    ap = ArgumentParser(prog=prog, description=STAGES["info"])
    ap.add_argument("codebook")
    print(build.dumps(build.info(ap.parse_args(argv).codebook)))


def _verify(argv, prog) -> int:
    from codebook import maintain
    ap = ArgumentParser(prog=prog, description=STAGES["verify"])
    ap.add_argument("codebook")
    a = ap.parse_args(argv)
    problems = maintain.verify(a.codebook)
    for line in problems:
        print(f"{prog}: {line}", file=sys.stderr)
    if not problems:
        print(f"{prog}: {a.codebook} is sound")
    return 1 if problems else 0


def _merge(argv, prog):
    from codebook import maintain
    ap = ArgumentParser(prog=prog, description=STAGES["merge"])
    ap.add_argument("codebooks", nargs="+")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    maintain.merge(a.codebooks, a.out)


def _remove(argv, prog):
    from codebook import maintain
    ap = ArgumentParser(prog=prog, description=STAGES["remove"])
    ap.add_argument("codebook")
    ap.add_argument("--objects", type=int, nargs="+", required=True)
    a = ap.parse_args(argv)
    maintain.remove(a.codebook, a.objects)


def _pool(argv, prog):
    from codebook.pool import cli
    return cli(argv, prog)


def _train(argv, prog):
    from codebook.train import cli
    return cli(argv, prog)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    return run_stage("codebook", __doc__, STAGES, {"pool": _pool, "train": _train, "build": _build, "info": _info,
                                                   "verify": _verify, "merge": _merge, "remove": _remove}, argv)


if __name__ == "__main__":
    sys.exit(main())
