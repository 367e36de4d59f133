"""The project's error types: one base class for every error a user can cause.

Blender-safe: standard library only. Every command (``gen``, ``codebook``, ``detect`` and the
Blender scripts) runs through :func:`gen.command.run`, which turns a :class:`PatchvoteError` or an
``OSError`` into one line ``prog: error: <file or value>: <what is wrong>; <what to do>`` and exit
code 2; anything else is a bug and keeps its traceback.

The subclasses also derive from the built-in type a caller would expect (``ValueError`` for bad
values, ``RuntimeError`` for a failed tool), so ``except ValueError`` keeps working.
"""
from __future__ import annotations


class PatchvoteError(Exception):
    """Bad input or a refused operation. The message names the file or value, says what was
    expected and what to do."""


class ConfError(PatchvoteError, ValueError):
    """A configuration value, preset, flag or ``--set`` item that is unknown or out of range."""


class InputError(PatchvoteError, ValueError):
    """A value or array given to a function that is out of range or of the wrong shape or dtype."""


class FormatError(PatchvoteError, ValueError):
    """A file that does not read as its format (truncated, corrupt, wrong types or shapes)."""


class ModelError(PatchvoteError, ValueError):
    """A mesh that cannot be loaded, prepared or rendered as it is."""


class OutputError(PatchvoteError):
    """An output folder that holds something else, is locked by another writer, or cannot be written."""


class BlenderError(PatchvoteError, RuntimeError):
    """Blender was not found, or a script failed in it; ``output`` carries Blender's last lines."""

    def __init__(self, message: str, output: str = ""):
        super().__init__(message)
        self.output = output


class RenderError(PatchvoteError, RuntimeError):
    """A render that came out empty or wrong (no object pixel, failed back-projection check)."""


class DescriptorError(PatchvoteError, ValueError):
    """Descriptor weights or patches that cannot be used as they are."""
