"""``codebook``: the command line of the codebook stages.

    codebook pool   --inputs DIR [DIR ...] --out pool.npy [--set KEY=VALUE ...] [--overwrite]
    codebook pairs  --inputs DIR [DIR ...] --views VIEWS --out pairs.npz [--eval-split SPLIT] [--set KEY=VALUE ...]
                    [--overwrite]
    codebook train  --inputs pool.npy [...] --out DIR [--conf conf.json] [--set KEY=VALUE ...]
                    [--overwrite] [--max-steps N]
    codebook build  (--views DIR ... | --models FILE ...) [--ids ID ...] [--names N ...] --out CB [--descriptor W]
                    [--step PX] [--index auto|flat|ivf|hnsw|ivfpq|ivfsq|ivffs] [--inplane A ...] [--executor local|ray] [--address A]
                    [--workers N] [--threads N] [--set KEY=VALUE ...] [--replace] [--overwrite]
    codebook info   CB
    codebook verify CB
    codebook merge  CB1 CB2 [...] --out CB
    codebook remove CB --objects ID [...]

Each subcommand only maps its flags onto a stage function (:mod:`codebook.pool`,
:mod:`codebook.pairs`, :mod:`codebook.train`, :mod:`codebook.build`, :mod:`codebook.maintain`). ``--set`` values are JSON (``lr=0.001``,
``widths=[8,16,32]``, ``device='"cuda"'``); a value that is not JSON is taken as a string
(``init_weights=out/w/descriptor.safetensors``). Object ids of ``build``: :mod:`codebook.inputs`.
Each stage's parser is built by a function of :data:`PARSERS` (``fn(prog) -> ArgumentParser``).
"""
from __future__ import annotations

import sys

from gen.command import ArgumentParser, add_set, run_stage
from gen.conf import parse_sets

from . import index as cbindex

STAGES = {"pool": "cut random training patches from RGB-D frames", "pairs": "pair scene patches with the view patches of the same surface point",
          "train": "train (or fit) a descriptor",
          "build": "build or extend a codebook from views or models", "info": "describe a codebook",
          "verify": "check a codebook's files (exit 1 naming what is wrong)",
          "merge": "join codebooks of one descriptor", "remove": "remove objects from a codebook"}


EXAMPLE = """codebook build --models ../shared/data/lmo/models/obj_000005.ply --out out/cb
codebook info out/cb"""


def build_parser(prog: str = "codebook build"):
    from codebook import build
    from gen.formats.bop import ID_RULE
    d = build.DEFAULTS
    ap = ArgumentParser(prog=prog, description=STAGES["build"], example=(
        "codebook build --models ../shared/data/lmo/models/obj_000001.ply ../shared/data/lmo/models/obj_000005.ply "
        "--out out/cb\n"
        "codebook build --views out/views/obj_000005 --out out/cb --index ivffs --set render.level=1"))
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--views", nargs="+", help="views folders (gen render-views), one per object (this or --models "
                                              "is required)")
    g.add_argument("--models", nargs="+", help="mesh files (units from their extent, as gen render-views "
                    "--units auto): their views are rendered first, with render_preset and render.* of --set "
                    "(default render_preset codebook: 162 directions at 800 and 1200 mm)")
    ap.add_argument("--ids", type=int, nargs="+", help=f"object ids, one per input, recorded in the manifest with "
                    f"where each came from (default: {ID_RULE})")
    ap.add_argument("--names", nargs="+", help="object names, one per input, recorded in the manifest and shown "
                    "beside the ids in results (default: each mesh's file stem, e.g. obj_000005 or driller)")
    ap.add_argument("--out", required=True, help="codebook folder: created, or extended by the objects not yet in "
                                                 "it (required)")
    ap.add_argument("--descriptor", help="weights file of the patch descriptor, .safetensors from codebook train "
                                         "(default: the shipped unseen-object CAE-128, "
                                         "codebook/weights/cae128_unseen_metric_flat.safetensors)")
    ap.add_argument("--step", type=int, help=f"pixels between patch centres on each view (default {d['step']})")
    ap.add_argument("--inplane", type=float, nargs="+", help="in-plane angles, degrees: every view patch is also "
                    "cut turned by each, with its vote turned alike, so the codebook covers cameras rolled about "
                    f"their axis without rendering more views (entries x the count; default "
                    f"{' '.join(f'{a:g}' for a in d['inplane'])})")
    ap.add_argument("--index", choices=list(cbindex.CONF_TYPES), help="faiss index type: flat is exact, the others "
                    f"approximate and smaller or faster; auto is flat up to {cbindex.AUTO_FLAT_MAX:,} entries, ivffs "
                    f"above (default {d['index']['type']})")
    ap.add_argument("--executor", choices=["local", "ray"], help="where objects are encoded: local worker "
                    f"processes or a Ray cluster (default {d['executor']})")
    ap.add_argument("--address", help="Ray cluster address, --executor ray (default: a local Ray instance)")
    ap.add_argument("--workers", type=int, help=f"worker processes, each building an object at a time (default "
                                                f"{d['workers']}: one per core, at most 4 and one an object)")
    ap.add_argument("--threads", type=int, help=f"torch threads per worker (default {d['threads']}: the machine's "
                                                "cores / workers)")
    add_set(ap, "the build (codebook.build.DEFAULTS: feature_dtype, shard_entries, index.*, render.*, "
                "render_preset, blender)", "the codebook's manifest.json config", "index.nprobe=16")
    ap.add_argument("--replace", action="store_true", help="rebuild objects already in the codebook from the "
                    "inputs given (default: one built from the same input is skipped, from another refused)")
    ap.add_argument("--overwrite", action="store_true", help="start the codebook afresh (default: extend it)")
    return ap


