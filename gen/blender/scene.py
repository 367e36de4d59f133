"""Building the view-rendering scene in ``bpy`` (and the pieces the scene renderer shares).

Runs only inside Blender (``blender -b -P``) or where the ``bpy`` wheel is
importable. Supported: Blender 3.4 (Debian) and the PyPI ``bpy`` 4.2 to 5.x. The
version differences (EXR multilayer setting, node socket names) are handled
here and nowhere else. Geometry (poses, intrinsics, crops) is computed in plain
numpy by :mod:`gen.conventions` and :mod:`gen.viewsampling`.

Units: the scene is modelled in millimetres (one Blender unit = 1 mm,
``unit_settings.scale_length = 0.001``), so the depth AOV (camera-space z, which
equals the view layer's Z pass bit for bit; the Z pass itself is off) and the
object-space AOV come out in millimetres with no conversion.

Lighting (``shading`` preset): an emission shader computes
``albedo * (ambient + diffuse * max(0, n . v))`` where v points to the camera,
a headlight plus ambient term. It is exact with one sample (no noise, no
shadows, since a headlight casts none that the camera sees), deterministic, and
resembles an RGB-D sensor with a roughly co-located light in a lit room.
"""
from __future__ import annotations

import bpy
import numpy as np

from ..conventions import blender_intrinsics, blender_object_matrix

AOV_NAME = "objcoord"
DEPTH_AOV = "planarz"


def version() -> tuple[int, int, int]:
    return tuple(bpy.app.version)


def reset_scene():
    """Start from an empty factory scene (no cube, lamp or camera)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def link(nt, a, b):
    """Connect socket ``a`` to socket ``b`` in node tree ``nt``."""
    nt.links.new(a, b)


def set_aov_name(node, name: str):
    """Point an AOV Output node at the view layer's AOV ``name``."""
    # Blender 4+ calls the AOV output's target 'aov_name'; 3.x uses the node's 'name'.
    if hasattr(node, "aov_name"):
        node.aov_name = name
    else:
        node.name = name


def empty_material(name: str):
    """A new node material with no nodes: the caller builds its tree. Returns (material, node tree)."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    return mat, nt


def add_geometry_aovs(nt):
    """Feed the AOVs every renderer reads: object coordinates (Texture Coordinate > Object, mm)
    and planar depth (z of Texture Coordinate > Camera: Blender gives it positive in front of the
    camera, in mm since the scene is modelled in mm; it equals the view layer's Z pass)."""
    tex = nt.nodes.new("ShaderNodeTexCoord")
    aov = nt.nodes.new("ShaderNodeOutputAOV")
    set_aov_name(aov, AOV_NAME)
    link(nt, tex.outputs["Object"], aov.inputs["Color"])
    sep = nt.nodes.new("ShaderNodeSeparateXYZ")
    zaov = nt.nodes.new("ShaderNodeOutputAOV")
    set_aov_name(zaov, DEPTH_AOV)
    link(nt, tex.outputs["Camera"], sep.inputs[0])
    link(nt, sep.outputs["Z"], zaov.inputs["Value"])


def build_material(name: str, has_colors: bool, ambient: float = 0.35, diffuse: float = 0.65, grey: float = 0.32):
    """Emission material: colour attribute (or grey) times headlight shading; AOVs of object
    coordinates and planar depth. Node names 'shading' (MULTIPLY_ADD: inputs 1 = diffuse,
    2 = ambient) and 'emission' let :func:`configure` change the values after loading a template."""
    mat, nt = empty_material(name)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    emit = nt.nodes.new("ShaderNodeEmission")
    geo = nt.nodes.new("ShaderNodeNewGeometry")
    dot = nt.nodes.new("ShaderNodeVectorMath")
    dot.operation = "DOT_PRODUCT"
    clamp = nt.nodes.new("ShaderNodeMath")
    clamp.operation = "MAXIMUM"
    clamp.inputs[1].default_value = 0.0
    mad = nt.nodes.new("ShaderNodeMath")
    mad.name = "shading"
    emit.name = "emission"
    mad.operation = "MULTIPLY_ADD"
    mad.inputs[1].default_value = float(diffuse)
    mad.inputs[2].default_value = float(ambient)
    link(nt, geo.outputs["Normal"], dot.inputs[0])
    link(nt, geo.outputs["Incoming"], dot.inputs[1])
    link(nt, dot.outputs["Value"], clamp.inputs[0])
    link(nt, clamp.outputs[0], mad.inputs[0])
    link(nt, mad.outputs[0], emit.inputs["Strength"])
    if has_colors:
        col = nt.nodes.new("ShaderNodeVertexColor")
        col.layer_name = "Col"
        link(nt, col.outputs["Color"], emit.inputs["Color"])
    else:
        emit.inputs["Color"].default_value = (grey, grey, grey, 1.0)
    link(nt, emit.outputs["Emission"], out.inputs["Surface"])
    add_geometry_aovs(nt)
    return mat


def make_mesh(name: str, vertices_mm: np.ndarray, faces: np.ndarray, colors_linear=None, material=None):
    """A mesh datablock from arrays: vertices (N, 3) mm, faces (M, 3) int, colors (N, 3) linear RGB
    or None (stored as the 'Col' point colour attribute), smooth shaded, with ``material``."""
    me = bpy.data.meshes.new(name)
    nv, nf = len(vertices_mm), len(faces)
    me.vertices.add(nv)
    me.vertices.foreach_set("co", np.ascontiguousarray(vertices_mm, np.float32).ravel())
    me.loops.add(3 * nf)
    me.loops.foreach_set("vertex_index", np.ascontiguousarray(faces, np.int32).ravel())
    me.polygons.add(nf)
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * nf, 3, dtype=np.int32))
    if version() < (4, 0, 0):
        me.polygons.foreach_set("loop_total", np.full(nf, 3, np.int32))
    me.update(calc_edges=True)
    me.polygons.foreach_set("use_smooth", np.ones(nf, bool))
    if colors_linear is not None:
        attr = me.color_attributes.new("Col", "FLOAT_COLOR", "POINT")
        rgba = np.ones((nv, 4), np.float32)
        rgba[:, :3] = colors_linear
        attr.data.foreach_set("color", rgba.ravel())
    if material is not None:
        me.materials.append(material)
    return me


