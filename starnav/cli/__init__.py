"""The ``starnav`` command line: the click group and its commands."""
