"""Training stage for the patch descriptors (paper, section 3.2).

``main(conf, inputs, output, overwrite=False) -> Path`` trains the CAE or AE with
Adam on an MSE reconstruction loss (or fits PCA) and writes
``output/descriptor.safetensors``. Inputs are ``.npy`` files of patches,
(N, 4, 32, 32) float32 in [-1, 1], as cut by :func:`codebook.patches.extract_patches`;
they are memory-mapped, so they may be larger than memory.

Adam with a linear warm-up and a cosine decay of the learning rate (``lr_schedule``) and
gradient-norm clipping: a constant rate high enough to learn in few steps made long runs spike
or diverge (measured: benchmarks/report/descriptors.md).

Each step draws a batch uniformly at random (with replacement) from all inputs and
augments it as the paper does: random horizontal / vertical flips and a random
permutation of the three colour channels, per patch (:mod:`codebook.augment`).

With ``pairs`` (a file of ``codebook pairs``: scene patches and the view patches of the same
surface points) each step also encodes ``pair_batch`` pairs and adds ``metric_weight`` times a
metric loss on their unit features, InfoNCE or a triplet loss with in-batch hardest negatives
(:mod:`codebook.metric`); the encoder and the weights file stay those of the CAE, so codebooks
and the detector take the file unchanged. The record holds the pairs file's sha256.

Resumable: every ``checkpoint_every`` steps the model, the Adam state and the
random generator state go to ``output/checkpoint.safetensors`` (atomically); a
later call with the same conf and inputs continues from there and ends with
weights bit-identical to an uninterrupted run (same thread count). A call whose
conf or inputs differ from what ``output/train.json`` records raises
FileExistsError unless ``overwrite``. ``init_weights`` starts a run from the weights of an
existing descriptor file of the same model (fine-tuning, or continuing a finished run under a new
schedule); the record holds that file's sha256, so a changed file is another run. With
``iterations`` 0 the starting weights are re-issued unchanged but for this run's ``colour_weight``
and a feature mean over these inputs (how the shipped default got its colour weight). Progress and
loss are printed to ``log``. At the end,
``output/reconstruction.png`` shows 8 patches of the inputs (top row; colour | depth) and the
model's reconstructions of them (bottom row); ``benchmarks/reconstruction.py`` draws PCA, AE and
CAE side by side on held-out patches.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from codebook import metric
from codebook.checkpoint import load_checkpoint, save_checkpoint
from codebook.augment import JITTER_OFF, add_noise, colour_jitter, draw_batch
from codebook.descriptor_base import check_colour_weight
from codebook.descriptors import (PATCH_SHAPE, load_descriptor, make_descriptor, read_descriptor_metadata,
                                  save_descriptor)
from codebook.patches import patch_params
from codebook.picture import reconstruction_sheet
from gen.conf import merge
from gen.formats.fileio import atomic_write_bytes
from gen.preview import save_png
from gen.errors import ConfError, FormatError, InputError
from gen.formats.lock import output_lock

DEFAULTS = {
    "architecture": "cae", "feature_dim": 128, "widths": None, "hidden": None, "decoder_widths": None,
    "feature_activation": None,
    "iterations": 100_000, "batch_size": 500, "lr": 1e-4, "seed": 0,
    # learning rate: linear warm-up over `warmup` steps, then "cosine" decay to 0 at `iterations`
    # (or "constant"); gradients clipped to this global norm (0 = off) against rare spikes
    "lr_schedule": "cosine", "warmup": 200, "clip_grad_norm": 1.0,
    "augment": True, "checkpoint_every": 1000, "log_every": 100, "pca_patches": 200_000,
    # sensor-style noise on the network's input (denoising: the loss compares with the clean patch);
    # sigmas in normalised units (depth: 0.02 = 1 mm at m = 50 mm), holes: share of pixels set to +1 (far)
    "noise": {"color_sigma": 0.02, "depth_sigma": 0.02, "holes": 0.005},
    "device": "cpu", "threads": 0,
    # start from these weights (a descriptor file of the same architecture and config) instead of
    # a fresh initialisation: fine-tuning, or continuing a finished run with a new schedule
    "init_weights": None,
    # the factor on the colour channels the descriptor applies before reading a patch, in (0, 1]
    # (codebook.descriptor_base.Descriptor.weigh_colour; stored with the weights): 1 = colour as cut
    "colour_weight": 1.0,
    # colour changes on the network's input only (the loss compares with the unchanged patch), so
    # that the features learn to ignore them; per patch: a brightness gain drawn log-uniformly in
    # [1 / gain, gain], per-channel white-balance gains with this relative sigma, a saturation
    # factor log-uniform in [1 / saturation, saturation]; 1 / 0 / 1 = off. Ranges: benchmarks/report/real_rgb.md.
    "colour_jitter": dict(JITTER_OFF),
    # metric learning (codebook.metric): a pairs file of codebook pairs (None = reconstruction only);
    # each step adds metric_weight x the metric loss ("infonce" at this temperature, or "triplet" with
    # in-batch hardest negatives and this margin) on the unit features of pair_batch pairs
    "pairs": None, "metric_weight": 0.1, "metric_loss": "infonce", "temperature": 0.1, "margin": 0.2,
    "pair_batch": 128,
}
WEIGHTS, CHECKPOINT, RECORD = "descriptor.safetensors", "checkpoint.safetensors", "train.json"
PICTURE = "reconstruction.png"  # 8 pool patches (top) and the model's reconstructions (bottom)
STATS_PATCHES, STATS_SEED, PICTURE_SEED = 20_000, 54321, 12345  # feature mean and picture samples


def full_conf(conf: dict) -> dict:
    """conf with defaults filled in; unknown keys raise ValueError."""
    c = merge(DEFAULTS, conf, "train")
    for k in ("batch_size", "checkpoint_every", "log_every", "pca_patches"):
        if int(c[k]) < 1:
            raise InputError(f"conf: {k} must be >= 1, got {c[k]}")
    if int(c["iterations"]) < (0 if c["init_weights"] is not None else 1):
        raise InputError(f"conf: iterations must be >= 1 (0 only with init_weights: the starting weights "
                         f"re-issued with this run's colour_weight and feature mean), got {c['iterations']}")
    if c["lr_schedule"] not in ("cosine", "constant"):
        raise InputError(f"conf: lr_schedule must be 'cosine' or 'constant', got {c['lr_schedule']!r}")
    if not 0 <= int(c["warmup"]) < max(int(c["iterations"]), 1):
        raise InputError(f"conf: warmup must be >= 0 and below iterations ({c['iterations']}), got {c['warmup']}")
    if float(c["clip_grad_norm"]) < 0:
        raise InputError(f"conf: clip_grad_norm must be >= 0 (0 = off), got {c['clip_grad_norm']}")
    check_colour_weight(c["colour_weight"], "conf: colour_weight", InputError)
    metric.check_conf(c)
    if c["pairs"] is not None and c["architecture"] == "pca":
        raise InputError("conf: pairs (the metric loss) is for the CAE and AE (PCA is fitted, not trained)")
    j = c["colour_jitter"]
    if not (float(j["gain"]) >= 1 and float(j["saturation"]) >= 1 and 0 <= float(j["white_balance"]) <= 0.5):
        raise InputError(f"conf: colour_jitter needs gain >= 1, saturation >= 1 (1 = off) and white_balance "
                         f"in [0, 0.5] (0 = off), got {j}")
    if float(c["lr"]) <= 0:
        raise InputError(f"conf: lr must be > 0, got {c['lr']}")
    fa = c["feature_activation"]
    if fa is not None and (c["architecture"] != "cae" or fa not in ("none", "tanh")):
        raise InputError(f"conf: feature_activation is a CAE option, 'none' or 'tanh' (None = 'none'); "
                         f"got {fa!r} for architecture {c['architecture']!r}")
    if c["architecture"] == "cae" and fa is None:
        c["feature_activation"] = "none"  # one spelling per model in the records
    if c["init_weights"] is not None and c["architecture"] == "pca":
        raise InputError("conf: init_weights is for the CAE and AE (PCA is fitted, not trained)")
    return c


def learning_rate(c: dict, step: int) -> float:
    """Learning rate of step ``step`` (0-based) under conf ``c``: warm-up, then the schedule."""
    lr, n, w = float(c["lr"]), int(c["iterations"]), int(c["warmup"])
    if step < w:
        return lr * (step + 1) / w
    if c["lr_schedule"] == "constant":
        return lr
    t = (step - w) / max(n - w, 1)
    return lr * 0.5 * (1.0 + math.cos(math.pi * min(t, 1.0)))


def open_inputs(inputs) -> list[np.ndarray]:
    """inputs: .npy paths of (N, 4, 32, 32) float32 patches in [-1, 1]. Returns their memory maps.

    Raises FormatError naming the file for one that is not a plain .npy array (truncated, a
    pickle, an .npz, object dtype; never unpickled), of another shape or dtype, or whose
    patches hold NaN or values outside [-1, 1] (scanned in chunks)."""
    arrays = []
    for p in [inputs] if isinstance(inputs, (str, Path)) else list(inputs):
        if not Path(p).is_file():
            raise FileNotFoundError(f"{p}: no such pool file; cut one with codebook pool")
        try:
            a = np.load(p, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            why = ("pickled or foreign data, which patchvote never unpickles" if "pickle" in str(exc)
                   else " ".join(str(exc).split()))
            raise FormatError(f"{p}: not a readable .npy array of patches ({why}); cut the pool again with "
                              f"codebook pool") from None
        if not isinstance(a, np.ndarray):
            raise FormatError(f"{p}: holds an .npz archive, not one .npy array of patches; give the pool's .npy")
        if a.ndim != 4 or a.shape[1:] != PATCH_SHAPE or a.dtype != np.float32:
            raise InputError(f"{p}: expected (N, 4, 32, 32) float32 patches, got {a.shape} {a.dtype}")
        _check_values(p, a)
        arrays.append(a)
    if not arrays or sum(len(a) for a in arrays) == 0:
        raise InputError("inputs: no patches")
    return arrays


def _check_values(path, a: np.ndarray, chunk: int = 4096, tol: float = 1e-3) -> None:
    nan = out = 0
    for i in range(0, len(a), chunk):
        x = np.asarray(a[i:i + chunk])
        fin = np.isfinite(x)
        nan += int((~fin).any(axis=(1, 2, 3)).sum())
        out += int((fin & (np.abs(x) > 1 + tol)).any(axis=(1, 2, 3)).sum())
    if nan or out:
        raise FormatError(f"{path}: {nan} of {len(a)} patches hold NaN or infinite values and {out} hold values "
                          f"outside [-1, 1]; cut the pool again with codebook pool (patches are normalised to [-1, 1])")


def _describe(inputs, arrays) -> list:
    paths = [inputs] if isinstance(inputs, (str, Path)) else list(inputs)
    return [{"path": str(Path(p).resolve()), "patches": int(len(a)), "bytes": os.path.getsize(p)}
            for p, a in zip(paths, arrays)]


def _model(c: dict):
    kw = {k: c[k] for k in ("widths", "hidden", "decoder_widths", "feature_activation") if c[k] is not None}
    return make_descriptor(c["architecture"], c["feature_dim"], patch=patch_params(colour_weight=c["colour_weight"]),
                           **kw)


def _init_from(model, path) -> None:
    """Copy the weights of descriptor file ``path`` into ``model`` (same architecture and config,
    else ValueError naming both)."""
    p = Path(path)
    src = load_descriptor(p)
    same = {k: v for k, v in src.patch.items() if k != "colour_weight"} == \
        {k: v for k, v in model.patch.items() if k != "colour_weight"}  # a new colour weight is fine-tuning
    if (src.architecture, src.config()) != (model.architecture, model.config()) or not same:
        raise InputError(f"conf init_weights: {p} holds {src.architecture} {src.config()} for patches "
                         f"{src.patch}, but this run trains {model.architecture} {model.config()} for "
                         f"{model.patch}; give weights of the same model")
    model.load_state_dict(src.state_dict())


def _file_id(path, out: Path) -> dict:
    """{"path", "sha256", "training"} of the starting weights file, for the record; the file must
    exist and lie outside the output folder (which --overwrite clears)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"conf init_weights: {p} is not a file; give a descriptor .safetensors")
    if p.resolve().is_relative_to(out.resolve()):
        raise InputError(f"conf init_weights: {p} lies in the output folder {out}, which this run writes "
                         f"(and --overwrite clears); copy it elsewhere or choose another output")
    training = read_descriptor_metadata(p).get("training", "")
    try:  # how the starting weights were made, so that the final file tells the whole story
        training = json.loads(training)
    except (TypeError, ValueError):
        pass
    return {"path": str(p.resolve()), "sha256": hashlib.sha256(p.read_bytes()).hexdigest(), "training": training}


