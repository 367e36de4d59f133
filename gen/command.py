"""The one command-line wrapper every patchvote command runs through.

Blender-safe: standard library only. :func:`run` calls a command's function; a
:class:`gen.errors.PatchvoteError` or an ``OSError`` (bad input, a refused or failed write)
becomes one line ``prog: error: ...`` on stderr and exit code 2; an interruption exits 130.
Anything else is a bug and keeps its traceback. Under the launcher (``$PATCHVOTE_LAUNCHED``) the
error's class name goes first on a line of its own, so the host re-raises the same type.
"""
from __future__ import annotations

import argparse
import os
import sys

from .errors import PatchvoteError

LAUNCHED_ENV = "PATCHVOTE_LAUNCHED"  # set by gen.launcher.run_script for the scripts it starts
ERROR_CLASS_TAG = "patchvote-error-class: "


class ArgumentParser(argparse.ArgumentParser):
    """argparse under the same contract: a flag it cannot parse (``--frames abc``, a missing
    required flag) prints one line ``prog: error: ...; see prog --help`` and exits 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}; see {self.prog} --help\n")


def one_line(exc: BaseException) -> str:
    """The first line of an exception's message (Blender's output and the like stay on the object)."""
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]


def run(prog: str, fn, /, *args, **kwargs) -> int:
    """Call ``fn(*args, **kwargs)``; return its result if an int (else 0), 2 on bad input, 130 on Ctrl-C."""
    try:
        code = fn(*args, **kwargs)
    except (PatchvoteError, OSError) as exc:
        if isinstance(exc, PatchvoteError) and os.environ.get(LAUNCHED_ENV):
            # started by gen.launcher.run_script: tell it the type, so the host raises the same one
            print(f"{ERROR_CLASS_TAG}{type(exc).__name__}", file=sys.stderr)
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    return code if isinstance(code, int) and not isinstance(code, bool) else 0
