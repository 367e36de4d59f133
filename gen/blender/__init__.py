"""Everything that imports ``bpy``: the scene builders and helpers used by the entry scripts
``gen/render_views.py`` and ``gen/render_scenes.py``. Runs only inside Blender. Import-free."""
