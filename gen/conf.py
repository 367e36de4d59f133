"""One way to resolve a stage's configuration: defaults, then a named preset, then overrides.

Blender-safe: standard library only. Each stage owns one documented ``DEFAULTS`` dict and a
``PRESETS`` dict of named partial configurations (``--preset NAME`` means exactly that in every
command). :func:`merge` updates nested dicts key by key and names any unknown key with its full
dotted path; the resolved configuration is written beside every output.
"""
from __future__ import annotations

import copy
import json

from .errors import ConfError


def merge(base: dict, overrides: dict | None, what: str = "configuration", _path: str = "") -> dict:
    """A deep copy of ``base`` updated by ``overrides``.

    A key absent from ``base`` raises ConfError naming it (``sensor.depth.sigma``) and the known
    keys. Where ``base`` holds a non-empty dict and the override is a dict, the two are merged key
    by key (a non-dict override there raises ConfError); otherwise the override replaces the
    value (numpy arrays become lists, so the result is plain JSON). ``None`` in ``overrides``
    means "not given" and leaves the default.
    """
    out = copy.deepcopy(base)
    if overrides is None:
        return out
    if not isinstance(overrides, dict):
        raise ConfError(f"{what}{' ' + _path if _path else ''}: expected a JSON object of settings, "
                        f"got {type(overrides).__name__} {overrides!r}")
    for k, v in overrides.items():
        name = f"{_path}.{k}" if _path else str(k)
        if k not in out:
            raise ConfError(f"unknown {what} setting {name!r}; expected one of {sorted(out)}")
        if v is None:
            continue
        if isinstance(out[k], dict) and out[k]:
            if not isinstance(v, dict):
                raise ConfError(f"{what} setting {name!r}: expected an object of settings "
                                f"(keys {sorted(out[k])}), got {v!r}")
            out[k] = merge(out[k], v, what, name)
        else:
            out[k] = v.tolist() if hasattr(v, "tolist") else copy.deepcopy(v)   # numpy arrays -> lists
    return out


def resolve(defaults: dict, presets: dict, preset: str | None, overrides: dict | None,
            what: str = "configuration") -> dict:
    """``defaults`` updated by ``presets[preset]`` (None: no preset), then by ``overrides``.
    An unknown preset raises ConfError listing the known ones."""
    if preset is not None and preset not in presets:
        raise ConfError(f"unknown {what} preset {preset!r}; expected one of {sorted(presets)}")
    conf = merge(defaults, presets.get(preset) if preset is not None else None, what)
    return merge(conf, overrides, what)


def parse_sets(items) -> dict:
    """``["key=value", ...]`` (the ``--set`` flag) -> {key: value}. Values are JSON, else the
    string itself; ``a.b=1`` sets a nested key. Raises ConfError naming an item without ``=``, and
    one whose value is or holds JSON ``null``: :func:`merge` takes None for "not given", so null
    would leave the preset's or the default value in place without a word."""
    conf: dict = {}
    for kv in items or []:
        k, sep, v = kv.partition("=")
        if not sep or not k:
            raise ConfError(f"--set {kv!r}: expected KEY=VALUE (e.g. lr=0.001)")
        try:
            value = json.loads(v)
        except json.JSONDecodeError:
            value = v
        if _holds_null(value):
            raise ConfError(f"--set {kv!r}: null cannot be set: a value of None means 'not given' and would "
                            f"keep the preset's or the default value; give the value itself (for a limit, a "
                            f"large number), or leave {k} out to keep its default")
        node = conf
        parts = k.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfError(f"--set {kv!r}: {p!r} is set both as a value and as a group")
        node[parts[-1]] = value
    return conf


def _holds_null(value) -> bool:
    """Whether a parsed ``--set`` value is None or holds one in a JSON object or list."""
    if value is None:
        return True
    if isinstance(value, dict):
        return any(_holds_null(v) for v in value.values())
    if isinstance(value, list):
        return any(_holds_null(v) for v in value)
    return False


def overlay(first: dict | None, then: dict | None) -> dict:
    """Two partial configurations as one, ``then`` over ``first`` (``--set`` values under a stage's
    flags): nested dicts are combined key by key, a None in ``then`` means "not given" and keeps
    ``first``'s value. Neither is checked here: :func:`resolve` names unknown keys."""
    out = copy.deepcopy(first) if first else {}
    for k, v in (then or {}).items():
        if v is None:
            continue
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = overlay(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out
