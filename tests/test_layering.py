"""The layering rule: catalogs <- starnav (core) <- trainer, blender_gen; the core imports no edge.

Only the command-line edge of the core (``starnav/cli.py``, ``starnav/demo.py``) may
attach the trainer's commands or run Blender scripts.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EDGE_MODULES = {"cli.py", "demo.py"}
EDGES = ("trainer", "blender_gen", "bpy", "torch", "torchvision")


def _imported_roots(path: Path) -> set[str]:
    """Top-level package names a module imports anywhere (also inside functions)."""
    roots: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            roots.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("package, forbidden", [
    ("starnav", EDGES),
    ("catalogs", EDGES + ("starnav",)),
])
def test_lower_layers_import_nothing_above_them(package, forbidden):
    offenders = {}
    files = sorted((REPO / package).glob("*.py"))
    assert files
    for path in files:
        if package == "starnav" and path.name in EDGE_MODULES:
            continue
        bad = _imported_roots(path) & set(forbidden)
        if bad:
            offenders[path.name] = sorted(bad)
    assert not offenders, f"{package} modules import upper layers: {offenders}"


BLOCKER = textwrap.dedent(
    """
    import importlib.abc, sys
    BLOCKED = {blocked!r}
    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{{name}} is blocked in this test")
            return None
    sys.meta_path.insert(0, Block())
    """
)


def test_core_runs_with_trainer_and_blender_unavailable(tmp_path):
    """Import every core module, generate a reference shard and check it, with every edge package blocked."""
    core = sorted(p.stem for p in (REPO / "starnav").glob("*.py") if p.name not in EDGE_MODULES | {"__main__.py"})
    script = BLOCKER.format(blocked=set(EDGES)) + textwrap.dedent(
        f"""
        import importlib
        for name in {core!r}:
            importlib.import_module("starnav." + name if name != "__init__" else "starnav")
        from starnav.generate import main
        assert main(["--n", "3", "--resolution", "32", "--out", {str(tmp_path / "d")!r}, "--quiet"]) == 0
        from starnav.datacheck import summarise
        s = summarise(__import__("pathlib").Path({str(tmp_path / "d")!r}), expect=3)
        assert s.ok and s.pairs == 3, s
        code = main(["--engine", "cycles", "--n", "1", "--out", {str(tmp_path / "c")!r}])
        assert code == 2, code
        print("core ok")
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "core ok" in proc.stdout
    # The Blender engine's absence is one clear line naming the engine, not a traceback.
    err = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "--engine cycles" in err[0] and "Traceback" not in proc.stderr, proc.stderr


def test_blender_engines_register_through_blender_gen():
    from starnav.engines import registered_engines, renderer_class

    import blender_gen

    engines = registered_engines()
    assert {"reference", *blender_gen.BLENDER_ENGINES} <= set(engines)
    assert engines["cycles"].startswith("blender_gen.")
    assert renderer_class("reference").__module__ == "starnav.reference"
