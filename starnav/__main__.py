"""`python -m starnav` runs the `starnav` command."""

from starnav.cli.main import main

main()
