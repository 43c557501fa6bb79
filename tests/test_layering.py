"""The layering rule: every module knows its floor, and imports only from its own floor or below.

Top-level packages, bottom to top: ``catalogs`` <- ``starnav`` (the core) <- ``trainer``,
``blender_gen``.  Inside ``starnav`` each subpackage (or top module) is one stage of the
data's way, in the order of :data:`STARNAV_LAYERS`; a module may import a module of a lower
layer or of its own, never one above, and no set of modules imports itself round a circle.
Only the command-line edge (``starnav/cli/``) may attach the trainer's commands; the core
never imports Blender or torch.  Imports inside functions count as much as those at the top.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

STARNAV_LAYERS: tuple[tuple[str, ...], ...] = (
    # settings as data, errors, the numba switch, the fork pool, one-line click errors, the label column names
    ("version", "errors", "config", "machine", "jit", "parallel", "oneline", "columns", "tomlfile"),
    ("geometry",),  # frames, camera models, rigs
    ("io",),  # PNG, deflate, EXR, atomic writes
    ("sky",),  # stars, ephemeris, solar-system body physics
    ("probe",),  # poses
    ("data",),  # dataset layout, the check, the split, the summary
    ("render",),  # PSF primitives, the reference renderer, drawing bodies, engines, synthetic photographs
    ("sensor",),  # the sensor model and its glue to the generator
    ("options", "plan"),  # argv to a validated config; the config resolved into a run plan
    ("observe", "observe_arc"),  # pixel motion and the Cramer-Rao bound; the bound along a trajectory
    ("solve",),  # detection, identification, the fit, the star tracker, the dataset solver
    ("generate",),  # the generator's run
    ("cli", "__main__", "__init__"),  # the command line and the package's face
)
"""The floors of ``starnav``, bottom first: the names of its subpackages and top-level modules."""

PACKAGE_LAYERS: dict[str, int] = {"catalogs": 0, "starnav": 1, "trainer": 2, "blender_gen": 2}
"""The top-level packages' floors; ``trainer`` and ``blender_gen`` share one and must not import each other."""

CORE_FORBIDDEN = ("trainer", "blender_gen", "bpy", "torch", "torchvision")
CORE_EDGE = "cli"
"""The one stage of ``starnav`` that may import the trainer (to attach its commands)."""


def module_name(root: Path, path: Path) -> str:
    """``starnav/solve/detect.py`` -> ``starnav.solve.detect``; a package's ``__init__`` is the package."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_module(root: Path, dotted: str) -> bool:
    base = root.joinpath(*dotted.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def imports_of(root: Path, path: Path) -> set[str]:
    """Every module name a file imports, anywhere in it (relative imports resolved).

    ``from a import b`` is an import of ``a.b`` where that is a module, else of ``a``.
    """
    name = module_name(root, path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            submodules = {f"{module}.{alias.name}" for alias in node.names if _is_module(root, f"{module}.{alias.name}")}
            found.update(submodules)
            if len(submodules) < len(node.names):
                found.add(module)
    return found


def module_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """Module -> the project's modules it imports, over every ``.py`` file of ``packages`` under ``root``."""
    files = {module_name(root, p): p for pkg in packages for p in sorted((root / pkg).rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        graph[name] = {m for m in imports_of(root, path) if m in files and m != name}
    return graph


def starnav_floor(module: str) -> int:
    """The floor of a ``starnav`` module by its first name below ``starnav``."""
    parts = module.split(".")
    stage = parts[1] if len(parts) > 1 else "__init__"
    for floor, names in enumerate(STARNAV_LAYERS):
        if stage in names:
            return floor
    raise KeyError(f"{module}: stage {stage!r} is in no layer of STARNAV_LAYERS")


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def layering_problems(root: Path) -> list[str]:
    """Every import that runs up a floor or crosses to a forbidden package, and every circle; [] when the house is in order."""
    packages = tuple(p for p in PACKAGE_LAYERS if (root / p).is_dir())
    graph = module_graph(root, packages)
    problems = []
    for module, targets in sorted(graph.items()):
        top = module.split(".")[0]
        for target in sorted(targets):
            other = target.split(".")[0]
            if PACKAGE_LAYERS[other] > PACKAGE_LAYERS[top] or (other != top and PACKAGE_LAYERS[other] == PACKAGE_LAYERS[top]):
                edge_ok = top == "starnav" and other == "trainer" and module.split(".")[1:2] == [CORE_EDGE]
                if not edge_ok:
                    problems.append(f"{module} imports {target}: package {other} is not below {top}")
            elif top == other == "starnav" and starnav_floor(target) > starnav_floor(module):
                problems.append(f"{module} imports {target}: floor {starnav_floor(target)} is above floor {starnav_floor(module)}")
    for module, path in ((module_name(root, p), p) for p in sorted((root / "starnav").rglob("*.py"))):
        if module.split(".")[1:2] == [CORE_EDGE]:
            continue
        bad = {m.split(".")[0] for m in imports_of(root, path)} & set(CORE_FORBIDDEN)
        problems.extend(f"{module} imports {b}: the core imports no edge package" for b in sorted(bad))
    problems.extend(f"circle of imports: {' -> '.join(c)}" for c in circles(graph))
    return problems


def test_every_import_runs_down_and_none_goes_round():
    assert layering_problems(REPO) == []


def test_every_starnav_module_has_a_floor():
    for path in sorted((REPO / "starnav").rglob("*.py")):
        starnav_floor(module_name(REPO, path))  # KeyError names a stage missing from STARNAV_LAYERS


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text))
    return tmp_path


