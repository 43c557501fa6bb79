"""make.py under a Python that holds only bpy and numpy, as Blender's own bundled Python does.

``blender -b -P blender_gen/make.py`` runs in Blender's Python: numpy, but no OpenEXR, jplephem,
numba or scipy.  The tests build that environment from pip's ``bpy``: a plain venv (no system
site packages, no pip) whose only additions are links to the installed ``bpy`` and ``numpy``
packages; nothing is downloaded.  make.py then runs in it with the options the Blender engines
accept: both engines, the presets and rigs, the sensors with --randomize, --raw, --png16 and --exr.
``--bodies`` (and the solar preset) need jplephem: one line naming it, exit 2.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from starnav.config import PRESET_VALUES
from starnav.geometry.rigs import load_rig
from starnav.io.imaging import read_exr
from starnav.io.png import read_png

REPO = Path(__file__).resolve().parents[1]
MAKE = REPO / "blender_gen" / "make.py"
ABSENT = ("OpenEXR", "jplephem", "numba", "scipy", "click", "PIL", "isal", "torch")
"""Modules Blender's Python lacks (and the bare venv must lack, or the test proves nothing)."""

RIG = """
name = "duo"
[[camera]]
name = "wide"
forward = [0, 0, 1]
up = [1, 0, 0]
width = 48
height = 32
hfov_deg = 40.0
k1 = 0.04
k2 = -0.01
p1 = 0.001
[[camera]]
name = "tall"
forward = [0, 1, 0]
up = [0, 0, 1]
width = 32
height = 40
hfov_deg = 30.0
vfov_deg = 36.0
psf_sigma = 1.2
"""

RANDOMIZE = """
exposure_s = {uniform = [0.05, 0.2]}
read_noise_e = {loguniform = [5.0, 40.0]}
"""


def _venv_with(root: Path, packages: tuple[str, ...]) -> Path:
    """The python of a new venv that sees the standard library and links to these installed packages only."""
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    only = root / "only"
    only.mkdir()
    for name in packages:
        package = Path(importlib.util.find_spec(name).origin).parent  # found, not imported
        (only / name).symlink_to(package, target_is_directory=True)
        libs = package.parent / f"{name}.libs"  # the wheel's bundled shared libraries (numpy's OpenBLAS)
        if libs.is_dir():
            (only / libs.name).symlink_to(libs, target_is_directory=True)
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    Path(purelib, "only_these.pth").write_text(f"{only}\n")
    return python


@pytest.fixture(scope="module")
def bare(tmp_path_factory) -> Path:
    """The python of a venv that sees only the standard library, bpy and numpy."""
    return _venv_with(tmp_path_factory.mktemp("bare"), ("bpy", "numpy"))


def _env(home: Path, **extra: str) -> dict[str, str]:
    return {"PATH": "/usr/bin:/bin", "HOME": str(home), **extra}


