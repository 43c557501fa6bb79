"""Click commands `train`, `eval`, `predict` for the `starnav` group, and the `starnav-train` script.

Only click, the standard library and the torch-free trainer.options (defaults) are imported
here; torch loads when a command runs,
so `starnav gen` works without it.  Every user mistake ends in one line per problem
on stderr, `PROG: error: ...`, and exit status 2; no traceback.
"""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path
from typing import Any, Callable

import click
from click.core import ParameterSource

from starnav.oneline import OneLineCommand, OneLineError
from trainer.options import AUGMENTS, DOWNSAMPLE, NORMS, SCHEDULES, TrainConfig
from trainer.targets import ALL_TARGETS

D = TrainConfig(data_dir="")
"""The training defaults (trainer.options is their one source)."""

_RUN_HINT: dict[str, str] = {}
"""The run folder of the training in progress, for the Ctrl-C message."""


def _guard(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn TrainerError, OSError and Ctrl-C into one-line errors; non-zero ranks stay quiet."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        prog = click.get_current_context().command_path
        quiet = os.environ.get("RANK", "0") != "0"
        try:
            from starnav.errors import ConfigError, DatasetError
            from trainer.errors import TrainerError
        except ImportError as exc:  # pragma: no cover - torch missing
            raise OneLineError(prog, f"needs the training extras ({exc}): pip install 'starnav[train]'") from None
        try:
            return fn(*args, **kwargs)
        except (TrainerError, DatasetError, ConfigError) as exc:
            raise OneLineError(prog, str(exc), quiet) from None
        except ImportError as exc:
            raise OneLineError(prog, f"needs the training extras ({exc}): pip install 'starnav[train]'", quiet) from None
        except OSError as exc:
            where = exc.filename or ""
            raise OneLineError(prog, f"{where}: {exc.strerror or exc}" if where else str(exc), quiet) from None
        except KeyboardInterrupt:
            run = _RUN_HINT.get("run")
            raise OneLineError(prog, "interrupted" + (f"; continue with --resume {run}" if run else ""), quiet) from None

    return wrapper


def _train_options(f: Callable[..., Any]) -> Callable[..., Any]:
    opts = [
        click.argument("data_dir", type=click.Path(path_type=str), required=False, default=""),
        click.option("--out", default=None, help="run folder (default runs/<timestamp>)"),
        click.option("--arch", default=D.arch, show_default=True,
                     help="torchvision classifier (resnet18/34/50/101, efficientnet_b0, ...), coord_resnet18/34/50 "
                          "(sub-pixel stem with coordinate channels), stars_fourier, stars_pointnet or stars_phase (detected star lists; "
                          "stars_phase is fitted in closed form, the seed rig only)"),
        click.option("--online", default=None, metavar="CONFIG",
                     help="render fresh training samples: a generator command line ('--preset seed --resolution 256') "
                          "or a shard JSON; without DATA_DIR a held-out folder RUN/heldout gives val and test"),
        click.option("--online-samples", type=int, default=D.online_samples, show_default=True,
                     help="online samples per epoch"),
        click.option("--heldout", type=int, default=D.heldout, show_default=True,
                     help="pairs of the held-out folder rendered once when --online has no DATA_DIR"),
        click.option("--norm", type=click.Choice(list(NORMS)), default=D.norm, show_default=True,
                     help="normalisation of ResNets and coord_ stems (group: GroupNorm(32))"),
        click.option("--augment", type=click.Choice(list(AUGMENTS)), default=D.augment, show_default=True,
                     help="yaw90: turn the probe by random multiples of 90 deg yaw (exact: images and label together)"),
        click.option("--time-limit", type=float, default=None, metavar="MIN",
                     help="stop after the epoch that passes MIN minutes of training"),
        click.option("--cache/--no-cache", default=D.cache, show_default=True,
                     help="decode and pool every image once before the first epoch and keep the inputs in memory "
                          "(N x input size; for runs bound by PNG decoding, small --image-size)"),
        click.option("--time-input/--no-time-input", default=D.time_input, show_default=True,
                     help="feed each sample's epoch (epoch_tdb) to the model beside the image features: for datasets "
                          "made with --epoch-range (e.g. --preset solar)"),
        click.option("--stars", type=int, default=D.stars, show_default=True,
                     help="stars_ models: brightest detections per camera"),
        click.option("--weights", default=D.weights, show_default=True,
                     help="none | imagenet (local torch hub cache only) | PATH to weights"),
        click.option("--epochs", type=int, default=D.epochs, show_default=True),
        click.option("--batch-size", type=int, default=D.batch_size, show_default=True,
                     help="per process; effective batch = this x world size"),
        click.option("--lr", type=float, default=D.lr, show_default=True, help="Adam learning rate (not scaled with world size)"),
        click.option("--lr-schedule", type=click.Choice(list(SCHEDULES)), default=D.lr_schedule, show_default=True,
                     help="cosine over all epochs; step: x0.1 every epochs//3"),
        click.option("--patience", type=int, default=None, help="stop after N epochs without a better validation loss"),
        click.option("--image-size", type=int, default=None, help="px per camera after pooling (must divide the resolution)"),
        click.option("--downsample", type=click.Choice(list(DOWNSAMPLE)), default=D.downsample, show_default=True,
                     help="pooling that keeps point sources: area sum or max"),
        click.option("--channels", type=int, default=D.channels, show_default=True,
                     help="3: cameras tiled top to bottom (the seed: top above bottom, 3 x 2H x W); "
                          "3 x cameras: stacked as channels (6 for the seed, 9 for tracker3)"),
        click.option("--target", type=click.Choice(list(ALL_TARGETS)), default=D.target, show_default=True,
                     help="auto: yaw for the seed's labels, rot6d for general labels; yaw: (x, z, cos, sin); "
                          "theta: the seed's (x, z, sin(yaw/2)); rot6d: (x, z, y, 6-D rotation[, velocity])"),
        click.option("--split", default=",".join(f"{f:g}" for f in D.split), show_default=True,
                     help="train,val,test fractions (hash of the index)"),
        click.option("--input", "input_kind", type=click.Choice(["png", "exr"]), default=D.input, show_default=True),
        click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default=D.device, show_default=True),
        click.option("--amp/--no-amp", default=D.amp, show_default=True, help="mixed precision on CUDA"),
        click.option("--workers", type=int, default=D.workers, show_default=True, help="DataLoader worker processes"),
        click.option("--seed", type=int, default=D.seed, show_default=True),
        click.option("--resume", default=None, help="continue the run in this folder from its last.pt"),
        click.option("--skip-bad", is_flag=True, help="drop bad label rows instead of stopping"),
        click.option("--max-samples", type=int, default=None, help="use only the N lowest-index samples"),
        click.option("--progress/--no-progress", default=None, help="progress bars (default: when stderr is a terminal)"),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


_PARAM_TO_FIELD = {"input_kind": "input"}


@_guard
def _train(**kw: Any) -> None:
    from trainer.train import resolve, train

    ctx = click.get_current_context()
    resume = kw.pop("resume")
    explicit = {_PARAM_TO_FIELD.get(k, k) for k in kw if ctx.get_parameter_source(k) == ParameterSource.COMMANDLINE}
    options = {_PARAM_TO_FIELD.get(k, k): v for k, v in kw.items()}
    cfg = resolve(options, explicit, resume)
    if cfg.out:
        _RUN_HINT["run"] = cfg.out
    run = train(cfg, log=click.echo, resume=resume is not None)
    if os.environ.get("RANK", "0") == "0":
        click.echo(f"run folder: {run}")


def _train_command(name: str) -> click.Command:
    @click.command(name, cls=OneLineCommand, context_settings={"help_option_names": ["-h", "--help"]})
    @_train_options
    def cmd(**kw: Any) -> None:
        """Train a network to read the probe pose from the image pairs in DATA_DIR.

        Writes RUN/config.json, metrics.csv, loss.png, last.pt (every epoch) and best.pt.
        Under torchrun every process trains on its shard of each epoch (DistributedDataParallel).
        """
        _train(**kw)

    return cmd


@click.command("eval", cls=OneLineCommand)
@click.argument("run", type=click.Path(path_type=str))
@click.argument("data_dir", type=click.Path(path_type=str))
@click.option("--split", type=click.Choice(["test", "val", "train", "all"]), default="test", show_default=True)
@click.option("--checkpoint", "which", default="best", show_default=True, help="best | last | PATH")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True)
@click.option("--batch-size", type=int, default=32, show_default=True)
@click.option("--workers", type=int, default=0, show_default=True)
@click.option("--skip-bad", is_flag=True, help="drop bad label rows instead of stopping")
@click.option("--refine", is_flag=True, help="seed the pose solver with the network's poses (the hybrid) and report it")
@_guard
def eval_cmd(run: str, data_dir: str, split: str, which: str, device: str, batch_size: int, workers: int, skip_bad: bool,
             refine: bool) -> None:
    """Evaluate RUN on a split of DATA_DIR: writes RUN/report.json, scatter and predictions; prints a table."""
    from trainer.errors import TrainerError
    from trainer.evaluate import evaluate

    if batch_size < 1:
        raise TrainerError(f"--batch-size must be >= 1, got {batch_size}")
    if workers < 0:
        raise TrainerError(f"--workers must be >= 0, got {workers}")
    evaluate(run, data_dir, split, which, device, batch_size, workers, skip_bad, log=click.echo, refine=refine)
    click.echo(f"wrote {run}/report.json")


