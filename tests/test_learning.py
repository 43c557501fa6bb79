"""Issue 14: new --arch models learn on real renders, online data, exact yaw augmentation, the dataset API."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from starnav.cli.main import cli
from starnav.generate import main as generate
from starnav.probe.poses import Pose, sample_pose
from trainer import targets
from trainer.data import InputSpec, PairDataset, StarnavDataset, read_labels
from trainer.model import build_model
from trainer.online import ONLINE_BASE, OnlineDataset, parse_online
from trainer.stars import load_star_pair, pair_tables, rotate_images, rotate_stars

REPO = Path(__file__).resolve().parents[1]


def make_dataset(out: Path, n: int, resolution: int, offset: int = 0, *extra: str) -> Path:
    assert generate(["--engine", "reference", "--n", str(n), "--offset", str(offset), "--out", str(out),
                     "--resolution", str(resolution), "--quiet", *extra]) == 0
    return out


@pytest.fixture(scope="module")
def data64(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("d64") / "data", 40, 64)


def _samples(root: Path):
    from starnav.data.check import load_checked

    return load_checked(root, log=lambda _m: None).samples


@pytest.mark.parametrize("arch,stars", [("stars_pointnet", 48), ("stars_fourier", 48), ("coord_resnet18", 0)])
def test_each_new_arch_learns_on_real_renders(data64, arch, stars):
    """A few Adam steps on 16 real pairs: the training loss falls to well under its start."""
    torch.manual_seed(0)
    torch.set_num_threads(1)
    samples = _samples(data64)[:16]
    spec = InputSpec("png", 64, 1, "sum", 3, stars=stars)
    ds = PairDataset(samples, spec, "yaw", 100.0)
    x = torch.stack([ds[i][0] for i in range(len(ds))])
    y = ds.targets
    model = build_model(arch, 3, 4)
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    losses = []
    for _ in range(30 if stars else 12):
        loss = torch.nn.functional.mse_loss(model(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert min(losses[-3:]) < 0.5 * losses[0], losses


@pytest.fixture(scope="module")
def data128(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("d128") / "data", 160, 128)


def test_stars_phase_fits_the_pose_on_real_renders(data128):
    """Closed-form fit on 120 real 128 px pairs; on the 40 others the pose is checked against the generator's labels."""
    torch.set_num_threads(1)
    samples = _samples(data128)
    ds = PairDataset(samples, InputSpec("png", 128, 1, "sum", 3, stars=512), "yaw", 100.0)
    x = torch.stack([ds[i][0] for i in range(len(ds))])
    y = ds.targets
    model = build_model("stars_phase", 3, 4)
    untrained = float(torch.nn.functional.mse_loss(model(x[:120]), y[:120]))
    model.accumulate(x[:120], y[:120])
    model.solve()
    assert float(torch.nn.functional.mse_loss(model(x[:120]), y[:120])) < 1e-3 * untrained
    out = model(x[120:]).numpy()
    held = [samples[i] for i in range(120, len(samples))]
    true_x, true_z, true_yaw = (np.array([getattr(s, k) for s in held]) for k in ("x", "z", "yaw_deg"))
    pos_err = np.hypot(out[:, 0] * 100.0 - true_x, out[:, 1] * 100.0 - true_z)  # 1e6 km
    yaw_err = targets.yaw_error_deg(np.degrees(np.arctan2(out[:, 3], out[:, 2])), true_yaw)
    baseline = np.sqrt(np.mean((true_x - true_x.mean()) ** 2 + (true_z - true_z.mean()) ** 2))
    assert np.sqrt(np.mean(pos_err ** 2)) < min(5.0, baseline / 10), (pos_err, baseline)
    assert yaw_err.mean() < 0.5 and yaw_err.max() < 3.0, yaw_err


