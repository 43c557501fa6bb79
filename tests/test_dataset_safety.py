"""Datasets that never mix or lose data: shard locks between real processes, label columns kept off camera names,
resumes that repair broken samples, outputs refused before the work (issue 32, section 3)."""

from __future__ import annotations

import csv
import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from starnav.columns import reserved_column
from starnav.generate import main as generate

REPO = Path(__file__).resolve().parents[1]


def starnav(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "starnav", *args], capture_output=True, text=True, timeout=300,
                          **{"cwd": REPO, **kw})


def gen_cmd(out: Path, n: int, *extra: str) -> list[str]:
    return [sys.executable, "-m", "starnav", "gen", "--n", str(n), "--resolution", "32", "--out", str(out), "--quiet", *extra]


def listing(root: Path) -> dict[str, int]:
    """Every file under a dataset folder (temporaries too) with its size."""
    return {str(p.relative_to(root)): p.stat().st_size for p in sorted(root.rglob("*")) if p.is_file()}


def assert_sound(out: Path, n: int) -> None:
    proc = starnav("data", "check", str(out), "--expect", str(n))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"{n} good pairs" in proc.stdout and "0 duplicates" in proc.stdout


# --- 1. a lock on the shard being written -------------------------------------------------------------


@pytest.mark.parametrize("second_by", ["starnav gen", "blender_gen/make.py"])
def test_second_run_on_a_shard_being_written_is_refused_and_leaves_its_files_alone(tmp_path: Path, second_by: str) -> None:
    """A real first run is frozen (SIGSTOP) after its first pair; a real second run on the same folder (``starnav gen``,
    or Blender's ``make.py``, which shares the layout code) must exit 2 in one line naming the folder and change
    no file, temporaries included; the first then completes a sound shard."""
    out = tmp_path / "d"
    n = 300
    first = subprocess.Popen(gen_cmd(out, n), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        deadline = time.monotonic() + 120
        while not (out / "images" / "0000000_bottom.png").exists():
            assert first.poll() is None, first.communicate()
            assert time.monotonic() < deadline, "the first run wrote no pair in 120 s"
            time.sleep(0.002)
        os.kill(first.pid, signal.SIGSTOP)
        # an in-flight temporary of the first run, as its writer names them (starnav.io.atomic.temp_path), for a
        # sample it has yet to write: the frozen run may or may not be inside a write just now
        (out / "images" / f".{n - 1:07d}_top.tmp{first.pid}.png").write_bytes(b"half a PNG")
        before = listing(out)
        assert len([k for k in before if k.endswith(".png") and "tmp" not in k]) < 2 * n, "the first run finished before it was frozen"
        cmd = gen_cmd(out, n)
        if second_by != "starnav gen":  # pip bpy: make.py with Cycles, its default engine
            cmd = [sys.executable, "blender_gen/make.py", "--", *cmd[4:], "--samples", "1"]
        second = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=300)
        assert listing(out) == before, second.stderr  # nothing touched: no temporary removed, no image, label or manifest written
        assert second.returncode == 2, second.stdout + second.stderr
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1 and str(out) in lines[0] and "being written by another run" in lines[0], second.stderr
    finally:
        os.kill(first.pid, signal.SIGCONT)
    stdout, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr
    assert f"wrote {n} pairs" in stdout and "[complete]" in stdout
    assert_sound(out, n)


def test_simultaneous_starts_one_writes_the_shard_the_other_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "d"
    n = 600  # seconds of rendering: far longer than the two starts are apart
    procs = [subprocess.Popen(gen_cmd(out, n), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO) for _ in range(2)]
    results = [(p.wait(timeout=300), *p.communicate()) for p in procs]
    assert sorted(r[0] for r in results) == [0, 2], results
    refused = next(r for r in results if r[0] == 2)
    assert len(refused[2].strip().splitlines()) == 1 and str(out) in refused[2], refused[2]
    assert_sound(out, n)


# --- 3. camera names are not label columns -------------------------------------------------------------