METRIC_KEYS = ("pairs", "metric_weight", "metric_loss", "temperature", "margin", "pair_batch")
NEUTRAL = {"colour_weight": 1.0, "colour_jitter": JITTER_OFF, **{k: DEFAULTS[k] for k in METRIC_KEYS}}


def _differences(old: dict, new: dict) -> list[str]:
    """What differs between a stored record and this call's: conf keys, inputs, starting weights
    (compared by content: the same file named another way is the same run, and a record from
    before ``init_weights`` existed matches a run without it). [] = the same run. Other keys
    added since records were first written changed what training does, so their absence differs."""
    skip = {"init_weights", "pairs"}   # compared by content below
    oc, nc = dict(old.get("conf") or {}), new["conf"]
    for k, v in NEUTRAL.items():  # keys added later whose default changes nothing
        oc.setdefault(k, v)
    if oc.get("architecture") == "cae" and oc.get("feature_activation") is None:
        oc["feature_activation"] = "none"  # records written before None was spelled "none"
    keys = sorted(k for k in (set(oc) | set(nc)) - skip if oc.get(k) != nc.get(k))
    out = [f"conf keys {keys}"] if keys else []
    if old.get("inputs") != new["inputs"]:
        out.append("inputs")
    osha, nsha = ((r.get("init") or {}).get("sha256") for r in (old, new))
    if osha != nsha:
        out.append(f"init_weights (sha256 {str(osha)[:12]}... before, {str(nsha)[:12]}... now)")
    if (old.get("pairs") or {}).get("sha256") != (new.get("pairs") or {}).get("sha256"):
        out.append("pairs (another pairs file)")
    return out