def _build(argv, prog):
    from codebook import build
    from codebook.inputs import names_from_flags, object_ids_from
    a = build_parser(prog).parse_args(argv)
    conf = parse_sets(a.set)
    for k in ("step", "inplane", "executor", "address", "workers", "threads"):
        if getattr(a, k) is not None:
            conf[k] = getattr(a, k)
    if a.index:
        conf.setdefault("index", {})["type"] = a.index
    conf["inputs"] = "models" if a.models else "views"
    ids = object_ids_from(a.models or a.views, a.ids, conf["inputs"])
    inputs = {oid: p for oid, (p, _) in ids.items()}
    names = names_from_flags(a.names, inputs, conf["inputs"]) if a.names is not None else None
    build.main(conf, inputs, a.out, overwrite=a.overwrite, replace=a.replace, descriptor=a.descriptor, names=names,
               id_from={oid: where for oid, (_, where) in ids.items()})


def _codebook_arg(ap, what: str) -> None:
    ap.add_argument("codebook", help=f"codebook folder (codebook build) to {what} (required)")


def info_parser(prog: str = "codebook info"):
    ap = ArgumentParser(prog=prog, description=STAGES["info"] + ": objects, entries, bytes, index, descriptor "
                        "(JSON on stdout)", example="codebook info out/cb")
    _codebook_arg(ap, "describe")
    return ap


def _info(argv, prog):
    from codebook import build
    print(build.dumps(build.info(info_parser(prog).parse_args(argv).codebook)))


def verify_parser(prog: str = "codebook verify"):
    ap = ArgumentParser(prog=prog, description=STAGES["verify"] + ": shards, values, views, meshes, index",
                        example="codebook verify out/cb")
    _codebook_arg(ap, "check")
    return ap


def _verify(argv, prog) -> int:
    from codebook import maintain
    a = verify_parser(prog).parse_args(argv)
    problems = maintain.verify(a.codebook)
    for line in problems:
        print(f"{prog}: {line}", file=sys.stderr)
    if not problems:
        print(f"{prog}: {a.codebook} is sound")
    return 1 if problems else 0


def merge_parser(prog: str = "codebook merge"):
    ap = ArgumentParser(prog=prog, description=STAGES["merge"] + " and patch settings into a new codebook",
                        example="codebook merge out/cb out/cb_other --out out/cb_all")
    ap.add_argument("codebooks", nargs="+", help="codebook folders of one descriptor, no object in two (required)")
    ap.add_argument("--out", required=True, help="the new codebook folder (required)")
    return ap


def _merge(argv, prog):
    from codebook import maintain
    a = merge_parser(prog).parse_args(argv)
    maintain.merge(a.codebooks, a.out)


def remove_parser(prog: str = "codebook remove"):
    ap = ArgumentParser(prog=prog, description=STAGES["remove"] + " (in place; its index rebuilt)",
                        example="codebook remove out/cb --objects 5")
    _codebook_arg(ap, "remove objects from")
    ap.add_argument("--objects", type=int, nargs="+", required=True, help="ids of the objects to remove "
                                                                          "(required)")
    return ap


def _remove(argv, prog):
    from codebook import maintain
    a = remove_parser(prog).parse_args(argv)
    maintain.remove(a.codebook, a.objects)


def pool_parser(prog: str = "codebook pool"):
    from codebook.pool import DEFAULTS
    ap = ArgumentParser(prog=prog, description=STAGES["pool"], example=(
        "codebook pool --inputs out/scenes out/views/obj_000005 --out out/pool.npy --set patches_per_frame=2000"))
    ap.add_argument("--inputs", nargs="+", required=True, help="BOP datasets, scene folders or views folders "
                    "(gen render-scenes, gen render-views) to cut patches from (required)")
    ap.add_argument("--out", required=True, help="the pool's .npy file, (N, 4, 32, 32) float32 in [-1, 1]; its "
                                                 "record is written beside it as .json (required)")
    add_set(ap, f"the pool (codebook.pool.DEFAULTS: {', '.join(DEFAULTS)})", "the .json beside the pool",
            "patches_per_frame=2000")
    ap.add_argument("--overwrite", action="store_true", help="cut the pool afresh (default: a pool of the same "
                                                             "record is kept, another refused)")
    return ap


