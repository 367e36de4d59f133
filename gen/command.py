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
    required flag) prints one line ``prog: error: ...; see prog --help`` and exits 2.

    Every command's ``--help`` has one form: the description, the flags (each with what it is, its
    unit and its default), then ``example:`` and the command lines of ``example`` (a string, one
    command a line, indented as given: the epilog keeps its line breaks)."""

    def __init__(self, *args, example: str | None = None, **kwargs):
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        if example:
            kwargs["epilog"] = example_text(example)
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}; see {self.prog} --help\n")


def example_text(example: str) -> str:
    """The ``example:`` section a command's help ends with: the heading, then each line of
    ``example`` indented by two spaces."""
    return "example:\n" + "\n".join(f"  {line}" for line in example.strip("\n").splitlines())


def add_set(ap, what: str, recorded: str, example: str) -> None:
    """The ``--set KEY=VALUE ...`` flag of a stage with a configuration (:func:`gen.conf.parse_sets`
    reads it): ``what`` names the configuration and where its keys are documented, ``recorded``
    where the resolved configuration is written, ``example`` one setting."""
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help=f"set keys of {what}: values are JSON, else taken as a string, a.b=V sets a nested "
                         f"key, a flag given beside wins; the resolved configuration is recorded in {recorded} "
                         f"(e.g. --set {example}; default: none)")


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


def stage_help(tool: str, doc: str, stages: dict, example: str) -> str:
    """The ``tool --help`` text: the first line of ``doc``, its second paragraph (the stages'
    usage), the stages with their one-line help, where each stage's flags are described, and the
    ``example:`` section."""
    width = max(len(k) for k in stages)
    return (doc.strip().splitlines()[0].replace("``", "") + "\n\n" + doc.split("\n\n")[1].strip("\n") + "\n\nstages:\n"
            + "\n".join(f"  {k:{width}s}  {v}" for k, v in stages.items())
            + f"\n\n{tool} STAGE --help describes a stage's flags, their units and defaults.\n\n"
            + example_text(example) + "\n")


def run_stage(tool: str, doc: str, stages: dict, handlers: dict, argv: list, example: str) -> int:
    """Run the stage of a multi-stage command (``gen``, ``codebook``, ``detect``) that ``argv[0]`` names:
    ``run(f"{tool} {stage}", handlers[stage], argv[1:], f"{tool} {stage}")``. stages: {name: one-line
    help}; handlers: {name: fn(argv, prog)} (a handler imports what its stage needs, so the others'
    imports wait). ``-h``/``--help`` prints :func:`stage_help` (the docstring's second paragraph, the
    stages, ``example``) and returns 0; no or an unknown stage is one line ``tool: error: ...`` and 2."""
    if argv[:1] in (["-h"], ["--help"]):
        print(stage_help(tool, doc, stages, example), end="")
        return 0
    if not argv or argv[0] not in stages:
        what = f"unknown stage {argv[0]!r}" if argv else "no stage given"
        print(f"{tool}: error: {what}; expected one of {sorted(stages)} (see {tool} --help)", file=sys.stderr)
        return 2
    prog = f"{tool} {argv[0]}"
    return run(prog, handlers[argv[0]], argv[1:], prog)
