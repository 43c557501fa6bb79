"""The label table's column names: the one list.

The dataset layout (:mod:`starnav.data.layout`) writes these columns; the trainer's label
table (:func:`trainer.data.read_labels`) adds :data:`SPLIT_COLUMN`; every camera of a rig
adds a column of its own name (its image path), so the rig loader
(:mod:`starnav.geometry.rigs`) refuses a camera named like any other column
(:func:`reserved_column`).  Pure python, at the bottom floor: every layer may read it.
"""

from __future__ import annotations

SEED_CAMERAS = ("top", "bottom")
"""The seed rig's cameras: the seed form's two image columns."""
SEED_POSE_COLUMNS = ("index", "x", "z", "y", "yaw_deg", "theta")
LABEL_COLUMNS = SEED_POSE_COLUMNS + SEED_CAMERAS
"""The seed form's header (the seed rig under a yaw attitude, no velocity, no epochs)."""
GENERAL_POSE_COLUMNS = ("index", "x", "z", "y", "qw", "qx", "qy", "qz")
"""The general form's first columns; then, where labelled, YAW_COLUMNS, VELOCITY_COLUMNS, EPOCH_COLUMN,
one column per camera, and SUN_PREFIX + camera."""
YAW_COLUMNS = ("yaw_deg", "theta")
VELOCITY_COLUMNS = ("vx", "vy", "vz")
EPOCH_COLUMN = "epoch_tdb"
SUN_PREFIX = "sun_in_view_"
"""``sun_in_view_<camera>``: 1 when the camera's boresight is within --sun-exclusion of the Sun's limb, else 0."""
SPLIT_COLUMN = "split"
"""train | val | test: the column :func:`trainer.data.read_labels` adds to the label table."""

RESERVED_COLUMNS = frozenset(SEED_POSE_COLUMNS + GENERAL_POSE_COLUMNS + YAW_COLUMNS + VELOCITY_COLUMNS
                             + (EPOCH_COLUMN, SPLIT_COLUMN))
"""Every column that is not a camera's image path (the ``sun_in_view_*`` family is reserved by its prefix)."""


def reserved_column(name: str) -> bool:
    """Whether a camera called ``name`` would collide with a label column (its image column takes its name)."""
    return name in RESERVED_COLUMNS or name.startswith(SUN_PREFIX)