def pairs_parser(prog: str = "codebook pairs"):
    from codebook.pairs import DEFAULTS
    ap = ArgumentParser(prog=prog, description=STAGES["pairs"] + " (metric training, codebook train --set pairs=...)",
                        example="codebook pairs --inputs out/data/lmo_real_train --views out/views --out out/pairs.npz "
                                "--eval-split out/data/lmo_real_eval")
    ap.add_argument("--inputs", nargs="+", required=True, help="BOP datasets or scenes with ground truth and object "
                    "coordinates (xyz/): generated scenes or the train split of gen semireal (required)")
    ap.add_argument("--views", required=True, help="folder of the view folders obj_<id:06d> (gen render-views) of "
                    "the scenes' objects (required)")
    ap.add_argument("--out", required=True, help="the pairs .npz; its record is written beside it as .json (required)")
    ap.add_argument("--eval-split", help="an evaluation split (its split.json or dataset folder) whose frames the "
                    "inputs must not hold (default: none checked)")
    add_set(ap, f"the mining (codebook.pairs.DEFAULTS: {', '.join(DEFAULTS)})", "the .json beside the pairs",
            "per_instance=32")
    ap.add_argument("--overwrite", action="store_true", help="mine afresh (default: pairs of the same record are "
                                                             "kept, others refused)")
    return ap


def _pairs(argv, prog):
    from codebook import pairs
    a = pairs_parser(prog).parse_args(argv)
    pairs.main(parse_sets(a.set), a.inputs, a.out, overwrite=a.overwrite, views=a.views, eval_split=a.eval_split)


def train_parser(prog: str = "codebook train"):
    ap = ArgumentParser(prog=prog, description=STAGES["train"], example=(
        "codebook train --inputs out/pool.npy --out out/cae128 --set iterations=20000 --max-steps 1000\n"
        "codebook train --inputs out/pool.npy --out out/pca128 --set architecture=pca"))
    ap.add_argument("--inputs", nargs="+", required=True, help=".npy files of (N, 4, 32, 32) float32 patches in "
                                                               "[-1, 1], as codebook pool cuts them (required)")
    ap.add_argument("--out", required=True, help="output folder: descriptor.safetensors, checkpoint, train.json, "
                                                 "reconstruction.png (required)")
    ap.add_argument("--conf", help="JSON file of conf keys (codebook.train.DEFAULTS), under --set (default: none)")
    add_set(ap, "the training (codebook.train.DEFAULTS: architecture, feature_dim, iterations, batch_size, lr, "
                "device, init_weights, pairs, metric_weight, metric_loss, temperature, margin, pair_batch, ...)", "OUT/train.json", "lr=0.001")
    ap.add_argument("--overwrite", action="store_true", help="train afresh in --out (default: resume the run of "
                                                             "the same conf and inputs, refuse another)")
    ap.add_argument("--max-steps", type=int, help="stop after this many steps of this call; the same command "
                    "again resumes (default: run to the conf's iterations)")
    return ap


def _pool(argv, prog):
    from codebook import pool
    a = pool_parser(prog).parse_args(argv)
    pool.main(parse_sets(a.set), a.inputs, a.out, overwrite=a.overwrite)


def _train(argv, prog):
    import json
    from pathlib import Path

    from codebook import train
    from gen.errors import ConfError
    a = train_parser(prog).parse_args(argv)
    conf = {}
    if a.conf:
        try:
            conf = json.loads(Path(a.conf).read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfError(f"--conf {a.conf}: not valid JSON ({exc}); give a JSON object of conf keys") from None
        if not isinstance(conf, dict):
            raise ConfError(f"--conf {a.conf}: expected a JSON object of conf keys, got {type(conf).__name__}")
    conf.update(parse_sets(a.set))
    train.main(conf, a.inputs, a.out, overwrite=a.overwrite, max_steps=a.max_steps)


PARSERS = {"pool": pool_parser, "pairs": pairs_parser, "train": train_parser, "build": build_parser, "info": info_parser,
           "verify": verify_parser, "merge": merge_parser, "remove": remove_parser}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    return run_stage("codebook", __doc__, STAGES, {"pool": _pool, "pairs": _pairs, "train": _train, "build": _build, "info": _info,
                                                   "verify": _verify, "merge": _merge, "remove": _remove}, argv,
                     EXAMPLE)


if __name__ == "__main__":
    sys.exit(main())
