"""Solver sigmas that hold: a camera whose stars do not match is left out, and sensor frames' errors match their sigmas.

Real parts: datasets rendered by `starnav gen` (reference engine, real sensor models), images rewritten on
disk, and `starnav solve` run as the user runs it; the figures come from its CSV and summary JSON.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from starnav.generate import main as generate
from starnav.io.png import read_png, write_png
from starnav.sensor.model import BUILTIN
from starnav.sensor.optics import convolve, psf_kernel
from starnav.solve.calibration import CONFIDENT_SIGMAS, body_rotation_vector
from starnav.solve.fit import centroid_floor_variance


def _solve(data: Path, *extra: str) -> tuple[list[dict[str, str]], dict]:
    out, js = data / "solve_test.csv", data / "solve_test.json"
    proc = subprocess.run([sys.executable, "-m", "starnav", "solve", str(data), "--quiet", "--out", str(out), "--json", str(js),
                           *extra], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return rows, json.loads(js.read_text())


def _labels(data: Path) -> dict[int, dict[str, str]]:
    rows: dict[int, dict[str, str]] = {}
    for f in sorted((data / "labels").glob("*.csv")):
        with open(f, newline="") as fh:
            rows.update({int(r["index"]): r for r in csv.DictReader(fh)})
    return rows


def test_a_mirrored_camera_is_left_out_of_the_fit_and_named(tmp_path: Path):
    data = tmp_path / "pair"
    assert generate(["--n", "2", "--resolution", "256", "--out", str(data), "--quiet"]) == 0
    labels = _labels(data)
    top = data / labels[0]["top"]
    image = read_png(top)
    write_png(top, np.ascontiguousarray(image[:, ::-1]))  # the top camera's image mirrored, on disk
    rows, summary = _solve(data)
    row = next(r for r in rows if r["index"] == "0")
    assert row["status"] == "solved", row["status"]
    assert "camera top:" in row["note"] and "left out of the fit" in row["note"], row["note"]
    assert row["matched_top"] == "0" and int(row["matched_bottom"]) >= 20  # no chance match of the mirrored image in the fit
    truth = labels[0]
    assert abs(float(row["x"]) - float(truth["x"])) * 1e6 < 5 * float(row["sigma_x_km"])
    assert abs(float(row["z"]) - float(truth["z"])) * 1e6 < 5 * float(row["sigma_z_km"])
    yaw_err = ((float(row["yaw_deg"]) - float(truth["yaw_deg"]) + 180.0) % 360.0 - 180.0) * 3600.0
    assert abs(yaw_err) < 5 * float(row["sigma_yaw_arcsec"])
    other = next(r for r in rows if r["index"] == "1")  # the untouched pair: both cameras in the fit, nothing left out
    assert other["status"] == "solved" and "left out" not in other["note"] and int(other["matched_top"]) >= 20


@pytest.mark.parametrize("sensor", ["startracker", "cheap"])
def test_sensor_frames_errors_match_their_sigmas(tmp_path: Path, sensor: str):
    """20 real sensor pairs at 128 px, lost in space: no pose beyond 5 of its own sigmas, normalised errors' RMS 0.7-1.5.

    Before the fix (the detector's sigmas trusted as they are, saturated stars included): `startracker` had
    samples 1 and 7 of these 20 beyond 5 sigma (normalised RMS 1.57 over the first 40), `cheap` a yaw bias of
    -69" (normalised RMS 2.1).  Every pair `cheap` cannot solve fails with its reason.
    """
    data = tmp_path / sensor
    assert generate(["--n", "20", "--sensor", sensor, "--resolution", "128", "--out", str(data), "--quiet"]) == 0
    rows, s = _solve(data, "--workers", "2")
    solved = [r for r in rows if r["status"] == "solved"]
    assert all(r["status"].startswith("failed: ") and len(r["status"]) > len("failed: ") + 10 for r in rows if r not in solved)
    labels = _labels(data)
    norm = []
    for r in solved:  # an independent computation of the normalised errors from the CSV and the labels
        t = labels[int(r["index"])]
        norm.append(((float(r["x"]) - float(t["x"])) * 1e6 / float(r["sigma_x_km"]),
                     (float(r["z"]) - float(t["z"])) * 1e6 / float(r["sigma_z_km"]),
                     ((float(r["yaw_deg"]) - float(t["yaw_deg"]) + 180.0) % 360.0 - 180.0) * 3600.0 / float(r["sigma_yaw_arcsec"])))
    norm = np.array(norm)
    assert len(solved) >= (18 if sensor == "startracker" else 3), s["statuses"]
    assert int(np.sum(np.any(np.abs(norm) > CONFIDENT_SIGMAS, axis=1))) == 0, norm
    rms = float(np.sqrt(np.mean(norm**2)))
    assert 0.7 <= rms <= 1.5, rms
    assert s["confident_wrong"] == 0 and abs(s["normalised_rms"] - rms) < 1e-6


def test_the_centroid_floor_is_recovered_from_residuals():
    """Residuals drawn with a known floor over detector sigmas spanning 100x: the maximum-likelihood floor finds it."""
    rng = np.random.default_rng(3)
    n = 400
    sigma_det = 10 ** rng.uniform(-3, -1, n)
    floor = 0.03
    sd = np.sqrt(sigma_det**2 + floor**2)
    resid = np.repeat(sd, 2) * rng.normal(size=2 * n)
    resid[:8] = 3.0  # a few wrong matches: left out by the trim
    jac = np.zeros((2 * n, 1))
    jac[0::2, 0] = 1.0  # a fitted offset in col (its leverage is taken into account)
    offset = np.average(resid[8::2], weights=1 / sd[4:] ** 2)  # the fitted col offset (a robust fit leaves the wrong ones out)
    got = np.sqrt(centroid_floor_variance(resid - offset * jac[:, 0], jac, sigma_det**2))
    assert abs(got - floor) < 0.15 * floor, got
    assert centroid_floor_variance(np.repeat(sigma_det, 2) * 0.5, jac, sigma_det**2) == 0.0  # sigmas already explain them


def test_the_psf_centroid_offset_is_the_kernel_s_own():
    """The generator's defocus kernel moves a point source's centroid; the solver's correction is that move, measured."""
    from starnav.sensor.calibration import psf_centroid_offset

    k = psf_kernel(BUILTIN["cheap"])
    img = np.zeros((21, 21), dtype=np.float32)
    img[10, 10] = 1.0
    out = convolve(img, k).astype(np.float64)
    rows, cols = np.mgrid[:21, :21]
    dcol, drow = (out * cols).sum() / out.sum() - 10, (out * rows).sum() / out.sum() - 10
    assert abs(dcol) > 1e-3 and abs(drow) > 1e-3  # the sampled disc is not symmetric: a real shift
    assert np.allclose(psf_centroid_offset(BUILTIN["cheap"]), (dcol, drow), atol=1e-6)
    assert psf_centroid_offset(BUILTIN["startracker"]) == (0.0, 0.0)


def test_body_rotation_vector_is_the_rotation_between_attitudes():
    from starnav.geometry.frames import matrix_to_quaternion, rotation_vector_matrix

    rng = np.random.default_rng(5)
    base = rotation_vector_matrix(rng.normal(size=3))
    e = np.array([2e-5, -7e-5, 4e-5])
    q_true, q_est = matrix_to_quaternion(base), matrix_to_quaternion(base @ rotation_vector_matrix(e))
    assert np.allclose(body_rotation_vector(q_est, q_true), e, atol=1e-9)
