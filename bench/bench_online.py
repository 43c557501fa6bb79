"""Online data throughput against the training step, and the star-list model's cost per sample, on CPU.

    python bench/bench_online.py --threads 2 [--json out.json]

Online loader: samples/s of `trainer.online.OnlineDataset` through a DataLoader (0, 1, 2 workers)
for renders at 128 and 256 px, and at 512 px pooled to 128/256; training: samples/s of one
Adam step of ResNet-18 (paper stem) and coord_resnet18 at that input, batch 12.  Training waits
on rendering only where the loader is slower than the step.  Star lists: detection of both
512 px cameras (starnav.solve.detect.detect_stars) plus the network's forward pass, per sample,
beside the CNNs' forward pass per sample.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))


def loader_rate(ds, workers: int, batches: int, batch: int = 12) -> float:
    dl = DataLoader(ds, batch_size=batch, shuffle=False, num_workers=workers)
    it = iter(dl)
    for _ in range(1 + 2 * workers):  # worker start-up and the prefetched batches not counted
        next(it)
    t = time.perf_counter()
    n = 0
    for _ in range(batches):
        x, _, _ = next(it)
        n += len(x)
    return n / (time.perf_counter() - t)


def train_rate(model, x, y, steps: int) -> float:
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    model.train()
    for k in range(steps + 1):
        if k == 1:
            t = time.perf_counter()
        loss = torch.nn.functional.mse_loss(model(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return steps * len(x) / (time.perf_counter() - t)


@torch.no_grad()
def infer_ms(model, x, reps: int = 3) -> float:
    model.eval()
    model(x)
    t = time.perf_counter()
    for _ in range(reps):
        model(x)
    return (time.perf_counter() - t) / reps / len(x) * 1000


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batches", type=int, default=6)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    from bench_learning import machine

    from trainer.data import InputSpec
    from trainer.model import build_model
    from trainer.online import OnlineDataset, parse_online

    table = [f"command: python bench/bench_online.py {' '.join(sys.argv[1:] if argv is None else argv)}",
             f"machine: {machine()}; torch threads {a.threads}; load average {os.getloadavg()[0]:.2f}", "",
             "| render px | input px | loader 0 / 1 / 2 workers (samples/s) | resnet18 train | coord_resnet18 train | "
             "waits on rendering? |",
             "| --- | --- | --- | --- | --- | --- |"]
    results = []
    y = torch.zeros(12, 4)
    for render, size in ((128, 128), (256, 256), (512, 128), (512, 256)):
        cfg = parse_online(f"--resolution {render}")
        spec = InputSpec("png", render, render // size, "sum", 3)
        ds = OnlineDataset(cfg, 10_000, spec, "yaw")
        ds.renderer()
        rates = [loader_rate(ds, w, a.batches) for w in (0, 1, 2)]
        x = torch.rand(12, 3, 2 * size, size)
        steps = 3 if size == 128 else 2
        r18 = train_rate(build_model("resnet18", 3, 4), x, y, steps)
        c18 = train_rate(build_model("coord_resnet18", 3, 4), x, y, max(1, steps - 1))
        waits = "no" if max(rates[1:]) > max(r18, c18) else "yes"
        results.append({"render": render, "size": size, "loader": rates, "resnet18": r18, "coord_resnet18": c18})
        table.append(f"| {render} | {size} | {rates[0]:.0f} / {rates[1]:.0f} / {rates[2]:.0f} | {r18:.1f} | {c18:.1f} | {waits} |")

    from starnav.probe.poses import sample_pose
    from trainer.stars import pair_tables

    cfg = parse_online("--resolution 512")
    ds = OnlineDataset(cfg, 100, InputSpec("png", 512, 1, "sum", 3, stars=512), "yaw")
    pix = [ds.pixels(sample_pose(cfg.seed, 10**9 + i, cfg.sampler, cfg.position_range)) for i in range(8)]
    t = time.perf_counter()
    stars = torch.stack([pair_tables(top, bottom, 512) for top, bottom in pix])
    detect_ms = (time.perf_counter() - t) / len(pix) * 1000
    sx = stars.repeat(8, 1, 1, 1)
    cost = {"detect_ms": detect_ms}
    for arch, k in (("stars_fourier", 512), ("stars_pointnet", 256)):
        cost[arch] = infer_ms(build_model(arch, 3, 4), sx[:, :, :k].contiguous())
    phase = build_model("stars_phase", 3, 4)  # closed form: fitted (on these samples) before it predicts
    yaw = torch.rand(len(sx)) * 6.283
    phase.accumulate(sx, torch.stack([torch.rand(len(sx)) * 2 - 1, torch.rand(len(sx)) * 2 - 1, yaw.cos(), yaw.sin()], 1))
    t = time.perf_counter()
    phase.accumulate(sx, torch.zeros(len(sx), 4) + torch.tensor([0.0, 0.0, 1.0, 0.0]))
    cost["stars_phase_fit"] = (time.perf_counter() - t) / len(sx) * 1000
    phase.solve()
    cost["stars_phase"] = infer_ms(phase, sx)
    for arch, size in (("resnet18", 128), ("coord_resnet18", 128), ("resnet50", 128), ("resnet50", 512)):
        cost[f"{arch}_{size}"] = infer_ms(build_model(arch, 3, 4), torch.rand(4 if size == 512 else 12, 3, 2 * size, size), 2)
    table += ["", "| model (CPU, per sample) | detection ms | network ms | total ms |", "| --- | --- | --- | --- |"]
    for arch in ("stars_fourier", "stars_pointnet", "stars_phase"):
        table.append(f"| {arch} (512 px, both cameras) | {detect_ms:.1f} | {cost[arch]:.2f} | {detect_ms + cost[arch]:.1f} |")
    table.append(f"| stars_phase, fitting (normal equations per training sample) | {detect_ms:.1f} | "
                 f"{cost['stars_phase_fit']:.2f} | {detect_ms + cost['stars_phase_fit']:.1f} |")
    for key in ("resnet18_128", "coord_resnet18_128", "resnet50_128", "resnet50_512"):
        arch, size = key.rsplit("_", 1)
        table.append(f"| {arch} at {size} px | - | {cost[key]:.1f} | {cost[key]:.1f} |")
    print("\n".join(table))
    if a.json:
        Path(a.json).write_text(json.dumps({"table": table, "online": results, "cost": cost}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
