"""bpy side of the domain randomisation (:mod:`gen.domain`): textured materials, walls, markers.

Runs only inside Blender (3.4 to 5.x: the texture nodes used exist in all of them). Textures
read the object's own coordinates in mm, so a texture's ``scale`` is in cycles per mm.
"""
from __future__ import annotations

import bpy
import numpy as np

from .scene import link

_NODES = {"noise": ("ShaderNodeTexNoise", "Fac"), "checker": ("ShaderNodeTexChecker", "Fac"),
          "wave": ("ShaderNodeTexWave", "Fac"), "voronoi": ("ShaderNodeTexVoronoi", "Distance"),
          "bricks": ("ShaderNodeTexBrick", "Fac")}


def textured_material(name: str, spec: dict):
    """A Principled BSDF whose base colour is ``spec`` (:func:`gen.domain.texture`): two linear
    colours mixed by a procedural texture of the object's coordinates, or the first colour alone
    for kind 'plain'."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Roughness"].default_value = float(spec["roughness"])
    c1, c2 = ([float(x) for x in c] + [1.0] for c in spec["colors"])
    if spec["kind"] == "plain":
        bsdf.inputs["Base Color"].default_value = c1
        return mat
    kind, out = _NODES[spec["kind"]]
    coord = nt.nodes.new("ShaderNodeTexCoord")
    tex = nt.nodes.new(kind)
    tex.inputs["Scale"].default_value = float(spec["scale"])
    link(nt, coord.outputs["Object"], tex.inputs["Vector"])
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].color = c1
    ramp.color_ramp.elements[1].color = c2
    link(nt, tex.outputs[out], ramp.inputs["Fac"])
    link(nt, ramp.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def own_material(obj, mat) -> None:
    """Give ``obj`` its own ``mat`` (linked to the object), leaving its shared mesh's material to the others."""
    obj.material_slots[0].link = "OBJECT"
    obj.material_slots[0].material = mat


def quad_faces() -> np.ndarray:
    """The two triangles of a quad's corners 0-1-2-3."""
    return np.array([[0, 1, 2], [0, 2, 3]], np.int64)


def object_material(name: str, look: dict, color=None):
    """An annotated object's material under the domain randomisation: its vertex colours ('Col'
    attribute; or the linear ``color`` when it has none) times ``look['gain']`` (3,) and times
    1 + mottle (noise - 1/2), a slow noise of the object's coordinates; Principled BSDF with
    ``look['roughness']`` (:func:`gen.domain.appearance`)."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Roughness"].default_value = float(look["roughness"])
    gain = nt.nodes.new("ShaderNodeVectorMath")
    gain.operation = "MULTIPLY"
    gain.inputs[1].default_value = [float(g) for g in look["gain"]]
    if color is None:
        col = nt.nodes.new("ShaderNodeVertexColor")
        col.layer_name = "Col"
        link(nt, col.outputs["Color"], gain.inputs[0])
    else:
        gain.inputs[0].default_value = [float(c) for c in color]
    coord = nt.nodes.new("ShaderNodeTexCoord")
    noise = nt.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = float(look["mottle_scale"])
    link(nt, coord.outputs["Object"], noise.inputs["Vector"])
    fac = nt.nodes.new("ShaderNodeMath")
    fac.operation = "MULTIPLY_ADD"   # noise * mottle + (1 - mottle / 2)
    link(nt, noise.outputs["Fac"], fac.inputs[0])
    fac.inputs[1].default_value = float(look["mottle"])
    fac.inputs[2].default_value = 1.0 - float(look["mottle"]) / 2
    scale = nt.nodes.new("ShaderNodeVectorMath")
    scale.operation = "SCALE"
    link(nt, gain.outputs["Vector"], scale.inputs[0])
    link(nt, fac.outputs["Value"], scale.inputs["Scale"])
    link(nt, scale.outputs["Vector"], bsdf.inputs["Base Color"])
    return mat