RIG = """name = "two"
[[camera]]
name = "a"
forward = [1, 0, 0]
up = [0, 0, 1]
width = 32
height = 32
hfov_deg = 40.0
[[camera]]
name = "{name}"
forward = [0, 1, 0]
up = [0, 0, 1]
width = 32
height = 32
hfov_deg = 40.0
"""


@pytest.mark.parametrize("name", ["epoch_tdb", "sun_in_view_x", "sun_in_view_a", "split", "qw", "vx", "theta", "index"])
def test_a_camera_named_like_a_label_column_is_refused(tmp_path: Path, capsys, name: str) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG.format(name=name))
    out = tmp_path / "d"
    assert generate(["--n", "1", "--rig", str(rig), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(rig) in err[0] and repr(name) in err[0] and "label column" in err[0], err
    assert not out.exists()


def test_every_column_of_the_labels_and_the_label_table_is_reserved_and_no_camera_is(tmp_path: Path) -> None:
    """The reserved set against what the generator and the trainer really write: the most general label form."""
    from trainer.data import read_labels

    out = tmp_path / "d"
    assert generate(["--n", "2", "--resolution", "32", "--rig", "ecliptic4", "--attitude", "uniform", "--velocity", "uniform:30",
                     "--bodies", "planets", "--epoch-range", "2030-01-01", "2031-01-01", "--out", str(out), "--quiet"]) == 0
    with open(out / "labels" / "0000000.csv", newline="") as fh:
        header = next(csv.reader(fh))
    cameras = ("top", "bottom", "fore", "aft")
    table = list(read_labels(out).columns)
    assert {"epoch_tdb", "vx", "sun_in_view_top", "split"} <= set(header) | set(table)
    for column in set(header) | set(table):
        assert reserved_column(column) == (column not in cameras), column


# --- 4. a rerun repairs what is broken ----------------------------------------------------------------


def test_rerun_re_renders_a_truncated_image_an_empty_image_and_nan_labels(tmp_path: Path, capsys) -> None:
    out = tmp_path / "d"
    args = ["--n", "6", "--resolution", "32", "--out", str(out)]
    assert generate(args + ["--quiet"]) == 0
    images, labels = out / "images", out / "labels" / "0000000.csv"
    good = {p.name: p.read_bytes() for p in images.iterdir()}
    good_labels = labels.read_text()
    top1 = images / "0000001_top.png"
    top1.write_bytes(good[top1.name][: len(good[top1.name]) // 2])  # truncated
    (images / "0000003_bottom.png").write_bytes(b"")  # empty
    lines = good_labels.splitlines()
    fields = lines[5].split(",")  # sample 4
    fields[1] = "nan"
    lines[5] = ",".join(fields)
    labels.write_text("\n".join(lines) + "\n")
    capsys.readouterr()
    assert generate(args) == 0
    log = capsys.readouterr().out
    assert "3 done before, 3 to render" in log, log
    assert "re-rendering sample 1: 0000001_top.png: truncated PNG" in log
    assert "re-rendering sample 3: 0000003_bottom.png: empty file" in log
    assert "re-rendering sample 4: label x=nan is not finite" in log
    assert "(3 rendered now, 3 of them broken before)" in log and "[complete]" in log
    assert labels.read_text() == good_labels  # one row per sample, the same as the first run's
    assert {p.name: p.read_bytes() for p in images.iterdir()} == good
    assert_sound(out, 6)


def test_rerun_re_renders_a_truncated_exr(tmp_path: Path, capsys) -> None:
    out = tmp_path / "d"
    args = ["--n", "2", "--resolution", "32", "--exr", "--out", str(out)]
    assert generate(args + ["--quiet"]) == 0
    exr = out / "images" / "0000001_top.exr"
    whole = exr.read_bytes()
    exr.write_bytes(whole[:-16])
    capsys.readouterr()
    assert generate(args) == 0
    log = capsys.readouterr().out
    assert "re-rendering sample 1: 0000001_top.exr: truncated OpenEXR" in log and "(1 rendered now, 1 of them broken before)" in log
    assert hashlib.sha256(exr.read_bytes()).digest() == hashlib.sha256(whole).digest()


# --- 5. outputs refused before the work ---------------------------------------------------------------


def test_empty_out_is_refused(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    assert generate(["--n", "1", "--resolution", "32", "--out", ""]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "empty" in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_solve_refuses_an_unwritable_output_before_solving(tmp_path: Path) -> None:
    data = tmp_path / "d"
    assert generate(["--n", "2", "--resolution", "64", "--out", str(data), "--quiet"]) == 0
    csv_out, json_out = tmp_path / "poses.csv", tmp_path / "no" / "such" / "summary.json"
    proc = starnav("solve", str(data), "--out", str(csv_out), "--json", str(json_out), "--quiet")
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and f"--json {json_out}: cannot write there" in err[0], proc.stderr
    assert not csv_out.exists()  # refused before the solve: nothing was written
    folder_as_out = starnav("solve", str(data), "--out", str(tmp_path), "--quiet")
    assert folder_as_out.returncode == 2 and f"--out {tmp_path}: is a folder" in folder_as_out.stderr, folder_as_out.stderr


def test_a_raw_dataset_passes_the_check_and_resumes_without_re_rendering(tmp_path: Path, capsys) -> None:
    """--raw writes 16-bit grey PNGs (the ADU): neither the check nor a resume may take them for broken 8-bit files."""
    out = tmp_path / "d"
    args = ["--n", "2", "--resolution", "32", "--sensor", "startracker", "--raw", "--out", str(out)]
    assert generate(args + ["--quiet"]) == 0
    capsys.readouterr()
    assert generate(args) == 0
    assert "(0 rendered now)" in capsys.readouterr().out
    assert_sound(out, 2)


# --- 2. input files identified by content -------------------------------------------------------------


def _rig_file(path: Path, hfov: float = 40.0) -> Path:
    path.write_text(RIG.format(name="b").replace("hfov_deg = 40.0", f"hfov_deg = {hfov}"))
    return path


def _error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if not line.startswith("warning:")]


def test_the_same_rig_under_a_relative_an_absolute_path_or_a_copy_is_one_input(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    _rig_file(tmp_path / "rig.toml")
    (tmp_path / "copies").mkdir()
    (tmp_path / "copies" / "same.toml").write_bytes((tmp_path / "rig.toml").read_bytes())
    base = ["--n", "2", "--resolution", "32", "--out", "d", "--quiet"]
    for offset, rig in (("0", "rig.toml"), ("2", str(tmp_path / "rig.toml")), ("4", "copies/same.toml")):
        assert generate(base + ["--offset", offset, "--rig", rig]) == 0, capsys.readouterr().err
    assert_sound(tmp_path / "d", 6)


def _sensor_case(tmp_path: Path, edit: bool) -> tuple[list[str], Path]:
    path = tmp_path / "sensor.toml"
    path.write_text(f'base = "startracker"\nread_noise_e = {300.0 if edit else 30.0}\n')
    return ["--sensor", str(path)], path


def _randomize_case(tmp_path: Path, edit: bool) -> tuple[list[str], Path]:
    path = tmp_path / "rand.toml"
    path.write_text(f"read_noise_e = {{uniform = [1.0, {300.0 if edit else 30.0}]}}\n")
    return ["--sensor", "startracker", "--randomize", str(path)], path


def _catalog_case(tmp_path: Path, edit: bool) -> tuple[list[str], Path]:
    from catalogs.loader import DEFAULT_TABLE

    path = tmp_path / "stars.csv"
    lines = DEFAULT_TABLE.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[: len(lines) // 2] if edit else lines))  # the catalogue cut to half
    return ["--catalog", str(path)], path


def _rig_case(tmp_path: Path, edit: bool) -> tuple[list[str], Path]:
    path = _rig_file(tmp_path / "rig.toml", 30.0 if edit else 60.0)  # the 60 -> 30 deg
    return ["--rig", str(path)], path


@pytest.mark.parametrize("field, case", [("rig", _rig_case), ("sensor", _sensor_case), ("randomize", _randomize_case),
                                         ("catalog", _catalog_case)])
def test_an_input_file_edited_between_shards_is_refused_and_data_check_notices(tmp_path: Path, capsys, field: str, case) -> None:
    out = tmp_path / "d"
    base = ["--n", "2", "--resolution", "32", "--out", str(out), "--quiet"]
    args, path = case(tmp_path, edit=False)
    assert generate(base + args) == 0, capsys.readouterr().err
    args, path = case(tmp_path, edit=True)
    capsys.readouterr()
    assert generate(base + args + ["--offset", "2"]) == 2
    err = _error_lines(capsys.readouterr().err)
    assert len(err) == 1 and f"{field} file {path} changed since shard 0 was written (sha256 " in err[0], err
    assert not (out / "labels" / "0000002.csv").exists()
    check = starnav("data", "check", str(out))
    assert check.returncode != 0 and f"{path}: {field} file changed since shard 0 was written" in check.stdout, check.stdout


def test_a_dataset_made_with_a_relative_rig_path_solves_from_any_folder(tmp_path: Path) -> None:
    """``gen --rig rig.toml`` in one folder, ``solve`` and ``data check`` from another: the dataset is read through
    the rig file's recorded absolute path (it was ``--rig rig.toml: no such rig file`` from the other folder)."""
    made, elsewhere = tmp_path / "made", tmp_path / "elsewhere"
    made.mkdir()
    elsewhere.mkdir()
    _rig_file(made / "rig.toml")
    data = tmp_path / "d"
    gen = starnav("gen", "--n", "2", "--resolution", "32", "--rig", "rig.toml", "--out", str(data), "--quiet", cwd=made)
    assert gen.returncode == 0, gen.stderr
    for args in (("data", "check", str(data)), ("solve", str(data))):
        proc = starnav(*args, cwd=elsewhere)
        assert proc.returncode == 0, (args, proc.stderr)
    from starnav.data.check import check_dataset

    assert check_dataset(data).config["rig"] == str((made / "rig.toml").resolve())


def test_a_moved_rig_file_is_checked_where_readers_fall_back_to(tmp_path: Path) -> None:
    """The recorded absolute rig file is gone and another ``rig.toml`` stands at the given relative path: ``data
    check`` and ``solve`` refuse it by content (they would have read the other file unchecked)."""
    made = tmp_path / "made"
    made.mkdir()
    _rig_file(made / "rig.toml")
    data = tmp_path / "d"
    gen = starnav("gen", "--n", "2", "--resolution", "32", "--rig", "rig.toml", "--out", str(data), "--quiet", cwd=made)
    assert gen.returncode == 0, gen.stderr
    moved = tmp_path / "moved"
    moved.mkdir()
    (made / "rig.toml").rename(moved / "rig.toml")
    other = tmp_path / "other"
    other.mkdir()
    _rig_file(other / "rig.toml", hfov=30.0)
    for args in (("data", "check", str(data)), ("solve", str(data))):
        proc = starnav(*args, cwd=other)
        assert proc.returncode != 0 and "rig file changed" in proc.stderr + proc.stdout, (args, proc.stdout, proc.stderr)


def test_a_changed_input_file_is_refused_even_when_bad_rows_are_skipped(tmp_path: Path) -> None:
    """The trainer's ``--skip-bad`` drops bad rows; a changed rig file is not a bad row (every row is read through it):
    ``load_checked`` refuses it in one line whatever ``skip_bad`` says."""
    from starnav.data.check import load_checked
    from starnav.errors import DatasetError

    rig = _rig_file(tmp_path / "rig.toml")
    data = tmp_path / "d"
    gen = starnav("gen", "--n", "2", "--resolution", "32", "--rig", str(rig), "--out", str(data), "--quiet")
    assert gen.returncode == 0, gen.stderr
    _rig_file(rig, hfov=30.0)
    with pytest.raises(DatasetError, match="rig file changed since shard 0") as err:
        load_checked(data, skip_bad=True, log=lambda _m: None)
    assert "\n" not in str(err.value)
