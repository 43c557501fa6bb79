"""`python -m trainer DATA_DIR ...` is `starnav-train` (torchrun: `torchrun ... -m trainer DATA_DIR ...`)."""

from trainer.cli import train_main

train_main()