def main(conf: dict, inputs, output, overwrite: bool = False, log=None,
         max_steps: int | None = None) -> Path:
    """Train (or resume training) a descriptor; returns ``output/descriptor.safetensors``.

    conf: dict, keys of :data:`DEFAULTS`. inputs: a .npy path or a list of them,
    (N, 4, 32, 32) float32 patches. output: folder. max_steps: stop this call
    after that many steps (leaving a checkpoint; a later call resumes).
    """
    log = sys.stderr if log is None else log
    c = full_conf(conf)
    out = Path(output).resolve()
    inputs = [Path(inputs).resolve()] if isinstance(inputs, (str, Path)) else [Path(p).resolve() for p in inputs]
    arrays = open_inputs(inputs)
    try:  # the device is checked before anything is written
        dev = torch.device(c["device"])
    except (RuntimeError, TypeError) as exc:
        raise ConfError(f"conf device={c['device']!r}: not a torch device ({exc}); expected 'cpu' or 'cuda'") from exc
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfError(f"conf device={c['device']!r} but torch sees no CUDA device; use device='cpu' "
                        f"(--set device='\"cpu\"') or run where CUDA is available")
    if dev.type not in ("cpu", "cuda"):
        raise ConfError(f"conf device={c['device']!r}: expected 'cpu' or 'cuda' (or 'cuda:N')")
    if c["init_weights"] is not None:  # the starting weights are checked before anything is written too
        _file_id(c["init_weights"], out)
        _init_from(_model(c), c["init_weights"])
    pairs = metric.open_pairs(c["pairs"]) if c["pairs"] is not None else None  # checked before writing, too
    out.mkdir(parents=True, exist_ok=True)
    with output_lock(out, "codebook train", log=log):
        return _train(c, inputs, arrays, out, dev, overwrite, log, max_steps, pairs)


