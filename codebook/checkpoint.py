"""Training checkpoints of :mod:`codebook.train`: model, Adam state, random generator state and
step in one safetensors file, so that a resumed run ends bit-identical to an uninterrupted one."""
from __future__ import annotations

import json
from pathlib import Path

import torch

from codebook.descriptors import save_safetensors_atomic


def save_checkpoint(path: Path, model, opt, rng, step: int) -> None:
    """Write the model, Adam's state, the random generator's state and the step to ``path``
    (safetensors, atomically)."""
    tensors = {f"model/{k}": v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
    for i, st in opt.state_dict()["state"].items():
        for k, v in st.items():
            tensors[f"adam/{i}/{k}"] = torch.as_tensor(v).detach().cpu().reshape(-1).clone()
    meta = {"step": str(step), "rng": json.dumps(rng.bit_generator.state)}
    save_safetensors_atomic(tensors, path, meta)


def load_checkpoint(path: Path, model, opt, rng) -> int:
    """Restore what :func:`save_checkpoint` wrote into ``model``, ``opt`` and ``rng``; returns the step."""
    from safetensors import safe_open
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
        t = {k: f.get_tensor(k) for k in f.keys()}
    model.load_state_dict({k[6:]: v for k, v in t.items() if k.startswith("model/")})
    params = list(model.parameters())  # Adam's state keys index this list (one param group)
    state = {}
    for k, v in t.items():
        if k.startswith("adam/"):
            _, i, name = k.split("/")
            i = int(i)
            state.setdefault(i, {})[name] = v.reshape(()) if name == "step" else v.reshape(params[i].shape)
    opt.load_state_dict({"state": state, "param_groups": opt.state_dict()["param_groups"]})
    rng.bit_generator.state = json.loads(meta["rng"])
    return int(meta["step"])
