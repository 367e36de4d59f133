"""Readers and writers of every file format patchvote uses (EXR, PNG, PLY, view folders, BOP,
atomic writes). Blender-safe: numpy and the standard library only. Import-free."""