def test_stars_phase_gives_no_confident_position_on_the_real_sky(tmp_path):
    """Hipparcos distances: no position signal, so the fit uses no position rung and predicts the training mean."""
    torch.set_num_threads(1)
    root = make_dataset(tmp_path / "phys", 160, 128, 0, "--preset", "physical")
    samples = _samples(root)
    ds = PairDataset(samples, InputSpec("png", 128, 1, "sum", 3, stars=512), "yaw", 100.0)
    x = torch.stack([ds[i][0] for i in range(len(ds))])
    model = build_model("stars_phase", 3, 4)
    model.accumulate(x[:120], ds.targets[:120])
    model.solve()
    assert model.rungs()["x"] == 0 and model.rungs()["z"] == 0, model.rungs()
    out = model(x[120:]).numpy()
    train_mean = ds.targets[:120, :2].double().mean(0).numpy()
    assert np.allclose(out[:, :2], train_mean[None], atol=1e-6)
    held = samples[120:]
    yaw_err = targets.yaw_error_deg(np.degrees(np.arctan2(out[:, 3], out[:, 2])), np.array([s.yaw_deg for s in held]))
    assert yaw_err.mean() < 0.5, yaw_err  # attitude is as sharp as on the sphere


def test_stars_phase_trains_and_evaluates_from_the_command_line(data128, tmp_path):
    """`starnav train --arch stars_phase`: a fixed folder gives the same fit every epoch; eval beats the baseline."""
    import json

    run = tmp_path / "run"
    res = CliRunner().invoke(cli, ["train", str(data128), "--out", str(run), "--arch", "stars_phase", "--epochs", "2",
                                   "--workers", "0", "--no-progress"])
    assert res.exit_code == 0, res.output
    rows = (run / "metrics.csv").read_text().splitlines()
    head = rows[0].split(",")
    val = [float(r.split(",")[head.index("val_loss")]) for r in rows[1:]]
    assert len(val) == 2 and val[1] == pytest.approx(val[0], rel=1e-6), val
    res = CliRunner().invoke(cli, ["eval", str(run), str(data128), "--split", "all"])
    assert res.exit_code == 0, res.output
    rep = json.loads((run / "report.json").read_text())
    assert rep["position_rmse_km"] < rep["baseline_position_rmse_km"] / 10, rep
    assert rep["yaw_mae_deg"] < 1.0, rep


def test_star_lists_are_detections_not_the_truth(data64):
    s = _samples(data64)[0]
    t = load_star_pair(s.top, s.bottom, 64)
    assert t.shape == (2, 64, 4)
    n = int(t[0, :, 3].sum())
    assert 5 < n <= 64
    # sub-pixel centroids inside the field, brightest first
    uv = t[0, :n, :2]
    assert float(uv.abs().max()) <= 1.0
    assert bool((t[0, 1:n, 2] <= t[0, :n - 1, 2] + 1e-6).all())
    frac = (uv * 32 + 32 - 0.5).frac()  # pixel units: detected centroids are not pixel centres
    assert float((frac - frac.mean()).abs().mean()) > 0.05


def test_online_samples_equal_the_files_and_are_deterministic(tmp_path):
    cfg = parse_online("--resolution 64")
    spec = InputSpec("png", 64, 2, "sum", 3)
    ds = OnlineDataset(cfg, 5, spec, "yaw", seed=0)
    assert ds.global_index(0) == ONLINE_BASE
    a, ya, ga = ds[0]
    b, yb, gb = OnlineDataset(cfg, 5, spec, "yaw", seed=0)[0]
    assert torch.equal(a, b) and torch.equal(ya, yb) and ga == gb == ONLINE_BASE
    assert ds.global_index(5) == ONLINE_BASE + 5  # epoch 1, item 0: a fresh sample
    assert not torch.equal(ds[5][0], a)
    assert OnlineDataset(cfg, 5, spec, "yaw", seed=1).global_index(0) != ONLINE_BASE
    # the same index written by `starnav gen` decodes to the very same input and label
    folder = make_dataset(tmp_path / "f", 1, 64, ONLINE_BASE)
    (s,) = _samples(folder)
    f = PairDataset([s], spec, "yaw", 100.0)[0]
    assert torch.equal(f[0], a) and torch.allclose(f[1], ya)
    star_spec = InputSpec("png", 64, 1, "sum", 3, stars=32)
    online_stars = OnlineDataset(cfg, 5, star_spec, "yaw")[0][0]
    assert torch.equal(online_stars, load_star_pair(s.top, s.bottom, 32))


