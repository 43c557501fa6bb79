"""A pose solve's result, :class:`SolveResult`: the pose, its 1-sigma, the matches, a status and a note."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from starnav.geometry.frames import CAMERAS, UNITS_KM


@dataclass
class SolveResult:
    """One sample's solution (NaN pose when failed)."""

    status: str
    x: float = math.nan
    z: float = math.nan
    y: float = math.nan
    yaw_deg: float = math.nan
    sigma_x: float = math.nan
    sigma_z: float = math.nan
    sigma_y: float = math.nan
    sigma_yaw_deg: float = math.nan
    quat: tuple[float, float, float, float] | None = None
    """Body-to-world unit quaternion (w, x, y, z) of the solved attitude (any attitude model)."""
    sigma_attitude_arcsec: tuple[float, float, float] | None = None
    """1-sigma of the attitude about the body axes b1, b2, b3 (general attitudes)."""
    velocity: tuple[float, float, float] | None = None
    """The velocity fitted from stellar aberration (km/s, world), when the dataset has one."""
    sigma_velocity_kms: tuple[float, float, float] | None = None
    matched: dict[str, int] = field(default_factory=dict)
    detected: dict[str, int] = field(default_factory=dict)
    rms_px: float = math.nan
    sigma_px: float = math.nan
    seconds: float = 0.0
    mode: str = "lost-in-space"
    position_observable: bool = True
    position_fix: str = ""
    """How the position was fixed: "stars" (a star distance model that makes it observable), "bodies" (two or more,
    from the images alone), "body+prior" (one body's line of sight with an uncertain prior: across the line from the
    image, along it the prior's) or "" (held)."""
    note: str = ""

    @property
    def solved(self) -> bool:
        """True for status 'solved'."""
        return self.status == "solved"

    def row(self, cameras: tuple[str, ...] = CAMERAS) -> dict[str, object]:
        """A flat dict for a CSV row (positions in 1e6 km, sigmas in km and arcsec as well)."""
        out: dict[str, object] = {
            "x": self.x, "z": self.z, "y": self.y, "yaw_deg": self.yaw_deg,
            "sigma_x_km": self.sigma_x * UNITS_KM, "sigma_z_km": self.sigma_z * UNITS_KM,
            "sigma_y_km": self.sigma_y * UNITS_KM, "sigma_yaw_arcsec": self.sigma_yaw_deg * 3600.0,
        }
        q = self.quat or (math.nan,) * 4
        a = self.sigma_attitude_arcsec or (math.nan,) * 3
        out.update(qw=q[0], qx=q[1], qy=q[2], qz=q[3], sigma_att1_arcsec=a[0], sigma_att2_arcsec=a[1], sigma_att3_arcsec=a[2])
        v = self.velocity or (math.nan,) * 3
        sv = self.sigma_velocity_kms or (math.nan,) * 3
        out.update(vx=v[0], vy=v[1], vz=v[2], sigma_vx_kms=sv[0], sigma_vy_kms=sv[1], sigma_vz_kms=sv[2])
        for c in cameras:
            out[f"matched_{c}"] = self.matched.get(c, 0)
        for c in cameras:
            out[f"detected_{c}"] = self.detected.get(c, 0)
        out.update(rms_px=self.rms_px, status=self.status, mode=self.mode,
                   position_observable=int(self.position_observable), position_fix=self.position_fix,
                   seconds=round(self.seconds, 5), note=self.note)
        return out


def _failed(reason: str, **kw) -> SolveResult:
    return SolveResult(status=f"failed: {reason}", **kw)
