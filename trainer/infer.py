"""Running a trained network: load it from a checkpoint, predict poses for samples."""

from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader

from starnav.data.check import Sample
from trainer.codec import codec_from_meta
from trainer.data import InputSpec, PairDataset
from trainer.model import build_model
from trainer.timeinput import build_time_model, model_inputs, sample_times, scaling_from_meta


def autocast(device: torch.device, amp: bool):
    """bf16 autocast on CUDA when asked (fp16 where bf16 is unsupported), nothing on CPU."""
    if amp and device.type == "cuda":
        dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        return torch.autocast("cuda", dtype=dtype)
    return nullcontext()


@torch.no_grad()
def outputs_for(model: torch.nn.Module, dataset: PairDataset, device: torch.device, batch_size: int,
                workers: int = 0, amp: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(indices, raw network outputs) for every item of the dataset, in dataset order."""
    was_training = model.training
    model.eval()
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers,
                        pin_memory=device.type == "cuda")
    idx, outs = [], []
    for x, _, index in loader:
        with autocast(device, amp):
            out = model(*model_inputs(x, device))
        outs.append(out.float().cpu().numpy())
        idx.append(np.asarray(index))
    model.train(was_training)
    n_out = dataset.codec.outputs
    if not outs:
        return np.zeros(0, dtype=np.int64), np.zeros((0, n_out), dtype=np.float32)
    return np.concatenate(idx), np.concatenate(outs)


def model_from_checkpoint(ckpt: dict[str, Any]) -> torch.nn.Module:
    """The network of a checkpoint, weights loaded, on CPU, in eval mode."""
    meta = ckpt["meta"]
    build = build_time_model if scaling_from_meta(meta) is not None else build_model
    model = build(meta["arch"], meta["input"]["channels"], codec_from_meta(meta).outputs, "none", meta.get("norm", "batch"))
    model.load_state_dict(ckpt["model"])
    return model.eval()


def spec_of(ckpt: dict[str, Any]) -> InputSpec:
    """The input spec a checkpoint was trained with (tuples restored from JSON lists)."""
    d = dict(ckpt["meta"]["input"])
    if "cameras" in d:
        d["cameras"] = tuple(d["cameras"])
    if "sizes" in d:
        d["sizes"] = tuple(tuple(v) for v in d["sizes"])
    return InputSpec(**d)


def predict_samples(ckpt: dict[str, Any], samples: Sequence[Sample], device: torch.device,
                    batch_size: int = 32, workers: int = 0, model: torch.nn.Module | None = None) -> dict[str, np.ndarray]:
    """Predicted poses and 'index' for samples, in their order: the codec's keys (seed: x, z in 1e6 km, yaw deg).

    A run trained with ``--time-input`` reads each sample's ``epoch_tdb`` with the run's own time scaling.
    """
    meta = ckpt["meta"]
    codec = codec_from_meta(meta)
    model = (model or model_from_checkpoint(ckpt)).to(device)
    scaling = scaling_from_meta(meta)
    times = None if scaling is None else sample_times(scaling, samples, "the dataset")
    ds = PairDataset(samples, spec_of(ckpt), meta["target"], meta["data"]["position_range"], codec=codec, times=times)
    idx, out = outputs_for(model, ds, device, batch_size, workers, amp=False)
    pred = codec.decode(out)
    pred["index"] = idx
    return pred


def check_image_files(paths: Sequence[Path], spec: InputSpec) -> None:
    """TrainerError naming the first image file that cannot be fed to this network."""
    from starnav.data.check import check_image
    from trainer.errors import TrainerError

    for p, size in zip(paths, spec.camera_sizes()):
        msg = check_image(Path(p), spec.kind, size, 16 if _is16(p, spec) else 8)
        if msg:
            raise TrainerError(f"{p}: {msg}")


def _is16(path: Path, spec: InputSpec) -> bool:
    if spec.kind != "png":
        return False
    from starnav.io.png import png_header

    try:
        return png_header(Path(path).read_bytes()[:40])[2] == 16
    except (OSError, ValueError):
        return False
