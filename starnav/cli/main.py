"""The `starnav` command: a Click group whose subcommands live in their own modules."""

from __future__ import annotations

import sys

import click

from starnav.version import __version__

_PASS_THROUGH = {"ignore_unknown_options": True, "allow_extra_args": True, "help_option_names": []}


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="starnav")
def cli() -> None:
    """Render the star sky seen by a two-camera probe and learn the probe's pose from it."""


@cli.command("gen", context_settings=_PASS_THROUGH, add_help_option=False)
@click.pass_context
def gen(ctx: click.Context) -> None:
    """Generate a dataset shard (all options: starnav gen --help)."""
    from starnav.generate import main as generate_main

    sys.exit(generate_main(ctx.args, prog="starnav gen"))


@cli.command("observe", context_settings=_PASS_THROUGH, add_help_option=False)
@click.pass_context
def observe(ctx: click.Context) -> None:
    """Pixel motion and Cramer-Rao bounds of the pose for a configuration (starnav observe --help)."""
    from starnav.observe import main as observe_main

    sys.exit(observe_main(ctx.args, prog="starnav observe"))


@cli.command("solve", context_settings=_PASS_THROUGH, add_help_option=False)
@click.pass_context
def solve(ctx: click.Context) -> None:
    """Solve every sample's pose from its star images, against labels and the bound (starnav solve --help)."""
    from starnav.solve.dataset import main as solve_main

    sys.exit(solve_main(_prior_from_run(list(ctx.args), "starnav solve"), prog="starnav solve"))


def _prior_from_run(argv: list[str], prog: str) -> list[str]:
    """Replace ``--prior RUN`` (a trained run folder) by a CSV of the run's predictions (the trainer predicts)."""
    import tempfile
    from pathlib import Path

    from starnav.errors import ConfigError
    from starnav.solve.dataset import build_parser

    try:
        args = build_parser(prog).parse_args(argv)
    except ConfigError:
        return argv  # the solver reports the usage error itself
    run = Path(args.prior)
    if not run.is_dir():
        return argv
    try:
        from trainer.cli import predictions_csv

        csv_path = Path(tempfile.mkdtemp(prefix="starnav-prior-")) / "prior.csv"
        predictions_csv(run, args.data_dir, args.split, csv_path)
    except Exception as exc:  # TrainerError, DatasetError, missing torch: one line
        click.echo(f"{prog}: error: --prior {run}: {' '.join(str(exc).split())}", err=True)
        sys.exit(2)
    out = []
    skip = False
    for k, a in enumerate(argv):
        if skip:
            skip = False
            continue
        if a == "--prior":
            out += ["--prior", str(csv_path)]
            skip = True
        elif a.startswith("--prior="):
            out.append(f"--prior={csv_path}")
        else:
            out.append(a)
    if args.prior_sigma == "none" and not any(a == "--prior-sigma" or a.startswith("--prior-sigma=") for a in argv):
        from trainer.refine import run_prior_sigma

        sigma = run_prior_sigma(run)  # the network's poses are uncertain: its validation errors set the search window
        if sigma is not None:
            out += ["--prior-sigma", f"{sigma[0] * 1e6:.6g},{sigma[1]:.6g}"]
    return out


@cli.command("solve-image", context_settings=_PASS_THROUGH, add_help_option=False)
@click.pass_context
def solve_image(ctx: click.Context) -> None:
    """Lost-in-space attitude of one photograph of the sky (starnav solve-image --help)."""
    from starnav.solve.image import main as solve_image_main

    sys.exit(solve_image_main(ctx.args, prog="starnav solve-image"))


def _attach_demo_command() -> None:
    from starnav.cli.data import data
    from starnav.cli.demo import demo

    cli.add_command(demo)
    cli.add_command(data)


_attach_demo_command()


def _attach_trainer_commands() -> None:
    """Add train/eval/predict; trainer.cli imports torch only when a command runs."""
    from trainer.cli import register

    register(cli)


_attach_trainer_commands()


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="starnav")