def _make(python: Path, out: Path, *args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """make.py as a script (the repository root is not on the path: make.py puts it there itself)."""
    return subprocess.run([str(python), str(MAKE), "--", "--out", str(out), "--quiet", *args], capture_output=True, text=True,
                          cwd=out.parent, env=env or _env(out.parent), timeout=600)


def test_the_bare_python_has_bpy_and_numpy_and_nothing_else(bare, tmp_path):
    code = ("import importlib, sys\n"
            "import bpy, numpy\n"
            "assert numpy.__version__ < '2'\n"
            "def missing(name):\n"
            "    try:\n"
            "        importlib.import_module(name)\n"
            "    except ImportError:\n"
            "        return True\n"
            "    return False\n"
            f"missing = [m for m in {ABSENT!r} if missing(m)]\n"
            "sys.path.insert(0, sys.argv[1])\n"
            "from starnav import jit\n"
            "print(bpy.app.version_string, ','.join(missing), jit.enabled())\n")
    proc = subprocess.run([str(bare), "-c", code, str(REPO)], capture_output=True, text=True, cwd=tmp_path, env=_env(tmp_path),
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    version, missing, jit = proc.stdout.split()[-3:]
    assert version.startswith("5.0") and missing.split(",") == list(ABSENT)
    assert jit == "False"  # the sensor model's numpy kernels run where numba is missing


def _check_shard(out: Path, rig: str, resolution: int, indices: range, exts: tuple[str, ...], *, dtype=np.uint8, grey=False) -> None:
    """Every camera's image of every index, in its own size; the label rows."""
    model = load_rig(rig, resolution, 60.0)
    for index in indices:
        for cam in model.cameras:
            for ext in exts:
                path = out / "images" / f"{index:07d}_{cam.name}.{ext}"
                pixels = read_png(path) if ext == "png" else read_exr(path)
                assert pixels.shape[:2] == (cam.height, cam.width), path
                if ext == "png":
                    assert pixels.dtype == dtype and (pixels.shape[2] == 1) == grey, path
                    assert pixels.max() > 0, f"{path}: no star"
                else:
                    assert pixels.dtype == np.float32 and np.isfinite(pixels).all() and pixels.max() > 0, path
    rows = sum(len(p.read_text().splitlines()) - 1 for p in (out / "labels").glob("[0-9]*.csv"))
    assert rows == len(indices)


RUNS = {
    # name: (make.py arguments, rig, resolution, indices written, extensions, PNG dtype, grey PNG)
    "cycles-shard-from-env-png16-exr": (
        ["--shard-index-from-env", "JOB_COMPLETION_INDEX", "--shard-size", "2", "--resolution", "32", "--samples", "1", "--png16", "--exr"],
        "seed", 32, range(6, 8), ("png", "exr"), np.uint16, False),
    "cycles-physical-rig-file-uniform-attitude": (
        ["--preset", "physical", "--rig", "RIG", "--attitude", "uniform", "--velocity", "uniform:30", "--n", "1", "--samples", "2"],
        "RIG", 32, range(1), ("png",), np.uint8, False),
    "eevee-ecliptic6-orbital-exr": (
        ["--engine", "eevee", "--rig", "ecliptic6", "--velocity", "orbital", "--aberration", "--n", "1", "--resolution", "32",
         "--samples", "1", "--exr"],
        "ecliptic6", 32, range(1), ("png", "exr"), np.uint8, False),
    "eevee-seed-preset-cheap-randomize-raw": (
        ["--engine", "eevee", "--preset", "seed", "--sensor", "cheap", "--randomize", "RANDOMIZE", "--raw", "--n", "2",
         "--resolution", "32", "--samples", "1"],
        "seed", 32, range(2), ("png",), np.uint16, True),
}


@pytest.mark.parametrize("name", list(RUNS))
def test_make_py_runs_every_engine_option_in_the_bare_python(bare, tmp_path, name):
    args, rig, resolution, indices, exts, dtype, grey = RUNS[name]
    (tmp_path / "rig.toml").write_text(RIG)
    (tmp_path / "randomize.toml").write_text(RANDOMIZE)
    files = {"RIG": str(tmp_path / "rig.toml"), "RANDOMIZE": str(tmp_path / "randomize.toml")}
    args = [files.get(a, a) for a in args]
    rig = files.get(rig, rig)
    out = tmp_path / "d"
    proc = _make(bare, out, *args, env=_env(tmp_path, JOB_COMPLETION_INDEX="3"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    _check_shard(out, rig, resolution, indices, exts, dtype=dtype, grey=grey)


def test_startracker_frames_in_the_bare_python_equal_the_full_environments(bare, tmp_path):
    """--sensor startracker reads Blender's linear render back through bpy (no OpenEXR); numpy kernels without numba.

    The frames (PNG pixels, EXR values) equal those made in this test's own environment, which has
    OpenEXR and numba.
    """
    args = ["--sensor", "startracker", "--exr", "--n", "1", "--resolution", "32", "--samples", "2", "--seed", "3"]
    runs = {}
    for label, python in (("bare", bare), ("full", Path(sys.executable))):
        home = tmp_path / label
        home.mkdir()
        env = _env(home) if label == "bare" else {**os.environ, "HOME": str(home)}
        proc = _make(python, home / "d", *args, env=env)
        assert proc.returncode == 0, f"{label}: {proc.stderr[-3000:]}"
        _check_shard(home / "d", "seed", 32, range(1), ("png", "exr"), grey=True)
        runs[label] = home / "d" / "images"
    for camera in ("top", "bottom"):
        png = [read_png(runs[k] / f"0000000_{camera}.png") for k in ("bare", "full")]
        exr = [read_exr(runs[k] / f"0000000_{camera}.exr") for k in ("bare", "full")]
        assert np.array_equal(*png) and np.array_equal(*exr), camera
        assert len(np.unique(png[0])) > 10  # a sensor frame: noise in every pixel, not a black image


@pytest.mark.parametrize("args", [["--bodies", "planets", "--epoch", "2030-01-01"], ["--preset", "solar"]])
def test_bodies_without_jplephem_are_one_line(bare, tmp_path, args):
    proc = _make(bare, tmp_path / "d", "--n", "1", "--resolution", "32", "--samples", "1", *args)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "jplephem" in lines[0], proc.stderr[-2000:]
    assert f"{bare} -m pip install jplephem skyfield-data" in lines[0]  # how to add it to the Python that ran make.py
    assert not (tmp_path / "d" / "images").exists() or not any((tmp_path / "d" / "images").iterdir())


def test_bodies_render_once_jplephem_and_skyfield_data_are_added(tmp_path):
    """What docs/guides/blender.md tells a Blender user to pip install into its Python is all --bodies needs."""
    python = _venv_with(tmp_path, ("bpy", "numpy", "jplephem", "skyfield_data"))
    proc = _make(python, tmp_path / "d", "--preset", "solar", "--n", "1", "--resolution", "32", "--samples", "1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    _check_shard(tmp_path / "d", PRESET_VALUES["solar"].rig, 32, range(1), ("png",))


def test_blender_reads_and_writes_the_values_openexr_does(tmp_path):
    """blender_gen.exr against OpenEXR, both ways: a Blender render's EXR, and values beyond [0, 1] in a non-square image."""
    import bpy

    from blender_gen import exr
    from starnav.io.imaging import write_exr

    proc = _make(Path(sys.executable), tmp_path / "d", "--n", "1", "--resolution", "32", "--samples", "2", "--exr",
                 env={**os.environ, "HOME": str(tmp_path)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    for camera in ("top", "bottom"):
        path = tmp_path / "d" / "images" / f"0000000_{camera}.exr"
        by_blender, by_openexr = exr.read_exr(bpy, path), read_exr(path)
        assert by_blender.dtype == np.float32 and np.array_equal(by_blender, by_openexr), camera
        assert by_openexr.max() > 1.0  # linear: the brightest star is beyond the PNG's saturation
    values = np.random.default_rng(7).normal(0.0, 3.0, size=(20, 30, 3)).astype(np.float32)
    values[0, 0] = (1e-30, 65504.0, 1e6)
    exr.write_exr(bpy, tmp_path / "blender.exr", values)
    write_exr(tmp_path / "openexr.exr", values)
    assert np.array_equal(read_exr(tmp_path / "blender.exr"), values)
    assert np.array_equal(exr.read_exr(bpy, tmp_path / "openexr.exr"), values)
