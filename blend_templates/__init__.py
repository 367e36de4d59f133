"""The view-rendering scene template: ``views_scene.json`` (its description) and
``make_templates.py`` (builds it into a .blend for the running Blender). Installed with the
project so that an installed copy can render; found with :mod:`importlib.resources`."""
