"""The layout: the modules the bpy scripts import need nothing Blender's Python lacks, only
``gen.blender`` imports bpy, the public names import lazily, and imports point one way between the
packages (gen <- codebook <- detect; benchmarks and scripts above them all), with no cycle and no
command-line module imported by a library module."""
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import gen
from gen import BLENDER_SAFE

BLOCK = ("scipy", "PIL", "OpenEXR", "torch", "trimesh", "pymeshlab", "faiss", "safetensors", "cv2", "numba", "bpy", "mathutils")
ROOT = Path(gen.__file__).parent


def _safe_modules() -> list[str]:
    names = []
    for m in BLENDER_SAFE:
        if (ROOT / m).is_dir():
            names += [f"gen.{m}.{i.name}" for i in pkgutil.walk_packages([str(ROOT / m)])]
        else:
            names.append(f"gen.{m}")
    return names


def test_blender_safe_modules_import_with_host_packages_blocked():
    """The Blender-safe modules and the bpy scripts import with the host packages blocked, and
    nothing but numpy and the standard library besides gen."""
    mods = _safe_modules()
    assert "gen.formats.exr" in mods and "gen.formats.bopwrite" in mods
    code = (
        "import sys, importlib, importlib.abc\n"
        f"BLOCK = {BLOCK!r}\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in BLOCK:\n"
        "            raise ImportError(f'{name} is not available inside Blender')\n"
        "sys.meta_path.insert(0, Block())\n"
        "before = set(sys.modules)\n"
        f"for m in {mods!r}:\n"
        "    importlib.import_module(m)\n"
        "import gen.render_views, gen.render_scenes  # the bpy scripts (bpy comes in through gen.blender, lazily)\n"
        "new = {n.split('.')[0] for n in set(sys.modules) - before}\n"
        "other = sorted(n for n in new - set(sys.stdlib_module_names) - {'numpy', 'gen'} if not n.startswith('_'))\n"
        "assert not other, f'the Blender-safe modules imported {other}, which is neither numpy nor the standard library'\n"
        "print('ok')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


# the __init__.py files Blender's Python imports (the bpy scripts and the template builder): no import
# at module level, so that importing the safe modules imports nothing else
IMPORT_FREE_INITS = ("gen", "gen/formats", "gen/blender", "blend_templates")


def test_only_gen_blender_imports_bpy_and_blender_side_init_files_are_import_free():
    pat = re.compile(r"^\s*(import bpy|from bpy|import mathutils|from mathutils)", re.M)
    for f in ROOT.parent.glob("*/**/*.py"):
        rel = f.relative_to(ROOT.parent).as_posix()
        if rel.startswith((".venv", "gen/blender/", "blend_templates/")):
            continue
        assert not pat.search(f.read_text()), f"{rel} imports bpy; only gen/blender/ may"
    for pkg in IMPORT_FREE_INITS:
        text = (ROOT.parent / pkg / "__init__.py").read_text()
        assert not re.search(r"^\s*(import|from) ", text, re.M), f"{pkg}/__init__.py imports something"


def test_public_names_import_and_the_packages_alone_import_nothing_heavy():
    """``from detect import Detector, Detection, detect`` and ``from codebook import Codebook, build``
    work; ``import detect`` and ``import codebook`` alone import neither torch nor faiss (the names
    are imported on first use)."""
    code = ("import sys\n"
            "import codebook, detect as package\n"
            "heavy = sorted(m for m in ('torch', 'faiss', 'detect.pipeline', 'codebook.search') if m in sys.modules)\n"
            "assert not heavy, f'import detect, codebook imported {heavy}'\n"
            "from detect import Detector, Detection, detect\n"
            "from codebook import Codebook, build\n"
            "from detect import pipeline\n"
            "from codebook import search\n"
            "assert (Detector, Detection, detect) == (pipeline.Detector, pipeline.Detection, pipeline.detect)\n"
            "assert Codebook is search.Codebook and build is sys.modules['codebook.build'] and callable(build.main)\n"
            "assert package.detect is detect and 'Detector' in dir(package)\n"
            "print('ok')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT.parent)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
    r = subprocess.run([sys.executable, "-c", "from detect import Detecter"], capture_output=True, text=True,
                       cwd=ROOT.parent)
    assert r.returncode != 0 and "cannot import name 'Detecter' from 'detect'" in r.stderr, r.stderr


PACKAGES = ("gen", "codebook", "detect", "blend_templates", "benchmarks", "scripts")


def _import_graph() -> dict:
    """{module: {modules of the project it imports, at module level or inside a function}}."""
    import ast
    repo = ROOT.parent
    mods = {}
    for pkg in PACKAGES:
        for f in (repo / pkg).rglob("*.py"):
            parts = list(f.relative_to(repo).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    graph = {}
    for name, f in mods.items():
        is_pkg = f.name == "__init__.py"
        pkg = name if is_pkg else name.rpartition(".")[0]
        deps = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([base] if base else []))
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            deps |= {t for t in targets if t in mods and t != name}
        graph[name] = deps
    return graph


def test_no_import_cycles():
    """No module imports itself back through others, not even through an import inside a function
    (a lazy import hides a cycle; it does not remove it)."""
    graph = _import_graph()
    assert "codebook.descriptors" in graph and "gen.formats.exr" in graph
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


# which other packages each package may import: the floors point one way (gen <- codebook <- detect),
# and no library package imports benchmarks or scripts, which may import anything
ALLOWED = {"gen": set(), "codebook": {"gen"}, "detect": {"codebook", "gen"}, "blend_templates": {"gen"},
           "benchmarks": set(PACKAGES), "scripts": set(PACKAGES)}


def wrong_arrows(graph: dict) -> list[str]:
    """Every import from one package to another that :data:`ALLOWED` does not allow."""
    return sorted(f"{m} imports {d}" for m, deps in graph.items() for d in deps
                  if d.split(".")[0] != m.split(".")[0] and d.split(".")[0] not in ALLOWED[m.split(".")[0]])


def cli_imports(graph: dict) -> list[str]:
    """Every import of a command-line module (named ``cli``) by a module that is not one."""
    def is_cli(m):
        return m.rpartition(".")[2] == "cli"
    return sorted(f"{m} imports {d}" for m, deps in graph.items() if not is_cli(m) for d in deps if is_cli(d))


def test_imports_point_one_way_between_packages():
    graph = _import_graph()
    assert set(ALLOWED) == set(PACKAGES) and "benchmarks.runtime" in graph and "scripts.fuzz" in graph
    assert "gen.semireal" in graph and "gen.raster" in graph["gen.semireal"]
    assert not wrong_arrows(graph), "imports against the layout (gen <- codebook <- detect; no library " \
                                    f"package imports benchmarks or scripts): {wrong_arrows(graph)}"
    # a wrong arrow is caught, whichever package it leaves from
    for bad in ({"gen.semireal": {"detect.pipeline"}}, {"codebook.build": {"detect.run"}},
                {"detect.run": {"benchmarks._machine"}}, {"gen.views": {"codebook.patches"}}):
        assert wrong_arrows(bad) == [f"{m} imports {d}" for m, ds in bad.items() for d in ds]
    assert not wrong_arrows({"detect.run": {"codebook.search", "gen.conf"}, "benchmarks.runtime": {"detect.run"}})


def test_no_library_module_imports_a_command_line_module():
    graph = _import_graph()
    assert "detect.cli" in graph and "codebook.cli" in graph
    assert not cli_imports(graph), f"command-line modules imported by library modules: {cli_imports(graph)}"
    assert cli_imports({"detect.pipeline": {"codebook.cli"}, "detect.cli": {"codebook.cli", "gen.cli"}}) == [
        "detect.pipeline imports codebook.cli"]
