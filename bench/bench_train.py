"""Training and inference samples/s of the trainer's networks, and the data loader's rate alone, side by side.

    python bench/bench_train.py            # resnet18 + resnet50 at 128 and 512 px per camera (a few minutes on 2 cores)
    python bench/bench_train.py --quick    # smoke run: resnet18 at 64 px, one timed step each
    python bench/bench_train.py --device cuda --archs resnet50 --sizes 512 --batch-size 12   # the seed's full size

Images come from the numpy reference renderer into a temporary dataset, are read
through the trainer's own PairDataset (PNG decode, stacking 3 x 2H x W), and fed
to the trainer's own build_model.  Each figure is timed over whole steps for at
least --seconds (after one warm-up step).  Prints the command and the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from torch.utils.data import DataLoader  # noqa: E402

from starnav.data.check import check_dataset  # noqa: E402
from starnav.generate import main as generate  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402
from trainer.data import InputSpec, PairDataset  # noqa: E402
from trainer.infer import autocast  # noqa: E402
from trainer.model import build_model  # noqa: E402


def machine() -> str:
    """The machine line plus torch's build, threads and GPU."""
    gpu = f", GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ""
    return f"{describe_machine()}, torch {torch.__version__} ({torch.get_num_threads()} threads){gpu}"


def timed(step, min_seconds: float, min_steps: int, device: torch.device, warmup: int = 2) -> tuple[float, int]:
    """Mean seconds per step over at least min_steps steps and min_seconds, after warm-up steps."""
    for _ in range(warmup):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0, n = time.perf_counter(), 0
    while n < min_steps or time.perf_counter() - t0 < min_seconds:
        step()
        n += 1
    if device.type == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - t0) / n, n


def make_data(root: Path, size: int, n: int) -> PairDataset:
    out = root / f"d{size}"
    if not out.exists():
        assert generate(["--engine", "reference", "--n", str(n), "--out", str(out), "--resolution", str(size), "--quiet"]) == 0
    check = check_dataset(out)
    spec = InputSpec(kind="png", resolution=size, factor=1, method="sum", channels=3)
    return PairDataset(check.samples, spec, "yaw", float(check.config["position_range"]))


def loader_rate(ds: PairDataset, batch: int, workers: int, min_seconds: float) -> float:
    loader = DataLoader(ds, batch_size=batch, shuffle=True, num_workers=workers, persistent_workers=workers > 0)
    it = iter(loader)
    next(it)
    t0, n = time.perf_counter(), 0
    while n < len(ds) or time.perf_counter() - t0 < min_seconds:
        try:
            x, _, _ = next(it)
        except StopIteration:
            it = iter(loader)
            continue
        n += len(x)
    return n / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke run: resnet18, 64 px, one timed step")
    p.add_argument("--archs", default="resnet18,resnet50")
    p.add_argument("--sizes", default="128,512", help="px per camera (the input is 3 x 2S x S)")
    p.add_argument("--batch-size", type=int, default=12, help="batch for every model figure (default 12, the seed's)")
    p.add_argument("--seconds", type=float, default=4.0, help="least time per figure (default 4 s)")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--workers", default="0,2", help="loader worker counts to time (default 0,2)")
    p.add_argument("--json", default=None, help="also write the results to this file")
    a = p.parse_args(argv)
    if a.quick:
        a.archs, a.sizes, a.seconds, a.batch_size, a.workers = "resnet18", "64", 0.0, 4, "0"
    device = torch.device(a.device)
    archs = a.archs.split(",")
    sizes = [int(s) for s in a.sizes.split(",")]
    workers = [int(w) for w in a.workers.split(",")]
    amp = device.type == "cuda"
    print("command:", " ".join([os.path.basename(sys.executable), *sys.argv]))
    print("machine:", machine())
    load = os.getloadavg()[0]
    print(f"load average at start: {load:.2f}" + ("  (WARNING: the machine is busy; figures will be low)" if load > 0.7 else ""))
    print(f"batch {a.batch_size}, >= {a.seconds:g} s per figure, device {device}{' (bf16 autocast)' if amp else ''}")
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in sizes:
            ds = make_data(Path(tmp), size, n=max(2 * a.batch_size, 24))
            for w in workers:
                rate = loader_rate(ds, a.batch_size, w, a.seconds)
                results.append({"what": "loader", "arch": "-", "size": size, "workers": w, "samples_s": rate})
                print(f"  loader  {size:4d} px  workers={w}: {rate:8.1f} samples/s", flush=True)
            x = torch.stack([ds[i][0] for i in range(a.batch_size)]).to(device)
            y = torch.stack([ds[i][1] for i in range(a.batch_size)]).to(device)
            for arch in archs:
                torch.manual_seed(0)
                model = build_model(arch, 3, 4).to(device)
                opt = torch.optim.Adam(model.parameters(), lr=1e-3)

                def train_step(model=model, opt=opt, x=x, y=y) -> None:
                    model.train()
                    opt.zero_grad(set_to_none=True)
                    with autocast(device, amp):
                        out = model(x)
                    F.mse_loss(out.float(), y).backward()
                    opt.step()

                @torch.no_grad()
                def infer_step(model=model, x=x) -> None:
                    model.eval()
                    with autocast(device, amp):
                        model(x)

                for what, step in (("train", train_step), ("infer", infer_step)):
                    sec, n = timed(step, a.seconds, 1 if a.quick else 2, device, 1 if a.quick or size >= 512 else 2)
                    rate = a.batch_size / sec
                    results.append({"what": what, "arch": arch, "size": size, "workers": None, "samples_s": rate,
                                    "steps": n, "seconds_per_step": sec})
                    print(f"  {what:6s}  {size:4d} px  {arch:9s}: {rate:8.2f} samples/s  ({sec:.3f} s/step of {a.batch_size}, {n} steps)",
                          flush=True)
    print()
    print(f"{'what':8s} {'arch':10s} {'px/camera':>9s} {'input':>12s} {'samples/s':>10s}")
    for r in results:
        label = r["what"] + (f" w={r['workers']}" if r["what"] == "loader" else "")
        print(f"{label:8s} {r['arch']:10s} {r['size']:9d} {'3x%dx%d' % (2 * r['size'], r['size']):>12s} {r['samples_s']:10.2f}")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps({"command": sys.argv, "machine": machine(), "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
