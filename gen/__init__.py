"""patchvote.gen: model preparation, view sampling, Blender rendering of views and scenes.

Layout: ``gen/formats/`` reads and writes every file format (Blender-safe); ``gen/blender/`` is
the only package that imports ``bpy`` (it runs only inside Blender); the entry scripts
``render_views.py`` and ``render_scenes.py`` run in Blender and keep bpy behind ``gen.blender``;
``launcher.py`` starts Blender from the host. The modules in ``BLENDER_SAFE`` (and every module
of ``gen.formats``) import only numpy, the standard library and each other, so the bpy scripts
can use them inside Blender's own Python. Everything else is host-side (trimesh, pymeshlab,
OpenEXR, Pillow, scipy). This file stays import-free.

Geometry has one owner each, used by every package above: :mod:`gen.conventions` (units, frames,
``project``, ``backproject``), :mod:`gen.rotations` (``is_rotation`` with its one tolerance,
``angle_deg``, ``rodrigues``), :mod:`gen.raster` (the z-buffer rasteriser) and :mod:`gen.surface`
(an object's surface sample and meshes, as the detector's verification uses them).
"""

BLENDER_SAFE = ("conventions", "rotations", "viewsampling", "presets", "sensor", "scene_layout", "viewplan", "errors", "conf",
                "command", "formats")
"""Modules and packages (walked) that the bpy scripts may import inside Blender's Python."""
