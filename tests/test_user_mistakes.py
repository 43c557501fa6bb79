"""Issue 32, section 4: every user mistake is one line naming the file or option, exit 2, and nothing left behind.

Each case runs the real command in its own process (``python -m starnav ...``) on real files.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def starnav(*argv: str, cwd: Path | None = None, timeout: float = 120, preexec=None) -> subprocess.CompletedProcess:
    """Run ``python -m starnav ARGV`` in a fresh process."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "starnav", *argv], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd, env=env, preexec_fn=preexec)


def assert_one_line(proc: subprocess.CompletedProcess, *words: str) -> str:
    """Exit 2 and one line on stderr holding every word (no traceback)."""
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-3000:]
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


GEN = ("gen", "--n", "1", "--resolution", "64", "--quiet")

SENSOR_FILES = {
    "base-list": ('base = [1]\n', ("key 'base'", "[1]")),
    "base-table": ('[base]\nname = "startracker"\n', ("key 'base'",)),
    "binary": (bytes(range(256)) * 4, ("not a TOML text file",)),
    "cosmic-1e9": ('base = "startracker"\ncosmic_rate_cm2_s = 1e9\n', ("cosmic_rate_cm2_s = 1e+09", "cover the frame")),
    "exposure-1e20": ('base = "startracker"\nexposure_s = 1e20\n', ("'exposure_s' = 1e+20", "<= 3600")),
    "dark-fills-the-well": ('base = "startracker"\nexposure_s = 1000\ncosmic_rate_cm2_s = 0\n',
                            ("dark_e_s = 200 over exposure_s = 1000", "full_well_e = 80000", "at most 400 s")),
    "bias-above-top-code": ('base = "startracker"\nbias_adu = 5000\n', ("bias_adu = 5000", "top code 4095")),
}


@pytest.mark.parametrize("case", sorted(SENSOR_FILES))
def test_bad_sensor_files_are_one_line_and_write_nothing(case, tmp_path):
    body, words = SENSOR_FILES[case]
    path = tmp_path / f"{case}.toml"
    path.write_bytes(body if isinstance(body, bytes) else body.encode())
    proc = starnav(*GEN, "--sensor", str(path), "--out", str(tmp_path / "d"), timeout=60)
    assert_one_line(proc, f"--sensor {path}", *words)
    assert not (tmp_path / "d").exists()


RANDOMIZE_FILES = {
    "binary": (b"\xd0\xff\x00garbage" * 50, ("not a TOML text file",)),
    # numpy's Poisson draw of the hits refused lam > 9.2e18: "ValueError: lam value too large"
    "cosmic-normal-lam-too-large": ('cosmic_rate_cm2_s = {normal = [1e25, 1e25]}\n', ("a draw could reach", "cover the frame")),
    "cosmic-loguniform": ('cosmic_rate_cm2_s = {loguniform = [1, 1e25]}\n', ("a draw could reach", "cosmic_rate_cm2_s = 1e+25")),
    "exposure-with-dark": ('exposure_s = {uniform = [0.1, 1000]}\ncosmic_rate_cm2_s = {choice = [0.0]}\n',
                           ("a draw could reach", "dark_e_s = 200 over exposure_s = 1000")),
}


@pytest.mark.parametrize("case", sorted(RANDOMIZE_FILES))
def test_bad_randomize_files_are_one_line_and_write_nothing(case, tmp_path):
    body, words = RANDOMIZE_FILES[case]
    path = tmp_path / f"{case}.toml"
    path.write_bytes(body if isinstance(body, bytes) else body.encode())
    proc = starnav(*GEN, "--n", "3", "--sensor", "startracker", "--randomize", str(path), "--out", str(tmp_path / "d"), timeout=60)
    assert_one_line(proc, f"--randomize {path}", *words)
    assert not (tmp_path / "d").exists()


def test_sensor_limits_against_the_physics():
    """The limits' figures from first principles: the built-ins pass, hits per pixel = rate x t x pixel area."""
    import dataclasses

    from starnav.sensor.model import BUILTIN, physical_problem

    assert all(physical_problem(s) is None for s in BUILTIN.values())
    st = BUILTIN["startracker"]
    area_cm2 = (18e-4) ** 2  # an 18 um pixel
    rate_at_limit = 1.0 / (st.exposure_s * area_cm2 * st.cosmic_length_px)  # tracks covering the frame once
    assert physical_problem(dataclasses.replace(st, cosmic_rate_cm2_s=0.99 * rate_at_limit)) is None
    assert "cover the frame" in physical_problem(dataclasses.replace(st, cosmic_rate_cm2_s=1.01 * rate_at_limit))
    t_fill = st.full_well_e / st.dark_e_s  # 400 s: the dark current alone fills the well
    clean = dataclasses.replace(st, cosmic_rate_cm2_s=0.0)
    assert physical_problem(dataclasses.replace(clean, exposure_s=0.99 * t_fill)) is None
    assert "saturate every pixel" in physical_problem(dataclasses.replace(clean, exposure_s=t_fill))
