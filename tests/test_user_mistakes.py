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


def test_a_binary_rig_file_is_one_line(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_bytes(b"\xd0\xff\x00garbage" * 50)
    proc = starnav(*GEN, "--rig", str(path), "--out", str(tmp_path / "d"), timeout=60)
    assert_one_line(proc, f"--rig {path}: not a TOML text file (byte 0 is not UTF-8)")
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


def _address_space(limit_bytes: int):
    """A preexec_fn giving the child a real address-space limit (``ulimit -v``)."""
    def apply() -> None:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))
    return apply


TWO_GIB = 2 << 30


def test_an_image_too_large_for_memory_is_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "d"
    # a 37 GiB allocation and a shard JSON that then refused the corrected command
    proc = starnav(*GEN, "--resolution", "100000", "--out", str(out), preexec=_address_space(TWO_GIB))
    assert_one_line(proc, "--resolution 100000", "a 100000 x 100000 px image needs about", "RLIMIT_AS")
    assert not out.exists()
    ok = starnav(*GEN, "--out", str(out), preexec=_address_space(TWO_GIB))  # the corrected command
    assert ok.returncode == 0, ok.stderr
    assert sorted(p.name for p in (out / "images").iterdir()) == ["0000000_bottom.png", "0000000_top.png"]


def test_the_memory_limit_follows_the_room_and_the_outputs(tmp_path):
    """8192 px with EXRs needs ~4 GiB (a MemoryError traceback under 2 GiB before); 1024 px fits; the line says how much fits."""
    out = tmp_path / "d"
    proc = starnav(*GEN, "--resolution", "8192", "--exr", "--out", str(out), preexec=_address_space(TWO_GIB))
    line = assert_one_line(proc, "--resolution 8192", "and --exr", "at most about")
    side = int(line.rsplit("at most about ", 1)[1].split(" x ")[0])
    assert 1024 < side < 8192
    assert not out.exists()
    ok = starnav(*GEN, "--resolution", "1024", "--exr", "--out", str(out), preexec=_address_space(TWO_GIB))
    assert ok.returncode == 0, ok.stderr


def test_a_rig_camera_too_large_for_memory_names_the_file_and_camera(tmp_path):
    rig = tmp_path / "huge.toml"
    rig.write_text('[[camera]]\nname = "big"\nforward = [0, 0, 1]\nup = [1, 0, 0]\nwidth = 100000\nheight = 100000\nhfov_deg = 20\n')
    proc = starnav(*GEN, "--rig", str(rig), "--out", str(tmp_path / "d"), preexec=_address_space(TWO_GIB))
    assert_one_line(proc, f"--rig {rig}: camera 'big'", "100000 x 100000 px")
    assert not (tmp_path / "d").exists()


def test_the_memory_estimate_covers_a_real_run():
    """The estimate is at least the peak a real 2048 px run with EXRs reaches (its own process's VmPeak)."""
    from starnav.options import check_image_memory, resolve

    code = ("import re, sys\nfrom starnav.generate import main\nassert main(sys.argv[1:]) == 0\n"
            "print(int(re.search(r'VmPeak:\\s+(\\d+)', open('/proc/self/status').read()).group(1)) * 1024)\n")
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        argv = ["--n", "1", "--resolution", "2048", "--exr", "--quiet", "--out", tmp + "/d"]
        proc = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=300,
                              env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert proc.returncode == 0, proc.stderr
    peak = int(proc.stdout.strip().splitlines()[-1])
    from starnav import options
    from starnav.geometry.rigs import load_rig

    config = resolve({"resolution": 2048, "exr": True})
    per_px = options.IMAGE_BYTES_PER_PIXEL["reference"] + options.EXR_BYTES_PER_PIXEL
    need = options.PROCESS_BYTES["reference"] + per_px * 2048 * 2048
    assert need >= peak, (need, peak)
    check_image_memory(config, load_rig("seed", 2048, 60.0))  # and it fits here


# ---------------------------------------------------------------- a full disk: a real filesystem that fills up

class SmallDisk(type(Path())):  # type: ignore[misc]
    """A mounted tmpfs's folder."""

    def grow(self, size: str) -> None:
        """Resize the filesystem in place (its files stay)."""
        subprocess.run(["mount", "-o", f"remount,size={size}", str(self)], check=True)


