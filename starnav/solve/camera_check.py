"""A camera that fails its own check: its stars do not match while the other cameras' do.

A mirrored or foreign image, a camera knocked out of its mount or a frame of another sky still
leaves a few chance matches in the final association gate; pooled with the good cameras' matches
they pass the whole solution's acceptance tests and pull the fit.  :func:`camera_check` names the
camera whose matched share and residual RMS say its matches are chance ones, so that the solver
leaves it out of the fit and says so in the note.  Pure numpy.
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from starnav.solve.fit import CameraMatches, PoseFit

CAMERA_RMS_RATIO = 3.0
"""A camera of a multi-camera rig fails its own check when it matches less than the solver's matched share of the catalogue
stars it could match and its residual RMS is beyond this many times the other cameras' together and beyond
CAMERA_CHANCE_SHARE of what chance matches in the final gate leave: its matches are chance ones (a mirrored or
foreign image, a camera knocked out of its mount).  It is left out of the fit and named in the note."""
CAMERA_CHANCE_SHARE = 0.5
"""...chance matches spread evenly over the final gate's disc leave an RMS residual of gate / sqrt(2); a camera with few
but real matches (0.05-0.2 px) is kept however sharp the others are."""


def camera_check(fit: PoseFit, matches: Mapping[str, CameraMatches], gate_px: float, min_fraction: float) -> tuple[str, str] | None:
    """(camera, note) of the camera that fails its own check worst, or None.

    A camera fails when it matches fewer than ``min_fraction`` of the catalogue stars it could
    match and its RMS residual length is beyond CAMERA_RMS_RATIO times the other cameras'
    together and beyond CAMERA_CHANCE_SHARE of chance matches' in the final gate ``gate_px``.
    Only where at least two cameras have matches: one camera alone is judged by the acceptance
    tests of the whole solution.
    """
    cams = [c for c in matches if len(matches[c]) and c in fit.residuals]
    if len(cams) < 2:
        return None
    chance = gate_px / math.sqrt(2.0)
    worst: tuple[float, str, str] | None = None
    for c in cams:
        m = matches[c]
        if len(m) >= min_fraction * m.eligible:
            continue
        rms = float(np.sqrt(np.mean(np.sum(fit.residuals[c] ** 2, axis=1))))
        rest = np.concatenate([fit.residuals[o] for o in cams if o != c])
        others = float(np.sqrt(np.mean(np.sum(rest**2, axis=1))))
        if not (rms > CAMERA_RMS_RATIO * others and rms > CAMERA_CHANCE_SHARE * chance):
            continue
        ratio = rms / max(others, 1e-12)
        if worst is None or ratio > worst[0]:
            worst = (ratio, c, f"camera {c}: {len(m)} of {m.eligible} matchable stars matched, residual {rms:.2f} px RMS "
                               f"against {others:.2f} px in the other cameras: left out of the fit (its stars do not match)")
    return None if worst is None else (worst[1], worst[2])