def test_shard_json_configures_online(data64):
    cfg = parse_online(str(data64 / "shards" / "0000000.json"))
    assert cfg.resolution == 64 and cfg.engine == "reference"


def test_yaw90_is_exact_for_images_and_star_lists():
    cfg = parse_online("--resolution 64")
    ds = OnlineDataset(cfg, 1, InputSpec("png", 64, 1, "sum", 3), "yaw")
    p = sample_pose(0, 7)
    for q in (1, 2, 3):
        turned = Pose(p.index, p.x, p.z, p.y, (p.yaw_deg + 90.0 * q) % 360.0)
        top, bottom = (torch.from_numpy(a.astype(np.int32)).permute(2, 0, 1) for a in ds.pixels(p))
        t2, b2 = (torch.from_numpy(a.astype(np.int32)).permute(2, 0, 1) for a in ds.pixels(turned))
        rt, rb = rotate_images(top, bottom, q)
        assert int((rt - t2).abs().max()) <= 1 and int((rb - b2).abs().max()) <= 1
        # star lists: turning the list = the list of the turned probe (exact on the catalogue's projection) ...
        from starnav.sky.stars import load_sky
        from starnav.solve.compare import project_catalogue
        from trainer.stars import table_from_detections

        sky = load_sky(cfg)
        for a_pose, b_pose in ((p, turned),):
            pa, pb_ = (project_catalogue(sky, a_pose, cam, 64, cfg.fov_deg) for cam in ("top", "bottom"))
            qa, qb = (project_catalogue(sky, b_pose, cam, 64, cfg.fov_deg) for cam in ("top", "bottom"))
            s1 = rotate_stars(torch.from_numpy(np.stack([table_from_detections(x.col, x.row, x.flux, 64, 600) for x in (pa, pb_)])), q)
            s2 = torch.from_numpy(np.stack([table_from_detections(x.col, x.row, x.flux, 64, 600) for x in (qa, qb)]))
            assert torch.allclose(s1, s2, atol=1e-5)
        # ... and detecting in the turned image mostly agrees (the detector splits blends in raster order)
        pt, pb = ds.pixels(p)
        d1 = rotate_stars(pair_tables(pt, pb, 400), q)
        d2 = pair_tables(np.ascontiguousarray(np.rot90(pt, q)), np.ascontiguousarray(np.rot90(pb, -q)), 400)
        for cam in (0, 1):
            a = d1[cam][d1[cam, :, 3] > 0, :2].numpy()
            b = d2[cam][d2[cam, :, 3] > 0, :2].numpy()
            d = np.abs(a[:, None, :] - b[None, :, :]).max(-1).min(1) * 32  # px
            assert np.mean(d < 1e-4) > 0.25 and np.mean(d < 0.25) > 0.6


def test_augmented_label_follows_the_turn(data64):
    samples = _samples(data64)[:8]
    spec = InputSpec("png", 64, 1, "sum", 3)
    plain = PairDataset(samples, spec, "yaw", 100.0)
    aug = PairDataset(samples, spec, "yaw", 100.0, augment="yaw90", seed=3)
    turned = 0
    for j in range(8, 16):  # epoch 1
        x, y, idx = aug[j]
        x0, y0, _ = plain[j - 8]
        _, _, yaw = targets.decode(y[None].numpy(), "yaw", 100.0)
        _, _, yaw0 = targets.decode(y0[None].numpy(), "yaw", 100.0)
        q = round(((yaw[0] - yaw0[0]) % 360.0) / 90.0) % 4
        assert abs(((yaw[0] - yaw0[0]) % 360.0) - 90.0 * q) < 1e-3
        if q:
            turned += 1
            assert not torch.equal(x, x0)
        assert torch.allclose(y[:2], y0[:2])  # position unchanged
    assert turned >= 3


