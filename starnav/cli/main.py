"""The `starnav` command: a Click group whose subcommands live in their own modules.

Each command's module is imported only when that command runs or ``starnav --help`` lists them,
so ``starnav solve-image --help`` loads click and that one module.  ``gen`` and ``observe`` hand
their arguments to the generator's own parser (:func:`starnav.options.build_parser`): Blender's
Python runs the generator without click, and ``observe`` takes all of its options.
"""

from __future__ import annotations

import importlib
import sys

import click

from starnav.version import __version__

_PASS_THROUGH = {"ignore_unknown_options": True, "allow_extra_args": True, "help_option_names": []}

LAZY_COMMANDS: dict[str, str] = {
    "data": "starnav.cli.data:data",
    "demo": "starnav.cli.demo:demo",
    "solve": "starnav.cli.solve:solve",
    "solve-image": "starnav.cli.solve_image:solve_image",
    "train": "trainer.cli:register",
    "eval": "trainer.cli:register",
    "predict": "trainer.cli:register",
}
"""Command name -> ``module:attribute``: the click command, or a ``register(group)`` that adds it (the trainer's)."""


class LazyGroup(click.Group):
    """A group that imports a command's module only when the command is asked for."""

    def __init__(self, *args, lazy: dict[str, str] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy = dict(lazy or {})

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *self.lazy})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in self.commands and cmd_name in self.lazy:
            self._load(cmd_name)
        return super().get_command(ctx, cmd_name)

    def _load(self, cmd_name: str) -> None:
        module, _, attr = self.lazy[cmd_name].partition(":")
        found = getattr(importlib.import_module(module), attr)
        if isinstance(found, click.Command):
            self.add_command(found, cmd_name)
            return
        staging = click.Group()  # a register(group) function: keep the commands this group names after it
        found(staging)
        for name, command in staging.commands.items():
            if self.lazy.get(name) == self.lazy[cmd_name]:
                self.add_command(command, name)


@click.group(cls=LazyGroup, lazy=LAZY_COMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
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


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="starnav")