def _train(c: dict, inputs: list, arrays: list, out: Path, dev, overwrite: bool, log, max_steps,
           pairs: dict | None = None) -> Path:
    record = {"conf": c, "inputs": _describe(inputs, arrays)}
    if pairs is not None:  # the pairs file's hash: a changed file is another run
        record["pairs"] = metric.file_id(c["pairs"])
    if c["init_weights"] is not None:  # the starting weights' hash: a changed file is another run
        record["init"] = _file_id(c["init_weights"], out)
    record = json.loads(json.dumps(record))
    rec_path, weights, ckpt = out / RECORD, out / WEIGHTS, out / CHECKPOINT
    refinish = None  # the stored training description of a complete run that lacks its feature mean
    if rec_path.exists():
        old = json.loads(rec_path.read_text())
        diff = _differences(old, record)
        if diff:
            if not overwrite:
                raise FileExistsError(f"{out} holds a training run with other {'; '.join(diff)}; "
                                      f"pass overwrite=True (--overwrite) or choose another output")
            for p in (weights, ckpt, rec_path, out / PICTURE):
                p.unlink(missing_ok=True)
        elif weights.exists() and old.get("complete"):
            meta = read_descriptor_metadata(weights)  # the header only
            if "feature_mean" in meta:
                print(f"train: {weights} is complete", file=log)
                return weights
            refinish = meta["training"]  # written before weights carried their feature mean
    if c["threads"]:
        torch.set_num_threads(int(c["threads"]))
    if refinish is not None:
        print(f"train: {weights} is complete; adding its feature mean", file=log)
        return _finish(load_descriptor(weights), weights, rec_path, record, refinish, log, arrays)
    torch.manual_seed(c["seed"])
    rng = np.random.default_rng(c["seed"])
    model = _model(c)  # before the record: a conf the model refuses leaves nothing behind
    if c["init_weights"] is not None:
        _init_from(model, c["init_weights"])  # a checkpoint, if any, replaces these below
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(rec_path, json.dumps(dict(record, complete=False), indent=1).encode())
    training = {k: record[k] for k in ("inputs", "conf", "init", "pairs") if k in record}
    if c["architecture"] == "pca":
        x = draw_batch(arrays, rng, min(c["pca_patches"], sum(len(a) for a in arrays)), c["augment"])
        model.fit(x)
        return _finish(model, weights, rec_path, record, training, log, arrays)
    opt = torch.optim.Adam(model.parameters(), lr=c["lr"])
    step = load_checkpoint(ckpt, model, opt, rng) if ckpt.exists() else 0
    model.to(dev)
    if dev.type != "cpu":  # move Adam's state after loading it on the CPU
        for st in opt.state.values():
            for k, v in st.items():
                if torch.is_tensor(v) and k != "step":
                    st[k] = v.to(dev)
    if step:
        print(f"train: resuming {out} at step {step}", file=log)
    stop = c["iterations"] if max_steps is None else min(c["iterations"], step + int(max_steps))
    model.train()
    t0, run_loss, run_n, run_metric = time.perf_counter(), 0.0, 0, 0.0
    while step < stop:
        clean = draw_batch(arrays, rng, c["batch_size"], c["augment"])
        noisy = add_noise(colour_jitter(clean, rng, c["colour_jitter"]), rng, c["noise"]) if c["augment"] else clean
        noisy, clean = model.weigh_colour(noisy), model.weigh_colour(clean)  # what the network reads
        x, target = torch.from_numpy(noisy).to(dev), torch.from_numpy(clean).to(dev)
        if pairs is None:
            loss = torch.nn.functional.mse_loss(model(x), target)
        else:
            z = model.features(x)
            loss = torch.nn.functional.mse_loss(model.decode_features(z), target)
            m = _metric_loss(model, c, pairs, rng, z.detach().mean(0), dev)
            run_metric += float(m.detach())
            loss = loss + float(c["metric_weight"]) * m
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if c["clip_grad_norm"]:
            torch.nn.utils.clip_grad_norm_(model.parameters(), float(c["clip_grad_norm"]))
        for g in opt.param_groups:
            g["lr"] = learning_rate(c, step)
        opt.step()
        step += 1
        run_loss, run_n = run_loss + float(loss.detach()), run_n + 1
        if step % c["log_every"] == 0 or step == stop:
            rate = run_n / max(time.perf_counter() - t0, 1e-9)
            extra = f" (metric {run_metric / run_n:.4f})" if pairs is not None else ""
            print(f"train: step {step}/{c['iterations']} loss {run_loss / run_n:.5f}{extra} ({rate:.1f} steps/s)",
                  file=log)
            t0, run_loss, run_n, run_metric = time.perf_counter(), 0.0, 0, 0.0
        if step % c["checkpoint_every"] == 0 or step == stop:
            save_checkpoint(ckpt, model, opt, rng, step)
    model.cpu()
    if step < c["iterations"]:
        return weights
    return _finish(model.eval(), weights, rec_path, record, dict(training, steps=step), log, arrays)


