"""`starnav solve DATA_DIR`: solve every sample's pose from its star images, scored against its labels and the bound.

The work is :func:`starnav.solve.dataset.run`; this module is its command line, plus one
thing only the command line does: ``--prior RUN`` (a trained run folder) has the trainer
predict the split first, and the run's validation errors become ``--prior-sigma`` unless that
is given.  Exit status 0 when the solve ran, 2 for a usage mistake or an unusable dataset
(one line on stderr), 130 when interrupted (nothing is written).  Nothing heavier than click
is imported until the command runs.
"""

from __future__ import annotations

import tempfile
from contextlib import ExitStack
from pathlib import Path

import click
from click.core import ParameterSource

from starnav.data.split import SPLITS
from starnav.oneline import OneLineCommand, OneLineError


@click.command("solve", cls=OneLineCommand, context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("data_dir", type=click.Path(path_type=Path))
@click.option("--split", type=click.Choice(("all", *SPLITS)), default="all", help="which samples (hash split, default all)")
@click.option("--fractions", default="0.7,0.15,0.15", help="train,val,test fractions of the hash split")
@click.option("--prior", default="none", help="none (lost in space), labels, or a CSV of index,x,z,yaw_deg")
@click.option("--prior-sigma", default="none",
              help="none (an exact prior, refined as it is) or KM,DEG: the prior's 1-sigma in position (km per axis) "
                   "and yaw; the solver then searches within 3 sigma of it (a run folder as --prior brings its own)")
@click.option("--out", type=click.Path(path_type=Path), default=None, help="poses CSV (default DATA_DIR/solve_<split>.csv)")
@click.option("--json", "json_path", type=click.Path(path_type=Path), default=None,
              help="summary JSON (default DATA_DIR/solve_<split>.json)")
@click.option("--workers", type=int, default=1, help="processes (default 1)")
@click.option("--limit", type=int, default=None, help="solve only the first N samples of the split")
@click.option("--bound-poses", type=int, default=100, help="samples the bound is averaged over (default 100)")
@click.option("--quiet", is_flag=True)
@click.pass_context
def solve(ctx: click.Context, data_dir: Path, split: str, fractions: str, prior: str, prior_sigma: str, out: Path | None,
          json_path: Path | None, workers: int, limit: int | None, bound_poses: int, quiet: bool) -> None:
    """Solve every sample's pose from its star images (detect, identify, fit)."""
    from catalogs import CatalogError
    from starnav.errors import ConfigError, DatasetError
    from starnav.solve.dataset import SolveOptions, run

    prog = ctx.command_path
    try:
        with ExitStack() as stack:
            if Path(prior).is_dir():
                scratch = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="starnav-prior-")))
                sigma_given = ctx.get_parameter_source("prior_sigma") != ParameterSource.DEFAULT
                prior, prior_sigma = _prior_from_run(Path(prior), data_dir, split, prior_sigma, sigma_given, prog, scratch)
            run(SolveOptions(data_dir=data_dir, split=split, fractions=fractions, prior=prior, prior_sigma=prior_sigma,
                             out=out, json_path=json_path, workers=workers, limit=limit, bound_poses=bound_poses,
                             quiet=quiet), log=click.echo)
    except (ConfigError, DatasetError, CatalogError) as exc:
        raise OneLineError(prog, str(exc)) from None
    except KeyboardInterrupt:
        click.echo(f"{prog}: interrupted; nothing was written", err=True)
        ctx.exit(130)


def _prior_from_run(run: Path, data_dir: Path, split: str, prior_sigma: str, sigma_given: bool, prog: str,
                    scratch: Path) -> tuple[str, str]:
    """``--prior RUN`` (a trained run folder): a CSV of the run's predictions in ``scratch`` and the ``--prior-sigma`` to use.

    Without ``--prior-sigma`` on the command line the run's validation errors set the search window
    (:func:`trainer.refine.run_prior_sigma`): a network's poses are uncertain.
    """
    try:
        from trainer.cli import predictions_csv

        csv_path = scratch / "prior.csv"
        predictions_csv(run, data_dir, split, csv_path)
    except Exception as exc:  # TrainerError, DatasetError, missing torch: one line
        raise OneLineError(prog, f"--prior {run}: {exc}") from None
    if not sigma_given:
        from trainer.refine import run_prior_sigma

        sigma = run_prior_sigma(run)
        if sigma is not None:
            prior_sigma = f"{sigma[0] * 1e6:.6g},{sigma[1]:.6g}"
    return str(csv_path), prior_sigma
