"""patchvote.gen: model preparation, view sampling, Blender rendering of views and scenes.

The modules in ``BLENDER_SAFE`` import only numpy, the standard library and each other, so
the bpy scripts (``render_views.py``, ``render_scenes.py``) can use them inside Blender's own
Python; ``blender_scene`` and ``blender_tabletop`` need ``bpy`` and run only there. Everything
else is host-side (trimesh, pymeshlab, OpenEXR, Pillow, scipy).
"""

BLENDER_SAFE = ("conventions", "viewsampling", "fileio", "exrfile", "presets", "plyfile", "viewfile", "bop", "pngfile",
                "sensor", "bopwrite", "scene_layout")
