"""The trainer on any rig: 6-D rotation targets, full-pose errors, real runs on general-label datasets (CPU)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from starnav.cli.main import cli
from starnav.generate import main as generate
from trainer import fullpose

FULL_KEYS = {"position_rmse_km", "x_rmse_km", "z_rmse_km", "y_rmse_km", "attitude_error_median_deg",
             "attitude_error_p95_deg", "velocity_rmse_kms", "baseline_position_rmse_km",
             "baseline_attitude_error_median_deg", "baseline_velocity_rmse_kms", "n", "split", "distance_model", "rig"}


def random_quats(n: int, seed: int) -> np.ndarray:
    """Uniform unit quaternions (normalised 4-D Gaussians: Haar measure on SO(3))."""
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def rodrigues(q: np.ndarray) -> np.ndarray:
    """Rotation matrix from a unit quaternion via its axis and angle (Rodrigues' formula), not via frames."""
    w, v = q[0], q[1:]
    angle = 2.0 * math.atan2(np.linalg.norm(v), w)
    axis = v / np.linalg.norm(v) if np.linalg.norm(v) > 0 else np.array([1.0, 0.0, 0.0])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def quat_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between attitudes from quaternions alone: 2 acos |a . b|."""
    return np.degrees(2.0 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=1)), 0.0, 1.0)))


def test_rot6d_round_trip_matches_rodrigues():
    q = random_quats(200, 1)
    truth = {"x": np.zeros(200), "z": np.zeros(200), "y": np.zeros(200), "quat": q,
             "rot": fullpose.quats_to_matrices(q)}
    assert np.allclose(truth["rot"], np.stack([rodrigues(v) for v in q]), atol=1e-12)
    scales = fullpose.FullPoseScales(100.0, 1.0, False)
    out = fullpose.decode(fullpose.encode(truth, scales), scales)
    assert quat_angle_deg(out["quat"], q).max() < 1e-4  # float32 targets
    assert np.allclose(np.abs(np.sum(out["quat"] * q, axis=1)), 1.0, atol=1e-6)


def test_gram_schmidt_gives_proper_rotations_for_any_output():
    six = np.random.default_rng(2).normal(size=(500, 6)) * 3.0
    six[0] = 0.0  # degenerate: nothing
    six[1, 3:] = 2.0 * six[1, :3]  # degenerate: parallel columns
    m = fullpose.matrices_from_rot6d(six)
    assert np.allclose(np.einsum("nji,njk->nik", m, m), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(m), 1.0, atol=1e-12)
    # the first column is the first output's direction; the second lies in the plane of both
    a1 = six[2:, :3] / np.linalg.norm(six[2:, :3], axis=1, keepdims=True)
    assert np.allclose(m[2:, :, 0], a1, atol=1e-12)
    assert np.allclose(np.einsum("ni,ni->n", np.cross(six[2:, :3], six[2:, 3:]), m[2:, :, 1]), 0.0, atol=1e-9)


def test_attitude_error_matches_the_quaternion_formula():
    a, b = random_quats(300, 3), random_quats(300, 4)
    got = fullpose.attitude_error_deg(fullpose.quats_to_matrices(a), fullpose.quats_to_matrices(b))
    assert np.allclose(got, quat_angle_deg(a, b), atol=1e-5)
    assert got.min() >= 0 and got.max() <= 180


def test_baseline_is_the_chordal_mean_and_uniform_attitudes_give_132_deg():
    r0 = rodrigues(np.array([0.8, 0.2, -0.5, 0.26]) / np.linalg.norm([0.8, 0.2, -0.5, 0.26]))
    rng = np.random.default_rng(5)
    small = np.stack([r0 @ rodrigues(np.r_[1.0, rng.normal(0, 0.02, 3)] / np.linalg.norm(np.r_[1.0, rng.normal(0, 0.02, 3)]))
                      for _ in range(400)])
    assert fullpose.attitude_error_deg(fullpose.chordal_mean(small)[None], r0[None])[0] < 0.5
    q = random_quats(4000, 6)
    true = {"x": np.zeros(4000), "z": np.zeros(4000), "y": np.zeros(4000), "quat": q, "rot": fullpose.quats_to_matrices(q)}
    m = fullpose.baseline_metrics(fullpose.baseline_of(true), true)
    # Haar measure: P(angle <= t) = (t - sin t) / pi, whose median is 132.35 deg
    assert abs(m["baseline_attitude_error_median_deg"] - 132.35) < 3.0, m


def _starnav(*args: object, code: int = 0):
    res = CliRunner().invoke(cli, [str(a) for a in args], prog_name="starnav")
    assert res.exit_code == code, (res.output, res.stderr, res.exception)
    return res


@pytest.fixture(scope="module")
def odd_rig_data(tmp_path_factory) -> Path:
    """A three-camera rig of non-square cameras (one distorted) at odd mounts, cone attitudes, sampled velocity."""
    root = tmp_path_factory.mktemp("odd")
    rig = root / "rig.toml"
    rig.write_text('name = "odd3"\n'
                   '[[camera]]\nname = "nav"\nforward = [0.3, -0.4, 0.87]\nup = [0, 1, 0.2]\nwidth = 64\nheight = 48\n'
                   'hfov_deg = 40.0\nk1 = -0.06\np1 = 0.002\n'
                   '[[camera]]\nname = "side"\nforward = [1, 0, 0]\nup = [0, 0, 1]\nwidth = 64\nheight = 48\nhfov_deg = 40.0\n'
                   '[[camera]]\nname = "back"\nforward = [0, -1, -0.2]\nup = [0, 0, 1]\nwidth = 64\nheight = 48\nhfov_deg = 40.0\n')
    out = root / "data"
    assert generate(["--rig", str(rig), "--attitude", "cone:270,66.56,30", "--velocity", "uniform:30", "--n", "32",
                     "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def odd_run(odd_rig_data, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "odd"
    _starnav("train", odd_rig_data, "--out", run, "--arch", "resnet18", "--epochs", "2", "--batch-size", "8",
             "--image-size", "32", "--workers", "0", "--device", "cpu")
    return run


def test_any_rig_trains_on_the_full_pose_and_reports_it(odd_run, odd_rig_data):
    cfg = json.loads((odd_run / "config.json").read_text())
    assert cfg["meta"]["target"] == "rot6d" and cfg["meta"]["codec"]["outputs"] == 12
    assert cfg["meta"]["input"]["cameras"] == ["nav", "side", "back"]
    with open(odd_run / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["epoch"]) for r in rows] == [1, 2] and "val_attitude_median_deg" in rows[0] and "val_velocity_rmse_kms" in rows[0]
    res = _starnav("eval", odd_run, odd_rig_data, "--split", "all", "--device", "cpu")
    report = json.loads((odd_run / "report.json").read_text())
    assert FULL_KEYS <= set(report) and report["n"] == 32 and report["rig"].endswith("rig.toml")
    assert "attitude error median" in res.output
    # the report's errors, recomputed from the predictions CSV and the labels with other formulas
    with open(odd_run / "predictions_all.csv", newline="") as fh:
        pred = {int(r["index"]): r for r in csv.DictReader(fh)}
    with open(next((odd_rig_data / "labels").glob("*.csv")), newline="") as fh:
        labels = {int(r["index"]): r for r in csv.DictReader(fh)}
    assert set(pred) == set(labels)
    idx = sorted(labels)
    qt = np.array([[float(labels[i][k]) for k in ("qw", "qx", "qy", "qz")] for i in idx])
    qp = np.array([[float(pred[i][f"{k}_pred"]) for k in ("qw", "qx", "qy", "qz")] for i in idx])
    assert np.allclose(np.linalg.norm(qp, axis=1), 1.0, atol=1e-9)
    err = quat_angle_deg(qp, qt)
    assert report["attitude_error_median_deg"] == pytest.approx(float(np.median(err)), abs=1e-4)
    dv = np.array([[float(pred[i][f"v{a}_pred"]) - float(labels[i][f"v{a}"]) for a in "xyz"] for i in idx])
    assert report["velocity_rmse_kms"] == pytest.approx(float(np.sqrt(np.mean(np.sum(dv**2, axis=1)))), rel=1e-9)
    d = np.array([[(float(pred[i][f"{a}_pred"]) - float(labels[i][a])) * 1e6 for a in "xzy"] for i in idx])
    assert report["position_rmse_km"] == pytest.approx(float(np.sqrt(np.mean(np.sum(d**2, axis=1)))), rel=1e-9)
    assert (odd_run / "scatter_all.png").stat().st_size > 1000


def test_predict_images_and_folder_agree(odd_run, odd_rig_data):
    index = 5
    images = [odd_rig_data / f"images/{index:07d}_{c}.png" for c in ("nav", "side", "back")]
    one = json.loads(_starnav("predict", odd_run, *images, "--json", "--device", "cpu").stdout)
    many = {p["index"]: p for p in json.loads(_starnav("predict", odd_run, odd_rig_data, "--json", "--device", "cpu").stdout)}
    for key in ("x", "z", "y", "qw", "qx", "qy", "qz", "vx", "vy", "vz"):
        assert one[key] == pytest.approx(many[index][key], rel=1e-5, abs=1e-4), key
    assert one["nav"] == str(images[0]) and one["y_km"] == pytest.approx(one["y"] * 1e6)


def test_stacked_channels_train_the_same_rig(odd_rig_data, tmp_path):
    run = tmp_path / "stacked"
    res = _starnav("train", odd_rig_data, "--out", run, "--arch", "resnet18", "--epochs", "1", "--channels", "9",
                   "--image-size", "32", "--workers", "0", "--device", "cpu")
    assert "input 9x24x32" in res.output
    tiled = json.loads(_starnav("predict", run, odd_rig_data, "--json", "--device", "cpu").stdout)
    assert len(tiled) == 32 and all(abs(math.hypot(p["qw"], p["qx"], p["qy"], p["qz"]) - 1) < 1e-9 for p in tiled)


@pytest.mark.parametrize("args, words", [
    (["--target", "yaw"], "--target yaw"),
    (["--channels", "6"], "use 3 (tiled) or 9 (stacked)"),
    (["--augment", "yaw90"], "--augment yaw90"),
    (["--arch", "stars_pointnet"], "--arch stars_pointnet"),
    (["--image-size", "48"], "--image-size"),
])
def test_options_the_rig_cannot_take_are_one_line(odd_rig_data, tmp_path, args, words):
    res = _starnav("train", odd_rig_data, "--out", tmp_path / "r", "--epochs", "1", "--device", "cpu", *args, code=2)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], res.stderr


def test_a_full_pose_run_refuses_seed_data_and_wrong_image_counts(odd_run, odd_rig_data, tmp_path):
    seed = tmp_path / "seed"
    assert generate(["--n", "4", "--resolution", "32", "--out", str(seed), "--quiet"]) == 0
    res = _starnav("eval", odd_run, seed, "--split", "all", "--device", "cpu", code=2)
    assert len(res.stderr.strip().splitlines()) == 1 and str(seed) in res.stderr
    two = [odd_rig_data / f"images/0000001_{c}.png" for c in ("nav", "side")]
    res = _starnav("predict", odd_run, *two, "--device", "cpu", code=2)
    assert len(res.stderr.strip().splitlines()) == 1 and "NAV.png SIDE.png BACK.png" in res.stderr


@pytest.fixture(scope="module")
def solar_run(tmp_path_factory) -> tuple[Path, Path]:
    """16 solar samples at 256 px (enough stars for the solver) and a one-epoch full-pose run on them at 32 px."""
    root = tmp_path_factory.mktemp("solar_refine")
    data, run = root / "data", root / "run"
    assert generate(["--preset", "solar", "--n", "16", "--resolution", "256", "--out", str(data), "--quiet"]) == 0
    _starnav("train", data, "--out", run, "--arch", "resnet18", "--epochs", "1", "--image-size", "32", "--workers", "0",
             "--device", "cpu", "--time-input")
    return run, data


def test_a_full_pose_run_refines_through_the_solver(solar_run):
    """--refine on a full-pose run: the solver's attitude where it solves, the network's pose where it does not."""
    run, data = solar_run
    _starnav("eval", run, data, "--split", "all", "--refine", "--device", "cpu")
    report = json.loads((run / "report.json").read_text())
    for key in ("hybrid_position_rmse_km", "hybrid_attitude_error_median_deg", "hybrid_success_rate",
                "hybrid_position_fixed_rate"):
        assert key in report, key
    net = {r["index"]: r for r in csv.DictReader(open(run / "predictions_all.csv"))}
    hyb = {r["index"]: r for r in csv.DictReader(open(run / "predictions_hybrid_all.csv"))}
    assert net.keys() == hyb.keys() and len(net) == report["n"]
    cols = ("x_pred", "z_pred", "y_pred", "qw_pred", "qx_pred", "qy_pred", "qz_pred")
    kept = [i for i in net if all(net[i][c] == hyb[i][c] for c in cols)]
    changed = [i for i in net if i not in kept]
    assert changed and len(changed) == round(report["hybrid_success_rate"] * report["n"])  # exactly the solved ones moved
    for i in changed:  # and those to the labels' attitude, far closer than the network's
        assert float(hyb[i]["attitude_error_deg"]) < min(0.05, float(net[i]["attitude_error_deg"]))
    assert 0 < report["hybrid_position_fixed_rate"] <= report["hybrid_success_rate"]
    assert report["hybrid_position_rmse_km"] < report["position_rmse_km"]  # bodies fix some positions outright
    # `starnav predict --refine` gives the same poses, and says which positions the solver fixed and how
    _starnav("predict", run, data, "--split", "all", "--refine", "--out", run / "refined.csv", "--device", "cpu")
    refined = {r["index"]: r for r in csv.DictReader(open(run / "refined.csv"))}
    assert refined.keys() == hyb.keys()
    for i, r in refined.items():
        for c in ("x", "z", "qw", "qx", "qy", "qz"):
            assert float(r[c]) == pytest.approx(float(hyb[i][f"{c}_pred"]), abs=1e-9), (i, c)
        # on the real sky only bodies fix a position (never "stars")
        assert r["position_fix"] in ("bodies", "body+prior", "") and int(r["position_fixed"]) == (r["position_fix"] != "")
    assert sum(int(r["position_fixed"]) for r in refined.values()) == round(report["hybrid_position_fixed_rate"] * report["n"])
    # the same network as `starnav solve --prior RUN`: its quaternions become the yaw-only solver's priors
    res = _starnav("solve", data, "--prior", run, "--out", run / "solve.csv", "--json", run / "solve.json")
    summary = json.loads((run / "solve.json").read_text())
    assert summary["solved"] == report["n"] and "prior window" in res.output


@pytest.fixture(scope="module")
def yaw_rig_data(tmp_path_factory) -> Path:
    """The ecliptic4 rig (four 32 px cameras), yaw-only attitude: general labels the trainer can learn from."""
    out = tmp_path_factory.mktemp("e4") / "data"
    assert generate(["--rig", "ecliptic4", "--n", "200", "--resolution", "32", "--out", str(out), "--quiet"]) == 0
    return out


def test_resnet18_beats_the_mean_baseline_on_attitude_with_four_cameras(yaw_rig_data, tmp_path):
    run = tmp_path / "e4"
    _starnav("train", yaw_rig_data, "--out", run, "--arch", "resnet18", "--epochs", "5", "--batch-size", "16",
             "--workers", "0", "--device", "cpu", "--seed", "0")
    _starnav("eval", run, yaw_rig_data, "--split", "test", "--device", "cpu")
    r = json.loads((run / "report.json").read_text())
    assert r["n"] > 15 and "velocity_rmse_kms" not in r
    assert 60 < r["baseline_attitude_error_median_deg"] < 120  # yaw uniform on [0, 360): about 90 deg for a constant
    assert r["attitude_error_median_deg"] < 0.5 * r["baseline_attitude_error_median_deg"], r
    print(f"\ntiny resnet18, ecliptic4: attitude median {r['attitude_error_median_deg']:.1f} deg vs baseline "
          f"{r['baseline_attitude_error_median_deg']:.1f}")


def test_cached_inputs_train_exactly_as_files(odd_run, odd_rig_data, tmp_path):
    run = tmp_path / "cached"
    res = _starnav("train", odd_rig_data, "--out", run, "--arch", "resnet18", "--epochs", "2", "--batch-size", "8",
                   "--image-size", "32", "--workers", "0", "--device", "cpu", "--cache")
    assert "cached 2" in res.output  # 32 samples less the test split

    def rows(r: Path) -> list[dict[str, str]]:
        with open(r / "metrics.csv", newline="") as fh:
            return [{k: v for k, v in row.items() if k != "seconds"} for row in csv.DictReader(fh)]

    assert rows(run) == rows(odd_run)