def add_mesh(vertices_mm: np.ndarray, faces: np.ndarray, colors_linear, material=None):
    """Add the model as a mesh object (model frame = its local frame, mm) with a view material."""
    if material is None:
        material = bpy.data.materials["patchvote_color" if colors_linear is not None else "patchvote_grey"]
    me = make_mesh("model", vertices_mm, faces, colors_linear, material)
    obj = bpy.data.objects.new("model", me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def setup_render(scene, tpl: dict):
    """Cycles on the CPU, one sample, no bounces, planar-depth and object-coordinate AOVs,
    uncompressed float32 multilayer EXR output (read back by :mod:`gen.formats.exr`); from the
    template description ``tpl`` (``blend_templates/views_scene.json``)."""
    scene.unit_settings.system = "METRIC"
    scene.unit_settings.scale_length = float(tpl["unit_scale_length"])
    r = scene.render
    r.engine = tpl["engine"]
    cy = scene.cycles
    cy.device = tpl["device"]
    cy.samples = int(tpl["samples"])
    cy.preview_samples = 1
    cy.use_denoising = False
    if hasattr(cy, "use_adaptive_sampling"):
        cy.use_adaptive_sampling = False
    cy.max_bounces = int(tpl["max_bounces"])
    for k in ("diffuse_bounces", "glossy_bounces", "transmission_bounces", "volume_bounces", "transparent_max_bounces"):
        if hasattr(cy, k):
            setattr(cy, k, 0)
    if hasattr(cy, "use_auto_tile"):
        cy.use_auto_tile = False
    r.film_transparent = bool(tpl["film_transparent"])
    r.use_persistent_data = True
    world = bpy.data.worlds.new("black")
    world.use_nodes = False
    world.color = (0.0, 0.0, 0.0)
    scene.world = world
    vl = scene.view_layers[0]
    vl.use_pass_z = False  # depth comes from the 'planarz' AOV, bit-identical to the Z pass (one pass fewer)
    vl.use_pass_combined = True
    for name, typ in tpl["aovs"].items():
        aov = vl.aovs.add()
        aov.name = name
        aov.type = typ
    im = r.image_settings
    if version() >= (5, 0, 0):
        im.file_format = "OPEN_EXR"
        im.media_type = "MULTI_LAYER_IMAGE"
    else:
        im.file_format = "OPEN_EXR_MULTILAYER"
    im.color_depth = tpl["exr"]["color_depth"]
    im.exr_codec = tpl["exr"]["codec"]
    r.use_file_extension = True
    r.use_compositing = False
    r.use_sequencer = False
    return scene


def build_template(tpl: dict):
    """The whole template scene: render settings, black world, the fixed camera with its
    'camera_space' empty, and the two model materials. Returns the scene."""
    scene = reset_scene()
    setup_render(scene, tpl)
    cam = bpy.data.cameras.new("camera")
    obj = bpy.data.objects.new("camera", cam)
    scene.collection.objects.link(obj)
    scene.camera = obj
    cam.type = "PERSP"
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width = float(tpl["camera"]["sensor_width"])
    cam.lens_unit = "MILLIMETERS"
    cam.clip_start = float(tpl["camera"]["clip_start"])
    cam.clip_end = float(tpl["camera"]["clip_end"])
    space = bpy.data.objects.new("camera_space", None)
    scene.collection.objects.link(space)
    for name in tpl["materials"]:
        m = build_material(name, has_colors=(name == "patchvote_color"))
        m.use_fake_user = True
    scene["patchvote_template"] = tpl["format"]
    return scene


def load_template(path: str, tpl: dict):
    """Open a template .blend and check that it is one (format string, AOVs, camera)."""
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    scene = bpy.context.scene
    if scene.get("patchvote_template") != tpl["format"]:
        raise RuntimeError(f"{path}: not a patchvote template of format {tpl['format']!r}; "
                           f"rebuild it with blend_templates/make_templates.py")
    names = {a.name for a in scene.view_layers[0].aovs}
    missing = set(tpl["aovs"]) - names
    if missing or "camera_space" not in bpy.data.objects or scene.camera is None:
        raise RuntimeError(f"{path}: template lacks {sorted(missing) or 'its camera'}; rebuild it")
    return scene


def configure(scene, conf: dict, K, width: int, height: int):
    """Apply the run's values: intrinsics, image size, shading, pixel filter, seed, threads.
    Returns the 'camera_space' empty (scales the scene by fy / fx along the camera's y)."""
    cy = scene.cycles
    cy.filter_width = float(conf["filter_width"])
    cy.seed = int(conf["seed"])
    r = scene.render
    r.threads_mode = "FIXED" if conf.get("threads") else "AUTO"
    if conf.get("threads"):
        r.threads = int(conf["threads"])
    from ..conventions import srgb_to_linear
    for name in ("patchvote_color", "patchvote_grey"):
        mat = bpy.data.materials[name]
        if hasattr(mat.cycles, "emission_sampling"):  # Blender >= 3.5
            # The emission shader is the surface colour, not a light: with 'AUTO' every triangle
            # becomes a light and Cycles rebuilds its light tree over them on every render
            # (~80 ms per view at 640x480 on 2 cores). Camera rays see emission either way.
            mat.cycles.emission_sampling = "NONE"
        nt = mat.node_tree
        nt.nodes["shading"].inputs[1].default_value = float(conf["diffuse"])
        nt.nodes["shading"].inputs[2].default_value = float(conf["ambient"])
        if name == "patchvote_grey":
            g = float(srgb_to_linear(conf["grey"]))
            nt.nodes["emission"].inputs["Color"].default_value = (g, g, g, 1.0)
    return set_intrinsics(scene, K, width, height)


def set_intrinsics(scene, K, width: int, height: int):
    """Camera lens, shift and image size for K; returns the 'camera_space' empty, scaled by fy / fx."""
    r = scene.render
    bi = blender_intrinsics(K, width, height, scene.camera.data.sensor_width)
    cam = scene.camera.data
    cam.lens = bi["lens"]
    cam.shift_x = bi["shift_x"]
    cam.shift_y = bi["shift_y"]
    r.resolution_x = bi["resolution_x"]
    r.resolution_y = bi["resolution_y"]
    r.resolution_percentage = 100
    r.pixel_aspect_x = 1.0
    r.pixel_aspect_y = 1.0
    space = bpy.data.objects["camera_space"]
    space.scale = (1.0, bi["y_scale"], 1.0)
    return space


def set_model_pose(model_obj, R, t):
    """Place the model at pose (R, t) (model -> OpenCV camera, mm) in front of the fixed camera."""
    from mathutils import Matrix
    model_obj.matrix_basis = Matrix(blender_object_matrix(R, t).tolist())


def attach(model_obj, space_obj):
    model_obj.parent = space_obj
    from mathutils import Matrix
    model_obj.matrix_parent_inverse = Matrix.Identity(4)


def set_crop(scene, box, width: int, height: int):
    """Render only pixel box (x0, y0, x1, y1), inclusive, OpenCV rows from the top; None = full frame."""
    r = scene.render
    if box is None:
        r.use_border = False
        r.use_crop_to_border = False
        return
    x0, y0, x1, y1 = box
    r.use_border = True
    r.use_crop_to_border = True
    # Blender stores the border as float32 fractions and truncates fraction * size to an
    # integer pixel: aim at pixel centres (+0.5) so that truncation lands on the intended edge.
    r.border_min_x = (x0 + 0.5) / width
    r.border_max_x = min(1.0, (x1 + 1.5) / width)
    r.border_min_y = (height - 1 - y1 + 0.5) / height
    r.border_max_y = min(1.0, (height - y0 + 0.5) / height)


def render_to(scene, path: str):
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
