"""Find a Blender and run the project's bpy scripts in it as a subprocess.

Two kinds of backend, both supported everywhere:

* a Blender executable (e.g. Debian's ``blender`` 3.4): run as
  ``blender --background --factory-startup --python-exit-code 1 --python SCRIPT -- ARGS``;
* a Python interpreter that can ``import bpy`` (the PyPI ``bpy`` wheel, 4.2 to 5.x, in its
  own virtual environment since it pins numpy<2): run as ``python SCRIPT -- ARGS``.

Lookup order: the ``blender`` argument, ``$BLENDER`` (either kind), ``$PATCHVOTE_BPY_PYTHON``,
``blender`` on ``PATH``, then ``.venv-bpy/bin/python`` in the repository.

The scripts are found where the ``gen`` package lies (a source checkout or an installed copy),
through :mod:`importlib.resources`; they import ``gen`` from there and nothing else found there
(see the top of ``gen/render_views.py``), so an installed copy's site-packages (numpy 2, torch)
stays out of Blender's Python. They run in the caller's working folder.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections import deque
from importlib import resources
from pathlib import Path

from .command import ERROR_CLASS_TAG, LAUNCHED_ENV
from .errors import BlenderError
from .formats.lock import HOLDER_ENV

REPO = Path(__file__).resolve().parents[1]  # a source checkout's root (only used to look for .venv-bpy)
INSTALL_HINT = ("install one with 'apt-get install -y blender python3-numpy' (Blender 3.4), or make a venv with "
                "the bpy wheel ('python3.11 -m venv .venv-bpy && .venv-bpy/bin/pip install \"bpy==5.*\" \"numpy<2\"'), "
                "or point BLENDER= at a Blender executable or at a Python that can import bpy")


def _is_python(path: str) -> bool:
    return "python" in Path(path).name.lower()


def find_blender(blender: str | None = None) -> list[str]:
    """The command prefix for a Blender backend; raises BlenderError with install help if none is found."""
    cands = [blender, os.environ.get("BLENDER"), os.environ.get("PATCHVOTE_BPY_PYTHON"), shutil.which("blender"),
             str(REPO / ".venv-bpy" / "bin" / "python")]
    for c in cands:
        if not c:
            continue
        exe = shutil.which(c) or (c if Path(c).is_file() and os.access(c, os.X_OK) else None)
        if exe is None:
            if c in (blender, os.environ.get("BLENDER")) and c:
                raise BlenderError(f"Blender not found at {c!r}; {INSTALL_HINT}")
            continue
        exe = os.path.abspath(exe)  # a relative --blender is the caller's, wherever the script runs
        return [exe] if _is_python(exe) else [exe, "--background", "--factory-startup", "--python-exit-code", "1",
                                              "--python"]
    raise BlenderError(f"no Blender found; {INSTALL_HINT}")


def blender_version(blender: str | None = None) -> str:
    """Version string of the backend, e.g. '3.4.1' or '5.0.1'."""
    cmd = find_blender(blender)
    if _is_python(cmd[0]):
        out = subprocess.run([cmd[0], "-c", "import bpy; print(bpy.app.version_string)"], capture_output=True, text=True)
    else:
        out = subprocess.run([cmd[0], "--version"], capture_output=True, text=True)
    if out.returncode != 0:
        raise BlenderError(f"{cmd[0]} failed to report its version:\n{out.stdout}{out.stderr}")
    for line in out.stdout.splitlines():
        line = line.replace("Blender", "").strip()
        if line and line[0].isdigit():
            return line.split()[0]
    raise BlenderError(f"cannot read a version from {cmd[0]}'s output:\n{out.stdout}")


def _error_class(lines) -> type:
    """The PatchvoteError subclass a script reported (gen.command.run), as a BlenderError that is
    also that class (so ``except RenderError`` and ``except BlenderError`` both catch it)."""
    from . import errors
    named = [ln[len(ERROR_CLASS_TAG):].strip() for ln in lines if ln.startswith(ERROR_CLASS_TAG)]
    cls = getattr(errors, named[-1], None) if named else None
    if not (isinstance(cls, type) and issubclass(cls, errors.PatchvoteError)) or issubclass(cls, BlenderError):
        return BlenderError
    return type(cls.__name__, (cls, BlenderError), {"__module__": "gen.errors"})
def script_path(script) -> Path:
    """The file of ``script``: '<package>/<file>' (e.g. 'gen/render_views.py') in the installed or
    checked-out package, or an absolute path."""
    if Path(script).is_absolute():
        return Path(script)
    package, _, name = str(script).replace(os.sep, "/").rpartition("/")
    try:
        path = resources.files(package.replace("/", ".")) / name
    except ModuleNotFoundError as e:
        raise BlenderError(f"{script}: no package {package!r} to find the script in; reinstall patchvote") from e
    if not isinstance(path, Path):  # Blender runs files, and imports gen from beside them
        raise BlenderError(f"{script}: patchvote is installed as an archive ({path}); install it unpacked "
                           f"(pip install does)")
    if not path.is_file():
        raise BlenderError(f"{path}: the Blender script {script} is missing from this patchvote; reinstall it")
    return path


def run_script(script, args: list[str], blender: str | None = None, echo=sys.stderr, timeout: float | None = None,
               started: list | None = None) -> str:
    """Run ``script`` ('<package>/<file>', e.g. 'gen/render_views.py', see :func:`script_path`) in
    Blender with ``args``, in the caller's working folder.

    Progress lines the script prints on stderr are echoed to ``echo`` as they come. Pass path
    arguments absolute (the callers resolve them once, at their entry).
    Returns the combined output; raises BlenderError carrying the last 80 lines on failure.
    started: a list the Blender process (its ``Popen``) is appended to, for a caller that must be
    able to stop it from another thread.
    """
    cmd = find_blender(blender) + [str(script_path(script)), "--"] + [str(a) for a in args]
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)  # keep the host's packages (numpy 2) out of Blender's Python
    env.pop("PYTHONHOME", None)
    env[HOLDER_ENV] = str(os.getpid())  # a lock this process holds is the script's too (gen.formats.lock)
    env[LAUNCHED_ENV] = "1"  # the script reports its error's class (gen.command.run)
    # A Blender built against the system Python (Debian's) finds its standard library through the
    # first python3 on PATH; a virtualenv or pyenv Python there would lend it the wrong one.
    env["PATH"] = os.pathsep.join([str(Path(cmd[0]).parent), env.get("PATH", "")])
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    if started is not None:
        started.append(proc)
    tail: deque[str] = deque(maxlen=80)
    lines = []
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line)
        tail.append(line)
        if echo is not None and not line.startswith(ERROR_CLASS_TAG) and (
                line.startswith("  [") or line.startswith("render_") or "warning" in line or "error" in line.lower()):
            echo.write(line)
            echo.flush()
    code = proc.wait(timeout=timeout)
    if code != 0:
        output = "".join(tail)
        # the scripts report bad input as one line 'prog: error: ...' (gen.command.run): pass it on
        said = [ln.split(": error: ", 1)[1].strip() for ln in lines if ": error: " in ln and not ln.startswith(" ")]
        if said:
            raise _error_class(lines)(said[-1], output)
        raise BlenderError(f"{script} failed in {cmd[0]} (exit code {code}); Blender's last lines: "
                           + " | ".join(ln.strip() for ln in list(tail)[-6:] if ln.strip()), output)
    return "".join(lines)