def _metric_loss(model, c: dict, pairs: dict, rng, centre: torch.Tensor, dev) -> torch.Tensor:
    """The metric loss (:mod:`codebook.metric`) of ``pair_batch`` pairs drawn from ``pairs``."""
    s, v, same = metric.draw_pairs(pairs, rng, int(c["pair_batch"]), c["augment"])
    u = metric.unit(model.features(torch.from_numpy(model.weigh_colour(np.concatenate([s, v]))).to(dev)), centre)
    n = len(s)
    return metric.loss(u[:n], u[n:], torch.from_numpy(same), c["metric_loss"], float(c["temperature"]),
                       float(c["margin"]))


def feature_mean(model, arrays) -> np.ndarray:
    """(F,) float32: the model's mean raw feature over STATS_PATCHES patches drawn (seeded, not
    augmented) from the inputs; stored in the weights for ``encode(..., unit=True)``."""
    n = min(STATS_PATCHES, sum(len(a) for a in arrays))
    x = draw_batch(arrays, np.random.default_rng(STATS_SEED), n, augment=False)
    return model.encode(x, batch_size=1000).astype(np.float64).mean(0).astype(np.float32)


def _finish(model, weights: Path, rec_path: Path, record: dict, training, log, arrays) -> Path:
    """Store the feature mean, write the weights (``training``: dict, or the stored JSON text)
    and the picture, and mark the record complete."""
    model.feature_mean = feature_mean(model, arrays)
    save_descriptor(model, weights, training=training)
    load_descriptor(weights)  # fail here, not later, if the file is unreadable
    x = draw_batch(arrays, np.random.default_rng(PICTURE_SEED), 8, augment=False)
    save_png(weights.parent / PICTURE, reconstruction_sheet(x, [model.reconstruct(x)]))
    atomic_write_bytes(rec_path, json.dumps(dict(record, complete=True), indent=1).encode())
    print(f"train: wrote {weights}", file=log)
    return weights


if __name__ == "__main__":   # the command line is codebook/cli.py's
    sys.exit("python -m codebook.train: run 'codebook train' instead (codebook train --help)")