@pytest.fixture
def small_disk(tmp_path):
    """A real filesystem of 40 KiB (tmpfs, mounted as root: CI runs as root); ``grow(size)`` frees room in place."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=40k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.fail(f"these tests need a real full filesystem: mount -t tmpfs failed ({proc.stderr.strip()}); run as root")

    try:
        yield SmallDisk(mnt)
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _leftovers(folder: Path) -> list[str]:
    """Temporary files (``.NAME.tmpPID.EXT``) left under ``folder`` (the shard and folder lock files stay by design)."""
    return sorted(str(p) for p in folder.rglob(".*") if p.is_file() and p.suffix != ".lock")


def _assert_whole(folder: Path) -> None:
    """Every PNG and EXR under ``folder`` decodes (an independent reader: the PNG decoder, OpenEXR)."""
    from starnav.io.imaging import read_exr
    from starnav.io.png import read_png

    for p in folder.rglob("*.png"):
        read_png(p)
    for p in folder.rglob("*.exr"):
        read_exr(p)


@pytest.mark.parametrize("options", [[], ["--exr"], ["--engine", "cycles", "--samples", "1"],
                                     ["--engine", "cycles", "--samples", "1", "--exr"]],
                         ids=["png", "exr", "cycles-png", "cycles-exr"])
def test_a_full_disk_in_gen_is_one_line_naming_the_file_and_leaves_nothing_half_written(options, small_disk):
    out = small_disk / "d"
    argv = ("gen", "--n", "5", "--resolution", "64", "--quiet", "--out", str(out), *options)
    proc = starnav(*argv)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and lines and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    # Blender logs its own EXR writer's failure on a line of its own before ours; ours is the last
    ours = [line for line in lines if line.startswith("starnav gen: error:")]
    assert len(ours) == 1 and lines[-1] == ours[0], proc.stderr
    assert f"{out}/" in ours[0] and ("No space left on device" in ours[0] or "no space left on device" in ours[0]), ours[0]
    assert not _leftovers(out)
    _assert_whole(out)
    small_disk.grow("4m")  # room again: the same command finishes the shard, nothing lost or mixed
    again = starnav(*argv)
    assert again.returncode == 0, again.stderr
    assert not _leftovers(out)
    _assert_whole(out)
    check = starnav("data", "check", str(out))
    assert check.returncode == 0, check.stdout + check.stderr


def test_a_full_disk_in_training_is_one_line_naming_the_checkpoint(small_disk, tmp_path):
    data = tmp_path / "data"
    assert starnav("gen", "--n", "12", "--resolution", "32", "--quiet", "--out", str(data)).returncode == 0
    small_disk.grow("1m")  # room for config.json, not for a resnet18 checkpoint (~45 MB)
    run = small_disk / "run"
    proc = starnav("train", str(data), "--out", str(run), "--arch", "resnet18", "--epochs", "1", "--batch-size", "6",
                   "--workers", "0", "--device", "cpu", timeout=300)
    line = assert_one_line(proc, f"{run}/last.pt: cannot write it", "No space left on device")
    assert line.startswith("starnav train: error:")
    assert not _leftovers(run)


def test_incomplete_images_are_told_from_whole_ones(tmp_path):
    """Every cut of a real PNG and EXR (reference and Blender renders) is caught; the whole files pass."""
    from starnav.io.verify import incomplete

    for options in ([], ["--engine", "cycles", "--samples", "1"]):
        out = tmp_path / f"d{len(options)}"
        assert starnav("gen", "--n", "1", "--resolution", "32", "--exr", "--quiet", "--out", str(out), *options).returncode == 0
        files = sorted(out.glob("images/*"))
        assert {p.suffix for p in files} == {".png", ".exr"}
        for path in files:
            assert incomplete(path) is None, path
            data = path.read_bytes()
            for cut in (1, 12, 100, len(data) // 2, len(data) - 9):
                part = tmp_path / f"cut{path.suffix}"
                part.write_bytes(data[:len(data) - cut])
                assert incomplete(part), (path, cut)
            (tmp_path / f"empty{path.suffix}").write_bytes(b"")
            assert incomplete(tmp_path / f"empty{path.suffix}")


# ---------------------------------------------------------------- solve-image: its pattern cache and non-finite pixels

@pytest.fixture(scope="module")
def frame_png(tmp_path_factory):
    """A synthetic 16-bit star-camera frame (20 deg), as PNG and as its float pixels."""
    from catalogs import load_catalog
    from starnav.io.png import write_png
    from starnav.render.synthframe import FrameSpec, render_frame

    frame = render_frame(FrameSpec(ra_deg=310.0, dec_deg=45.0, roll_deg=15.0, fov_deg=20.0, bits=16, k1=0.02, seed=4),
                         load_catalog())
    path = tmp_path_factory.mktemp("frame") / "f16.png"
    write_png(path, frame.pixels)
    return path, frame.pixels


def _solve_image(image: Path, cache: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO), XDG_CACHE_HOME=str(cache))
    return subprocess.run([sys.executable, "-m", "starnav", "solve-image", str(image), "--fov", "20.8"],
                          capture_output=True, text=True, timeout=300, env=env)


def test_a_zero_byte_pattern_cache_is_named_and_rebuilt(frame_png, tmp_path):
    import numpy as np

    cache = tmp_path / "cache"
    first = _solve_image(frame_png[0], cache)
    assert first.returncode == 0 and first.stdout.startswith("solved: ") and not first.stderr, first.stderr
    (db,) = (cache / "starnav").glob("tracker-*.npz")
    good = {k: v.copy() for k, v in np.load(db).items()}
    db.write_bytes(b"")  # e.g. a disk that filled up under an older version, or a killed copy
    again = _solve_image(frame_png[0], cache)  # was: "Aborted!" (click's EOFError), exit 1, no file named
    assert again.returncode == 0 and again.stdout.startswith("solved: "), again.stdout + again.stderr
    assert again.stderr.strip().splitlines() == [f"starnav: note: {db}: unreadable pattern cache (EOFError: No data left in file); "
                                                 "rebuilding it"]
    rebuilt = np.load(db)
    assert sorted(rebuilt) == sorted(good) and all(np.array_equal(rebuilt[k], good[k]) for k in good)


def test_a_full_disk_under_the_pattern_cache_leaves_no_file(frame_png, small_disk):
    proc = _solve_image(frame_png[0], small_disk)
    assert proc.returncode == 0 and proc.stdout.startswith("solved: "), proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "No space left on device" in lines[0] and "tracker-" in lines[0], proc.stderr
    assert [p for p in small_disk.rglob("*") if p.is_file()] == []  # was: a .tmp.npz left behind


def test_a_fits_frame_with_non_finite_pixels_solves_as_the_clean_one(frame_png, tmp_path):
    import json

    import numpy as np
    from astropy.io import fits

    pixels = frame_png[1].astype(np.float32)
    clean, dirty = tmp_path / "clean.fits", tmp_path / "dirty.fits"
    fits.PrimaryHDU(pixels).writeto(clean)
    bad = pixels.copy()
    bad[100, 200], bad[300, 300], bad[5, 7] = np.inf, np.nan, -np.inf
    fits.PrimaryHDU(bad).writeto(dirty)
    results = {}
    for path in (clean, dirty):
        js = tmp_path / f"{path.stem}.json"
        env = dict(os.environ, PYTHONPATH=str(REPO), XDG_CACHE_HOME=str(tmp_path / "cache"))
        proc = subprocess.run([sys.executable, "-m", "starnav", "solve-image", str(path), "--fov", "20.8", "--json", str(js)],
                              capture_output=True, text=True, timeout=300, env=env)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        results[path.stem] = (json.loads(js.read_text()), proc.stderr.strip().splitlines())
    (ok, ok_err), (rec, err) = results["clean"], results["dirty"]
    assert ok_err == []
    note = f"starnav: note: {dirty}: 3 non-finite pixels (NaN, inf or beyond float32) set to the frame's median"
    assert err == [note]  # and no RuntimeWarning
    assert rec["status"] == "solved" and rec["detected"] == ok["detected"] and rec["matched"] == ok["matched"]
    assert abs(rec["ra_deg"] - ok["ra_deg"]) < 1e-4 and abs(rec["dec_deg"] - ok["dec_deg"]) < 1e-4
    only_bad = tmp_path / "nan.fits"
    fits.PrimaryHDU(np.full((64, 64), np.nan, dtype=np.float32)).writeto(only_bad)
    proc = _solve_image(only_bad, tmp_path / "cache")
    assert_one_line(proc, f"{only_bad}: no finite pixel")
