"""What the trainer can learn from: the seed's probe (two cameras, yaw-only attitude).

Datasets of other rigs (starnav/rigs.py) or attitudes carry a quaternion and a
column per camera; the trainer's inputs and targets are still the seed's two
images and (x, z, yaw), so it refuses them with one line instead of silently
training on two of the cameras (issue 11 continues with rig inputs and 6-D targets).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from starnav.validate import DatasetCheck
from starnav.validate import load_checked as _load_checked
from trainer.errors import TrainerError


def require_seed_probe(config: dict[str, Any], root: Path | str) -> None:
    """TrainerError unless the dataset has the seed rig with a yaw-only attitude."""
    rig, attitude = str(config.get("rig", "seed")), str(config.get("attitude", "yaw"))
    if rig != "seed" or attitude != "yaw":
        raise TrainerError(f"{root}: the trainer reads the seed rig with a yaw-only attitude; this dataset has "
                           f"--rig {rig} --attitude {attitude} (use starnav solve for it)")


def load_checked(root: Path | str, input_kind: str = "png", skip_bad: bool = False,
                 log: Callable[[str], None] = print) -> DatasetCheck:
    """:func:`starnav.validate.load_checked`, then :func:`require_seed_probe`."""
    check = _load_checked(root, input_kind, skip_bad, log=log)
    require_seed_probe(check.config, root)
    return check