@click.command("predict", cls=OneLineCommand)
@click.argument("run", type=click.Path(path_type=str))
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
@click.option("--out", default=None, type=click.Path(path_type=str), help="write the poses to FILE (.json or .csv)")
@click.option("--checkpoint", "which", default="best", show_default=True, help="best | last | PATH")
@click.option("--split", type=click.Choice(["test", "val", "train", "all"]), default="all", show_default=True,
              help="for a DATA_DIR: which samples")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True)
@click.option("--skip-bad", is_flag=True, help="for a DATA_DIR: drop bad rows")
@click.option("--refine", is_flag=True, help="for a DATA_DIR: refine each pose with the pose solver (adds status, sigma columns)")
@click.option("--epoch", default=None, metavar="ISO",
              help="for images: their time (ISO 8601, TDB); required when RUN was trained with --time-input")
@_guard
def predict_cmd(run: str, inputs: tuple[str, ...], as_json: bool, out: str | None, which: str, split: str, device: str,
                skip_bad: bool, refine: bool, epoch: str | None) -> None:
    """Print the pose for RUN TOP.png BOTTOM.png (one image per camera of the run's rig), or for every sample of RUN DATA_DIR.

    Seed runs give x, z (1e6 km) and yaw (deg); full-pose runs x, z, y, the quaternion qw..qz and the velocity.
    A run trained with --time-input needs the images' --epoch (a DATA_DIR's samples carry theirs).
    """
    from trainer.predict import run_predict

    run_predict(run, inputs, which, device, split, as_json, out, skip_bad, log=click.echo, refine=refine, epoch=epoch)


def predictions_csv(run: Path | str, data_dir: Path | str, split: str, out: Path) -> None:
    """Write RUN's predicted poses for a dataset split to a CSV (index,x,z,yaw_deg,...): the solver's prior."""
    from trainer.predict import run_predict

    run_predict(Path(run), [str(data_dir)], split=split, out=Path(out), log=lambda *a, **k: None)


def register(group: click.Group) -> None:
    """Add train, eval and predict to the `starnav` group."""
    group.add_command(_train_command("train"))
    group.add_command(eval_cmd)
    group.add_command(predict_cmd)


def train_main(argv: list[str] | None = None) -> None:
    """The `starnav-train` console script (and `python -m trainer`)."""
    _train_command("starnav-train").main(args=argv, prog_name="starnav-train")


if __name__ == "__main__":  # pragma: no cover
    train_main(sys.argv[1:])
