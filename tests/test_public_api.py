"""The public Python API the docs show: importable from the package's top, typed, and working end to end."""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_import_starnav_loads_no_numpy_until_an_api_module_is_used():
    code = ("import sys, starnav; assert 'numpy' not in sys.modules, 'numpy at import'; "
            "starnav.observe; assert 'numpy' in sys.modules; print(starnav.__version__)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == __import__("starnav").__version__


def test_the_api_generates_solves_observes_and_loads_a_dataset(tmp_path):
    import starnav
    from starnav.options import resolve

    config = resolve({"n": 3, "resolution": 128, "preset": "physical", "out": str(tmp_path / "d"), "quiet": True})
    manifest = starnav.generate.run(config, log=lambda *_: None)
    assert manifest["status"] == "complete" and sorted(p.name for p in (tmp_path / "d" / "images").glob("*.png"))[:1] == [
        "0000000_bottom.png"]

    summary = starnav.solve.solve_dataset(starnav.solve.SolveOptions(data_dir=tmp_path / "d", quiet=True), log=lambda *_: None)
    assert summary["n"] == 3 and summary["solved"] >= 1, summary

    from starnav.sky.stars import load_sky

    figures = starnav.observe.observability(load_sky(config), config, poses=2)
    assert figures["stars_per_camera"] > 10, figures

    from trainer.data import StarnavDataset

    dataset = StarnavDataset(tmp_path / "d", split="all")
    assert len(dataset) == 3


def test_the_api_is_typed():
    import starnav
    from trainer.data import StarnavDataset

    for fn in (starnav.generate.run, starnav.solve.solve_dataset, starnav.solve.solve_file, starnav.observe.observability,
               starnav.solve.PoseSolver.__init__, StarnavDataset.__init__):
        sig = inspect.signature(fn)
        untyped = [n for n, p in sig.parameters.items() if n not in ("self", "log") and p.annotation is inspect.Parameter.empty]
        assert not untyped, (fn.__qualname__, untyped)
        assert fn.__name__ == "__init__" or sig.return_annotation is not inspect.Signature.empty, fn.__qualname__
    for package in ("starnav", "trainer", "catalogs", "blender_gen"):
        assert (REPO / package / "py.typed").is_file(), package
