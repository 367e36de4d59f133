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


def run_stage(tool: str, doc: str, stages: dict, handlers: dict, argv: list) -> int:
    """Run the stage of a multi-stage command (``codebook``, ``detect``) that ``argv[0]`` names:
    ``run(f"{tool} {stage}", handlers[stage], argv[1:], f"{tool} {stage}")``. stages: {name: one-line
    help}; handlers: {name: fn(argv, prog)} (a handler imports what its stage needs, so the others'
    imports wait). ``-h``/``--help`` prints the usage (the docstring's second paragraph, then the stages) and
    returns 0; no or an unknown stage is one line ``tool: error: ...`` and 2."""
    if argv[:1] in (["-h"], ["--help"]):
        print(doc.split("\n\n")[1] + "\n" + "\n".join(f"  {k:6s} {v}" for k, v in stages.items()))
        return 0
    if not argv or argv[0] not in stages:
        what = f"unknown stage {argv[0]!r}" if argv else "no stage given"
        print(f"{tool}: error: {what}; expected one of {sorted(stages)} (see {tool} --help)", file=sys.stderr)
        return 2
    prog = f"{tool} {argv[0]}"
    return run(prog, handlers[argv[0]], argv[1:], prog)