def test_starnav_dataset_api(data64):
    df = read_labels(data64)
    assert len(df) == 40 and {"index", "x", "z", "y", "yaw_deg", "theta", "top", "bottom", "split"} <= set(df.columns)
    parts = {s: StarnavDataset(data64, split=s, image_size=32) for s in ("train", "val", "test")}
    assert sum(len(d) for d in parts.values()) == 40
    assert sorted(int(i) for d in parts.values() for i in (s.index for s in d.samples)) == sorted(df["index"])
    assert len(read_labels(data64, split="val")) == len(parts["val"])
    img, lab = parts["train"][0]
    assert img.shape == (3, 64, 32) and img.dtype == torch.float32
    row = df[df["index"] == int(lab["index"])].iloc[0]
    assert float(lab["x"]) == pytest.approx(row["x"]) and float(lab["yaw_deg"]) == pytest.approx(row["yaw_deg"])
    full, _ = StarnavDataset(data64, split="train")[0]
    assert full.shape == (3, 128, 64) and float(full.sum()) == pytest.approx(float(img.sum()), rel=1e-5)  # area sum
    dec = parts["train"].decode(lab["target"][None])
    assert dec["x"][0] == pytest.approx(row["x"], rel=1e-5) and dec["yaw_deg"][0] == pytest.approx(row["yaw_deg"], abs=1e-3)
    stars, _ = StarnavDataset(data64, split="test", stars=20)[0]
    assert stars.shape == (2, 20, 4)
    loader = torch.utils.data.DataLoader(parts["train"], batch_size=4)
    xb, lb = next(iter(loader))
    assert xb.shape == (4, 3, 64, 32) and lb["target"].shape == (4, 4)
    from trainer.errors import TrainerError

    with pytest.raises(TrainerError, match="split"):
        StarnavDataset(data64, split="holdout")
    with pytest.raises(TrainerError, match="image-size"):
        StarnavDataset(data64, image_size=48)


def test_online_training_run_mixes_folder_and_evaluates(tmp_path):
    run = tmp_path / "run"
    res = CliRunner().invoke(cli, ["train", "--online", "--resolution 64", "--heldout", "40", "--online-samples", "24",
                                   "--out", str(run), "--arch", "stars_fourier", "--stars", "32", "--epochs", "2",
                                   "--batch-size", "8", "--workers", "0", "--augment", "yaw90", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert (run / "heldout" / "labels").is_dir() and (run / "best.pt").is_file()
    assert len((run / "metrics.csv").read_text().splitlines()) == 3
    res = CliRunner().invoke(cli, ["eval", str(run), str(run / "heldout"), "--split", "test"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(cli, ["predict", str(run), str(run / "heldout"), "--split", "test", "--json"])
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize("args,must", [
    (["--online", "--resolution 7"], "--online"),
    (["--online", "no/such/shard.json"], "no such shard JSON"),
    (["--online", "--engine cycles"], "reference engine"),
    ([], "DATA_DIR"),
    (["DATA", "--arch", "efficientnet_b0", "--norm", "group"], "--norm group"),
    (["DATA", "--arch", "stars_fourier", "--weights", "imagenet"], "ImageNet"),
    (["DATA", "--stars", "2"], "--stars"),
    (["DATA", "--arch", "stars_phase", "--target", "theta"], "--target yaw"),
    (["DATA", "--time-limit", "0"], "--time-limit"),
])
def test_user_mistakes_are_one_line(data64, tmp_path, args, must):
    args = [str(data64) if a == "DATA" else a for a in args]
    r = subprocess.run([sys.executable, "-m", "trainer", *args, "--out", str(tmp_path / "r"), "--epochs", "1",
                        "--workers", "0", "--no-progress"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert must in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
