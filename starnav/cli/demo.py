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

REPO = Path(__file__).resolve().parents[2]  # starnav/cli/demo.py -> the repository
MAKE = REPO / "blender_gen" / "make.py"


def _run(argv: list[str]) -> None:
    """Print and run one command; stop the demo with its exit code if it fails."""
    shown = " ".join(shlex.quote(a) for a in argv).replace(shlex.quote(sys.executable), "python")
    click.echo(f"\n$ {shown}", err=False)
    code = subprocess.call(argv)
    if code != 0:
        raise SystemExit(code)


def demo_commands(out: Path, n: int, engine: str, resolution: int, samples: int, epochs: int, arch: str,
                  image_size: int) -> list[list[str]]:
    """The four commands of the demo (generate, train, solve lost in space, evaluate with the hybrid)."""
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
    solve = [sys.executable, "-m", "starnav", "solve", str(data), "--split", "test", "--quiet",
             "--out", str(run / "solve_test.csv"), "--json", str(run / "solve_test.json")]
    evaluate = [sys.executable, "-m", "starnav", "eval", str(run), str(data), "--split", "test", "--refine"]
    return [gen, train, solve, evaluate]


def side_by_side(report: dict, solve: dict) -> str:
    """The network, the solver (lost in space), the hybrid and the Cramer-Rao bound on one test split."""
    def km(v) -> str:
        return "-" if v is None else f"{v:,.0f}"

    def deg(v) -> str:
        return "-" if v is None else f"{v:.4g}"

    yaw_solver = None if solve.get("yaw_rmse_arcsec") is None else solve["yaw_rmse_arcsec"] / 3600.0
    bound_pos = None if report.get("crb_position_km") is None else report["crb_position_km"]
    bound_yaw = None if report.get("crb_yaw_arcsec") is None else report["crb_yaw_arcsec"] / 3600.0
    rows = [
        ("", "position RMSE km", "yaw deg", "solved"),
        ("network", km(report["position_rmse_km"]), deg(report["yaw_mae_deg"]) + " (MAE)", "-"),
        ("solver, lost in space", km(solve.get("position_rmse_km")), deg(yaw_solver) + " (RMSE)", f"{solve['solved']}/{solve['n']}"),
        ("hybrid (network + solver)", km(report.get("hybrid_position_rmse_km")), deg(report.get("hybrid_yaw_mae_deg")) + " (MAE)",
         deg(report.get("hybrid_success_rate"))),
        ("Cramer-Rao bound", km(bound_pos), deg(bound_yaw), "-"),
    ]
    w = [max(len(r[k]) for r in rows) for k in range(4)]
    head = (f"test split, star distance model: {report['distance_model']}"
            + (f", radius {report['radius']:g}e6 km" if report.get("radius") else ""))
    return "\n".join([head] + ["  " + "  ".join(c.ljust(w[k]) if k == 0 else c.rjust(w[k]) for k, c in enumerate(r)) for r in rows])


@click.command("demo", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--out", type=click.Path(path_type=Path), default=Path("demo"), show_default=True, help="folder for data/ and run/")
@click.option("--n", type=click.IntRange(min=10), default=120, show_default=True, help="image pairs to render")
@click.option("--engine", type=click.Choice(["cycles", "eevee", "reference"]), default="cycles", show_default=True)
@click.option("--resolution", type=click.IntRange(min=16), default=128, show_default=True, help="px per camera")
@click.option("--samples", type=click.IntRange(min=1), default=16, show_default=True, help="Blender samples per pixel")
@click.option("--epochs", type=click.IntRange(min=1), default=None,
              help="training epochs [default: 1 for stars_phase, fitted in closed form (every epoch of a folder gives "
                   "the same fit); 4 for a network trained by gradient steps]")
@click.option("--arch", default="stars_phase", show_default=True,
              help="the trainer's --arch: stars_phase (star lists), resnet18, ...")
@click.option("--image-size", type=click.IntRange(min=8), default=64, show_default=True, help="px per camera fed to the network")
def demo(out: Path, n: int, engine: str, resolution: int, samples: int, epochs: int | None, arch: str, image_size: int) -> None:
    """Generate a small Blender dataset, train briefly, evaluate, and print the report."""
    if epochs is None:
        epochs = 1 if arch == "stars_phase" else 4
    if resolution % image_size:
        raise click.BadParameter(f"{image_size} must divide --resolution {resolution}", param_hint="--image-size")
    out = out.resolve()
    for argv in demo_commands(out, n, engine, resolution, samples, epochs, arch, image_size):
        _run(argv)
    report = json.loads((out / "run" / "report.json").read_text())
    solve = json.loads((out / "run" / "solve_test.json").read_text())
    click.echo(f"\nreport ({out / 'run' / 'report.json'}):")
    click.echo(json.dumps(report, indent=2))
    click.echo("\n" + side_by_side(report, solve))
