"""Built-in procedural objects: coloured meshes the project makes itself (no third-party data).

Used by the demo (``detect demo``) and by the fast tests. Each object is deterministic,
in millimetres, centred near the origin with +z up, and carries vertex colours
with detail at the scale of a 5 cm patch (stripes, checkers, colour gradients).
"""
from __future__ import annotations

import numpy as np

from .conventions import hsv_to_rgb
from .models import Model, subdivide_with_attrs
from .errors import InputError

BUILTIN = ("block", "can", "lamp")
# BOP models_info symmetries of the built-in objects. The lamp is a body of revolution about +z and
# its shade's hue turns by only 0.05 six times around: no view fixes its turn about the axis. The
# block (off-centre knob, hue gradient) and the can (its label) have none.
SYMMETRIES = {"lamp": {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}}


def _dense(mesh, max_edge: float):
    v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    while np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=2).max() > max_edge:
        v, f = subdivide_with_attrs(v, f)
    return v, f


def _cylinder(radius: float, height: float, sections: int, stacks: int, z0: float = 0.0):
    """Closed cylinder around +z from z0 - height/2 to z0 + height/2 with even quads (as triangles)."""
    a = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    z = np.linspace(-height / 2, height / 2, stacks + 1) + z0
    ring = np.stack([np.cos(a), np.sin(a)], 1) * radius
    v = np.concatenate([np.column_stack([np.tile(ring, (len(z), 1)), np.repeat(z, sections)]),
                        [[0, 0, z[0]], [0, 0, z[-1]]]])
    i = np.arange(sections)
    j = (i + 1) % sections
    f = []
    for s in range(stacks):
        a0, a1 = s * sections + i, s * sections + j
        b0, b1 = a0 + sections, a1 + sections
        f += [np.stack([a0, a1, b1], 1), np.stack([a0, b1, b0], 1)]
    bot, top = len(v) - 2, len(v) - 1
    f += [np.stack([np.full(sections, bot), j, i], 1),
          np.stack([np.full(sections, top), stacks * sections + i, stacks * sections + j], 1)]
    return v, np.concatenate(f).astype(np.int64)


def make(name: str = "block") -> Model:
    """One built-in object by name ('block', 'can', 'lamp'). Returns a Model in mm with colours."""
    import trimesh

    if name == "block":
        # an 80 x 60 x 50 mm box with a cylindrical knob; checkered faces and a hue gradient
        box = trimesh.creation.box((80.0, 60.0, 50.0))
        v1, f1 = _dense(box, 4.0)
        v2, f2 = _cylinder(15.0, 30.0, 48, 10)
        v2 += (15.0, 0.0, 35.0)
        v = np.concatenate([v1, v2])
        f = np.concatenate([f1, f2 + len(v1)])
        chk = ((np.floor(v[:, 0] / 20) + np.floor(v[:, 1] / 20) + np.floor(v[:, 2] / 20)) % 2).astype(float)
        hue = 0.55 + 0.25 * (v[:, 0] + 40) / 80
        c = hsv_to_rgb(hue, 0.7, 0.45 + 0.45 * chk)
        c[len(v1):] = hsv_to_rgb(np.full(len(v2), 0.08), 0.85, 0.9) * (0.7 + 0.3 * (np.sin(v2[:, 2] / 3) > 0))[:, None]
    elif name == "can":
        # a 66 mm x 120 mm cylinder with coloured bands and a label-like pattern
        v, f = _cylinder(33.0, 120.0, 96, 60)
        ang = np.arctan2(v[:, 1], v[:, 0])
        band = (np.floor((v[:, 2] + 60) / 15) % 3).astype(int)
        base = np.array([[0.8, 0.1, 0.1], [0.95, 0.85, 0.2], [0.1, 0.3, 0.8]])[band]
        label = (np.abs(ang) < 0.9) & (np.abs(v[:, 2]) < 30)
        base[label] = 0.9 * np.stack([np.full(label.sum(), 1.0), 0.9 + 0.1 * np.sin(8 * ang[label]),
                                      0.8 + 0.2 * np.cos(v[label, 2] / 4)], 1)
        c = base
    elif name == "lamp":
        # a cone shade on a stem and a disc foot: thin parts and concavities
        shade = trimesh.creation.cone(radius=50.0, height=55.0, sections=64)
        shade.apply_translation((0, 0, 95.0))
        parts = [_cylinder(45.0, 10.0, 64, 2), _cylinder(6.0, 110.0, 24, 40, 60.0), _dense(shade, 6.0)]
        v = np.concatenate([p[0] for p in parts])
        offs = np.cumsum([0] + [len(p[0]) for p in parts])
        f = np.concatenate([p[1] + o for p, o in zip(parts, offs)])
        v[:, 2] -= 75.0
        c = np.zeros_like(v)
        c[offs[0]:offs[1]] = (0.2, 0.2, 0.22)
        c[offs[1]:offs[2]] = (0.75, 0.75, 0.7)
        sv = v[offs[2]:]
        c[offs[2]:] = hsv_to_rgb(0.12 + 0.05 * np.sin(np.arctan2(sv[:, 1], sv[:, 0]) * 6), 0.6, 0.95)
    else:
        raise InputError(f"unknown built-in object {name!r}; expected one of {BUILTIN}")
    return Model(v, f, np.clip(c, 0, 1).astype(np.float32), source=f"builtin:{name}", units_in_file="mm",
                 report=[f"built-in procedural object '{name}'"])
