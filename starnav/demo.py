"""`starnav demo`: the main job end to end on a small default, as a user would run it.

It runs the real commands one after the other, printing each before it runs:
generate a small dataset with Blender (``python blender_gen/make.py``), train
briefly (``starnav-train``), evaluate (``starnav eval``) and print the report.
Rerunning continues where it stopped: the generator resumes its shard and the
trainer resumes its run folder.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

import click

REPO = Path(__file__).resolve().parents[1]
MAKE = REPO / "blender_gen" / "make.py"


def _run(argv: list[str]) -> None:
    """Print and run one command; stop the demo with its exit code if it fails."""
    shown = " ".join(shlex.quote(a) for a in argv).replace(shlex.quote(sys.executable), "python")
    click.echo(f"\n$ {shown}", err=False)
    code = subprocess.call(argv)
    if code != 0:
        raise SystemExit(code)


def demo_commands(out: Path, n: int, engine: str, resolution: int, samples: int, epochs: int, arch: str, image_size: int) -> list[list[str]]:
    """The three commands of the demo (generate, train, evaluate)."""
    data, run = out / "data", out / "run"
    if engine == "reference":
        gen = [sys.executable, "-m", "starnav", "gen", "--engine", "reference"]
    else:
        gen = [sys.executable, str(MAKE), "--", "--engine", engine, "--samples", str(samples)]
    gen += ["--n", str(n), "--offset", "0", "--out", str(data), "--resolution", str(resolution)]
    train = [sys.executable, "-m", "trainer", str(data), "--out", str(run), "--arch", arch, "--epochs", str(epochs),
             "--image-size", str(image_size), "--workers", "0"]
    if (run / "last.pt").exists():
        train = [sys.executable, "-m", "trainer", str(data), "--resume", str(run), "--epochs", str(epochs)]
    evaluate = [sys.executable, "-m", "starnav", "eval", str(run), str(data), "--split", "test"]
    return [gen, train, evaluate]


@click.command("demo", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--out", type=click.Path(path_type=Path), default=Path("demo"), show_default=True, help="folder for data/ and run/")
@click.option("--n", type=click.IntRange(min=10), default=120, show_default=True, help="image pairs to render")
@click.option("--engine", type=click.Choice(["cycles", "eevee", "reference"]), default="cycles", show_default=True)
@click.option("--resolution", type=click.IntRange(min=16), default=128, show_default=True, help="px per camera")
@click.option("--samples", type=click.IntRange(min=1), default=16, show_default=True, help="Blender samples per pixel")
@click.option("--epochs", type=click.IntRange(min=1), default=4, show_default=True)
@click.option("--arch", default="resnet18", show_default=True)
@click.option("--image-size", type=click.IntRange(min=8), default=64, show_default=True, help="px per camera fed to the network")
def demo(out: Path, n: int, engine: str, resolution: int, samples: int, epochs: int, arch: str, image_size: int) -> None:
    """Generate a small Blender dataset, train briefly, evaluate, and print the report."""
    if resolution % image_size:
        raise click.BadParameter(f"{image_size} must divide --resolution {resolution}", param_hint="--image-size")
    out = out.resolve()
    for argv in demo_commands(out, n, engine, resolution, samples, epochs, arch, image_size):
        _run(argv)
    report = json.loads((out / "run" / "report.json").read_text())
    click.echo(f"\nreport ({out / 'run' / 'report.json'}):")
    click.echo(json.dumps(report, indent=2))
