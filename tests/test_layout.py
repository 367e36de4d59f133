"""The modules the bpy scripts import must not need anything Blender's Python lacks, and only
``gen.blender`` may import bpy."""
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import gen
from gen import BLENDER_SAFE

BLOCK = ("scipy", "PIL", "OpenEXR", "torch", "trimesh", "pymeshlab", "faiss", "safetensors", "cv2", "bpy", "mathutils")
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
        f"for m in {mods!r}:\n"
        "    importlib.import_module(m)\n"
        "import gen.render_views, gen.render_scenes  # the bpy scripts (bpy comes in through gen.blender, lazily)\n"
        "print('ok')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_only_gen_blender_imports_bpy_and_init_files_are_import_free():
    pat = re.compile(r"^\s*(import bpy|from bpy|import mathutils|from mathutils)", re.M)
    for f in ROOT.parent.glob("*/**/*.py"):
        rel = f.relative_to(ROOT.parent).as_posix()
        if rel.startswith((".venv", "gen/blender/", "blend_templates/")):
            continue
        assert not pat.search(f.read_text()), f"{rel} imports bpy; only gen/blender/ may"
    for pkg in ("gen", "gen/formats", "gen/blender", "codebook", "detect", "blend_templates"):
        text = (ROOT.parent / pkg / "__init__.py").read_text()
        assert not re.search(r"^\s*(import|from) ", text, re.M), f"{pkg}/__init__.py imports something"



def _import_graph() -> dict:
    """{module: {modules of the project it imports, at module level or inside a function}}."""
    import ast
    repo = ROOT.parent
    mods = {}
    for pkg in ("gen", "codebook", "detect", "blend_templates"):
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
