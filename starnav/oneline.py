"""One-line errors for click commands: ``PROG: error: MESSAGE`` on stderr, no usage block, no traceback.

Shared by the core's commands (:mod:`starnav.cli`) and the trainer's (:mod:`trainer.cli`).
"""

from __future__ import annotations

from typing import Any

import click

USAGE_ERROR = 2
"""The exit status of a usage mistake or unusable input."""


class OneLineError(click.ClickException):
    """Shown as ``PROG: error: MESSAGE``, one line per line of the message (none when ``quiet``); exit status 2."""

    exit_code = USAGE_ERROR

    def __init__(self, prog: str, message: str, quiet: bool = False):
        super().__init__(message)
        self.prog, self.quiet = prog, quiet

    def show(self, file: Any = None) -> None:
        if self.quiet:
            return
        for line in self.format_message().splitlines() or [""]:
            click.echo(f"{self.prog}: error: {line}", err=True)


class OneLineCommand(click.Command):
    """A command whose option and argument errors are one line, not usage + message."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        try:
            return super().parse_args(ctx, args)
        except click.UsageError as exc:
            raise OneLineError(ctx.command_path, exc.format_message()) from None
