"""bpy side of the synthetic test scenes: table, lit materials, lights, geometry pass.

Runs only inside Blender. Builds on :mod:`gen.blender.scene` (the fixed camera at the
origin, the 'camera_space' empty, mm units, the AOVs). Everything placed in a scene hangs
from 'camera_space' and is positioned by its model-to-camera pose.

Two kinds of render per frame:
* the *colour pass*: lit materials (Principled BSDF with the models' vertex colours, a
  procedurally textured table), real lights with shadows, ``samples`` Cycles samples, a normal
  pixel filter;
* the *geometry pass*: one sample, minimal filter, every object drawn with the view-layer
  material override that writes the AOVs (object coordinates, planar depth and 'inst', the
  object's pass index: gt index + 1 for annotated instances, 0 for everything else).
"""
from __future__ import annotations

import bpy
import numpy as np

from .scene import link, set_aov_name, add_geometry_aovs, attach, empty_material, set_model_pose

INST_AOV = "inst"


def add_inst_aov(scene):
    vl = scene.view_layers[0]
    if INST_AOV not in {a.name for a in vl.aovs}:
        a = vl.aovs.add()
        a.name = INST_AOV
        a.type = "VALUE"


def geometry_material():
    """The override material of the geometry pass: black emission, AOVs objcoord, planarz, inst."""
    if "patchvote_geometry" in bpy.data.materials:
        return bpy.data.materials["patchvote_geometry"]
    mat, nt = empty_material("patchvote_geometry")
    # the faint emission only keeps the shader alive; as a light it would make every triangle of the
    # scene a light source (Blender >= 3.5 rebuilds its light tree over them per render)
    if hasattr(mat.cycles, "emission_sampling"):
        mat.cycles.emission_sampling = "NONE"
    elif hasattr(mat.cycles, "sample_as_light"):
        mat.cycles.sample_as_light = False
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    emit = nt.nodes.new("ShaderNodeEmission")
    emit.inputs["Strength"].default_value = 1.0e-6  # not 0: Cycles would fold the shader away, AOVs too
    link(nt, emit.outputs["Emission"], out.inputs["Surface"])
    add_geometry_aovs(nt)
    info = nt.nodes.new("ShaderNodeObjectInfo")
    a3 = nt.nodes.new("ShaderNodeOutputAOV")
    set_aov_name(a3, INST_AOV)
    link(nt, info.outputs["Object Index"], a3.inputs["Value"])
    return mat


def lit_material(name: str, color=None, roughness: float = 0.6):
    """Principled BSDF; base colour from the 'Col' colour attribute, or ``color`` (linear RGB)."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Roughness"].default_value = float(roughness)
    if color is None:
        col = nt.nodes.new("ShaderNodeVertexColor")
        col.layer_name = "Col"
        link(nt, col.outputs["Color"], bsdf.inputs["Base Color"])
    else:
        bsdf.inputs["Base Color"].default_value = (*[float(c) for c in color], 1.0)
    return mat


def table_material(rng: np.random.Generator):
    """A procedurally textured table top: two random colours mixed by noise and a checker."""
    mat = bpy.data.materials.new("table")
    mat.use_nodes = True
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Roughness"].default_value = float(rng.uniform(0.4, 0.9))
    coord = nt.nodes.new("ShaderNodeTexCoord")
    noise = nt.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = float(rng.uniform(0.002, 0.02))  # per mm
    chk = nt.nodes.new("ShaderNodeTexChecker")
    chk.inputs["Scale"].default_value = float(rng.uniform(0.002, 0.01))
    c1, c2 = rng.uniform(0.05, 0.7, 3), rng.uniform(0.05, 0.7, 3)
    chk.inputs["Color1"].default_value = (*c1, 1.0)
    chk.inputs["Color2"].default_value = (*(0.6 * c1 + 0.4 * c2), 1.0)
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].color = (*c2, 1.0)
    ramp.color_ramp.elements[1].color = (*np.clip(c2 * 1.6, 0, 1), 1.0)
    mult = nt.nodes.new("ShaderNodeVectorMath")
    mult.operation = "MULTIPLY"
    link(nt, coord.outputs["Object"], noise.inputs["Vector"])
    link(nt, coord.outputs["Object"], chk.inputs["Vector"])
    link(nt, noise.outputs["Fac"], ramp.inputs["Fac"])
    link(nt, ramp.outputs["Color"], mult.inputs[0])
    link(nt, chk.outputs["Color"], mult.inputs[1])
    link(nt, mult.outputs[0], bsdf.inputs["Base Color"])
    return mat


def add_object(name: str, mesh, space, R_m2c, t_m2c, pass_index: int = 0):
    """Link a new object using ``mesh`` under 'camera_space' at pose (R, t) (model -> camera, mm)."""
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.pass_index = int(pass_index)
    attach(obj, space)
    set_model_pose(obj, R_m2c, t_m2c)
    return obj


def add_light(spec: dict, space, R_w2c, t_w2c, power_scale: float):
    """A point or area light at ``spec['location']`` (world, mm), or the world's ambient strength."""
    scene = bpy.context.scene
    if spec["kind"] == "AMBIENT":
        world = scene.world
        world.color = (spec["strength"],) * 3
        return None
    data = bpy.data.lights.new("light", type=spec["kind"])
    data.energy = float(spec["power"]) * power_scale
    data.color = tuple(spec["color"])
    if spec["kind"] == "AREA":
        data.size = float(spec["size"])
    if hasattr(data, "shadow_soft_size") and spec["kind"] == "POINT":
        data.shadow_soft_size = 20.0
    obj = bpy.data.objects.new("light", data)
    scene.collection.objects.link(obj)
    attach(obj, space)
    # an area light faces down its local -z: aim it at the camera-frame point below it
    loc_w = np.asarray(spec["location"])
    R = np.asarray(R_w2c)
    set_model_pose(obj, R, R @ loc_w + np.asarray(t_w2c))
    return obj


def mesh_objects() -> list:
    """Every mesh object of the current file."""
    return [o for o in bpy.data.objects if o.type == "MESH"]


def clear_frame(keep: set[str]):
    """Remove the objects (and their light data) of the previous frame, except names in ``keep``."""
    for obj in list(bpy.data.objects):
        if obj.name not in keep:
            data = obj.data
            bpy.data.objects.remove(obj, do_unlink=True)
            if data is not None and data.users == 0:
                if isinstance(data, bpy.types.Light):
                    bpy.data.lights.remove(data)
                elif isinstance(data, bpy.types.Mesh) and data.get("patchvote_frame"):
                    bpy.data.meshes.remove(data)
    for m in list(bpy.data.materials):
        if m.users == 0 and not m.use_fake_user:
            bpy.data.materials.remove(m)


def set_pass(scene, kind: str, samples: int = 16, filter_width: float = 1.5, bounces: int = 3):
    """Switch between the 'color' and the 'geometry' pass."""
    cy = scene.cycles
    vl = scene.view_layers[0]
    if kind == "geometry":
        vl.material_override = geometry_material()
        cy.samples = 1
        cy.filter_width = 0.01
        cy.max_bounces = 0
    elif kind == "color":
        vl.material_override = None
        cy.samples = int(samples)
        cy.filter_width = float(filter_width)
        cy.max_bounces = int(bounces)
        for k in ("diffuse_bounces", "glossy_bounces"):
            setattr(cy, k, min(int(bounces), 2))
    else:
        raise ValueError(f"unknown pass {kind!r}")
