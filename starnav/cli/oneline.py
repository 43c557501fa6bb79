"""One-line errors for the core's click commands: ``PROG: error: MESSAGE`` on stderr, no usage block, no traceback."""

from __future__ import annotations

from typing import Any

import click

USAGE_ERROR = 2
"""The exit status of a usage mistake or unusable input."""


class OneLineError(click.ClickException):
    """Shown as ``PROG: error: MESSAGE`` (the message's whitespace folded to one line); exit status 2."""

    exit_code = USAGE_ERROR

    def __init__(self, prog: str, message: str):
        super().__init__(" ".join(str(message).split()))
        self.prog = prog

    def show(self, file: Any = None) -> None:
        click.echo(f"{self.prog}: error: {self.format_message()}", err=True)


class OneLineCommand(click.Command):
    """A command whose option and argument errors are one line, not usage + message."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        try:
            return super().parse_args(ctx, args)
        except click.UsageError as exc:
            raise OneLineError(ctx.command_path, exc.format_message()) from None