def test_the_rule_fails_on_an_upward_import_a_circle_and_an_edge(tmp_path):
    """The checker itself: each kind of breach in a small tree is reported, naming the modules."""
    root = _tree(tmp_path, {
        "catalogs/__init__.py": "",
        "starnav/__init__.py": "",
        "starnav/geometry/__init__.py": "",
        "starnav/geometry/frames.py": "def f():\n    from starnav.solve.fit import g  # up: geometry is below solve\n",
        "starnav/solve/__init__.py": "",
        "starnav/solve/fit.py": "from starnav.solve import detect\n",
        "starnav/solve/detect.py": "from . import fit\nimport torch\n",
        "catalogs/table.py": "import starnav.geometry.frames\n",
        "trainer/__init__.py": "",
        "trainer/x.py": "import blender_gen.scene\n",
        "blender_gen/__init__.py": "",
        "blender_gen/scene.py": "",
    })
    problems = layering_problems(root)
    assert any("starnav.geometry.frames imports starnav.solve.fit" in p for p in problems), problems
    assert any(p.startswith("circle of imports: starnav.solve.detect -> starnav.solve.fit") for p in problems), problems
    assert any("starnav.solve.detect imports torch" in p for p in problems), problems
    assert any("catalogs.table imports starnav.geometry.frames" in p for p in problems), problems
    assert any("trainer.x imports blender_gen.scene" in p for p in problems), problems
    assert len(problems) == 5, problems


def test_the_repository_breaks_the_rule_when_an_upward_import_is_added(tmp_path):
    """Copy starnav, add one import from geometry up to solve: the check names it."""
    import shutil

    for pkg in ("catalogs", "starnav"):
        shutil.copytree(REPO / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__", "data"))
    frames = tmp_path / "starnav" / "geometry" / "frames.py"
    frames.write_text(frames.read_text() + "\n\ndef _up():\n    from starnav.solve.solver import PoseSolver\n")
    problems = layering_problems(tmp_path)
    assert problems[0] == "starnav.geometry.frames imports starnav.solve.solver: floor 10 is above floor 1", problems
    # solve imports geometry, so the same line closes a circle through both
    assert len(problems) == 2 and problems[1].startswith("circle of imports: ") and "starnav.geometry.frames" in problems[1]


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
    core = sorted(module_name(REPO, p) for p in (REPO / "starnav").rglob("*.py")
                  if module_name(REPO, p).split(".")[1:2] not in ([CORE_EDGE], ["__main__"]))
    script = BLOCKER.format(blocked=set(CORE_FORBIDDEN)) + textwrap.dedent(
        f"""
        import importlib
        for name in {core!r}:
            importlib.import_module(name)
        from starnav.generate import main
        assert main(["--n", "3", "--resolution", "32", "--out", {str(tmp_path / "d")!r}, "--quiet"]) == 0
        from starnav.data.summary import summarise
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
    import blender_gen
    from starnav.render.engines import registered_engines, renderer_class

    engines = registered_engines()
    assert {"reference", *blender_gen.BLENDER_ENGINES} <= set(engines)
    assert engines["cycles"].startswith("blender_gen.")
    assert renderer_class("reference").__module__ == "starnav.render.reference"


@pytest.mark.parametrize("package", ["starnav", "catalogs", "trainer", "blender_gen"])
def test_no_module_is_over_the_size_limit(package):
    """No file over 800 lines; the architecture page names the reasoned exceptions (docs/concepts/architecture.md)."""
    exceptions: set[str] = set()
    long = {str(p.relative_to(REPO)): n for p in sorted((REPO / package).rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > 800 and str(p.relative_to(REPO)) not in exceptions}
    assert not long, long
