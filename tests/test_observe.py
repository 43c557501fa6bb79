"""`starnav observe` against cases solved by hand."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from starnav.observe import pose_observability
from starnav.options import resolve
from starnav.probe.poses import Pose
from starnav.sky.stars import Sky

REPO = Path(__file__).resolve().parents[1]
W, FOV = 512, 60.0
F = (W / 2) / math.tan(math.radians(FOV / 2))


def sky_of(units: np.ndarray, distance: float) -> Sky:
    n = len(units)
    return Sky(unit=units, distance=np.full(n, distance), flux=np.ones(n), rgb=np.ones((n, 3)), mag=np.zeros(n),
               ident=np.arange(n), catalog_name="test", distance_model="sphere")


def test_axial_star_moves_f_over_D_per_unit() -> None:
    """A star on the top camera's axis at distance D moves f d / D px for a displacement d across the axis."""
    D = 1000.0
    config = resolve({"resolution": W, "fov_deg": FOV, "radius": D})
    obs = pose_observability(sky_of(np.array([[0.0, 0.0, 1.0]]), D), Pose(0, 0.0, 0.0, 0.0, 0.0), config, 0.05)
    assert obs.stars_per_camera == pytest.approx(0.5)  # one star, seen by the top camera only
    assert obs.px_per_mkm_x == pytest.approx(F / D, rel=1e-6)
    assert obs.px_per_mkm_z == pytest.approx(F / D, rel=1e-6)
    assert obs.px_per_deg_yaw == pytest.approx(0.0, abs=1e-6)  # on the axis, roll moves nothing
    assert math.isinf(obs.crb_x_km)  # one star, 2 equations, 3 unknowns


@pytest.mark.parametrize("n,alpha_deg", [(8, 10.0), (24, 20.0)])
def test_yaw_bound_for_a_ring_of_stars(n: int, alpha_deg: float) -> None:
    """N stars on a ring of r px: yaw motion r * pi / 180 px/deg; bound sigma / (r sqrt(N)) rad."""
    sigma, D = 0.05, 1000.0
    a = math.radians(alpha_deg)
    phis = np.arange(n) * 2 * math.pi / n
    units = np.stack([np.sin(a) * np.cos(phis), np.sin(a) * np.sin(phis), np.full(n, np.cos(a))], axis=1)
    config = resolve({"resolution": W, "fov_deg": FOV, "radius": D})
    obs = pose_observability(sky_of(units, D), Pose(0, 0.0, 0.0, 0.0, 0.0), config, sigma)
    r = F * math.tan(a)
    assert obs.px_per_deg_yaw == pytest.approx(r * math.pi / 180, rel=1e-5)
    assert obs.crb_yaw_arcsec == pytest.approx(sigma / (r * math.sqrt(n)) * 180 / math.pi * 3600, rel=1e-3)
    # By symmetry translation decouples from yaw, and with D = 1000 it is observable: a finite bound.
    assert math.isfinite(obs.crb_x_km) and obs.crb_x_km > 0


def test_physical_distances_make_position_unobservable() -> None:
    """The real sky: position motion is ~1e-7 px per 1e6 km, while yaw stays sharp."""
    from starnav.observe import observability
    from starnav.sky.stars import load_sky

    seed_like = resolve({"preset": "default"})
    physical = resolve({"preset": "physical"})
    a = observability(load_sky(seed_like), seed_like, 0.05, poses=5)
    b = observability(load_sky(physical), physical, 0.05, poses=5)
    assert a["px_per_mkm_x"] > 1e5 * b["px_per_mkm_x"]
    assert b["crb_x_km"] > 1e5 * a["crb_x_km"]
    assert a["crb_yaw_arcsec"] == pytest.approx(b["crb_yaw_arcsec"], rel=0.05)


def test_observe_cli_writes_json_and_rejects_bad_input(tmp_path: Path) -> None:
    out = tmp_path / "o.json"
    proc = subprocess.run([sys.executable, "-m", "starnav", "observe", "--poses", "3", "--resolution", "128", "--json", str(out)],
                          capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    for key in ("stars_per_camera", "px_per_mkm_x", "px_per_mkm_z", "px_per_deg_yaw", "crb_x_km", "crb_z_km", "crb_yaw_arcsec"):
        assert key in data and data[key] > 0
    assert data["distance_model"] == "sphere" and data["config"]["resolution"] == 128
    assert "sphere of radius 1000" in proc.stdout
    for bad in (["--sigma", "0"], ["--poses", "-1"], ["--fov", "200"]):
        proc = subprocess.run([sys.executable, "-m", "starnav", "observe", *bad], capture_output=True, text=True, cwd=REPO)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
