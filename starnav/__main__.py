"""`python -m starnav` runs the `starnav` command."""

from starnav.cli import main

main()
