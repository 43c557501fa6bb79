"""torchvision classifiers adapted to C input channels and a pose regression head.

resnet*/resnext*/wide_resnet*: conv1 = Conv2d(C, 64, 7, 2, 3) (the seed's layer, with
bias as torch's default), fc = Linear(features, outputs).  Other families: the first
Conv2d is rebuilt with C input channels (same kernel, stride, padding), the last
Linear with the output count.  ImageNet weights come only from the local torch hub
cache; when they are loaded the new first layer starts from the pretrained filters
(repeated and halved for 6 channels).
"""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import urlparse

import torch
import torch.nn as nn

from trainer.errors import TrainerError


def classifier_names() -> list[str]:
    """Names torchvision lists as image classifiers."""
    import torchvision

    return sorted(torchvision.models.list_models(module=torchvision.models))


def imagenet_file(arch: str) -> Path:
    """Where the hub cache keeps the DEFAULT ImageNet weights of ``arch`` (it may not exist)."""
    import torchvision

    weights = torchvision.models.get_model_weights(arch).DEFAULT
    return Path(torch.hub.get_dir()) / "checkpoints" / os.path.basename(urlparse(weights.url).path)


def _parent(model: nn.Module, name: str) -> tuple[nn.Module, str]:
    *path, last = name.split(".")
    parent = model
    for p in path:
        parent = getattr(parent, p) if not p.isdigit() else parent[int(p)]
    return parent, last


def _set(model: nn.Module, name: str, module: nn.Module) -> None:
    parent, last = _parent(model, name)
    if last.isdigit():
        parent[int(last)] = module
    else:
        setattr(parent, last, module)


def _first_conv_weight(old: torch.Tensor, channels: int) -> torch.Tensor:
    reps = -(-channels // old.shape[1])
    return old.repeat(1, reps, 1, 1)[:, :channels] * (old.shape[1] / channels)


def build_model(arch: str, channels: int, outputs: int, weights: str = "none", norm: str = "batch") -> nn.Module:
    """The adapted network; ``weights`` is none, imagenet or a file (our checkpoint or a state dict).

    ``arch`` is a torchvision classifier or one of :data:`trainer.archs.OWN_ARCHS`; ``norm``
    (batch | group) picks the normalisation of ResNets and of the coord_ stems.
    """
    import torchvision

    from trainer.archs import NORMS, OWN_ARCHS, build_own

    if norm not in NORMS:
        raise TrainerError(f"--norm: unknown normalisation {norm!r}; choose batch or group")
    if arch in OWN_ARCHS:
        if weights == "imagenet":
            raise TrainerError(f"--weights imagenet: {arch} has no ImageNet weights; use --weights none")
        model = build_own(arch, channels, outputs, norm)
        if weights != "none":
            _load_file(model, Path(weights), arch, channels, outputs)
        return model
    names = classifier_names()
    if arch not in names:
        raise TrainerError(f"--arch: {arch!r} is not a torchvision classifier (e.g. resnet18, resnet50, efficientnet_b0, "
                           f"convnext_tiny) nor one of {', '.join(OWN_ARCHS)}")
    if norm == "group" and not arch.startswith(("resnet", "resnext", "wide_resnet")):
        raise TrainerError(f"--norm group: only ResNets and the coord_/stars_ models take it, not {arch}")
    if arch.startswith(("vit_", "swin_", "maxvit_")):
        raise TrainerError(f"--arch {arch}: transformer classifiers need a fixed square input; use a CNN such as resnet50")
    kwargs = {"aux_logits": False, "init_weights": True} if arch in ("inception_v3", "googlenet") else {}
    if norm == "group":
        from trainer.archs import norm_layer

        kwargs["norm_layer"] = norm_layer(norm)
    model = torchvision.models.get_model(arch, weights=None, **kwargs)
    pretrained = weights == "imagenet"
    if pretrained:
        path = imagenet_file(arch)
        if not path.is_file():
            raise TrainerError(
                f"--weights imagenet: {path} is not in the local torch hub cache (TORCH_HOME={torch.hub.get_dir()}); "
                "put the file there or use --weights none (nothing is downloaded)")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
            model.load_state_dict({k: v for k, v in state.items() if not k.startswith("AuxLogits")}, strict=False)
        except Exception as exc:
            raise TrainerError(f"--weights imagenet: {path} is unreadable or not {arch} weights ({type(exc).__name__})") from None

    convs = [(n, m) for n, m in model.named_modules() if isinstance(m, nn.Conv2d)]
    linears = [(n, m) for n, m in model.named_modules() if isinstance(m, nn.Linear)]
    if not convs or not linears:
        raise TrainerError(f"--arch {arch}: no first Conv2d / last Linear layer to adapt; choose another architecture")
    conv_name, old = convs[0]
    if arch.startswith(("resnet", "resnext", "wide_resnet")):
        new = nn.Conv2d(channels, 64, 7, 2, 3)  # the seed's first layer
    else:
        new = nn.Conv2d(channels, old.out_channels, old.kernel_size, old.stride, old.padding,
                        dilation=old.dilation, groups=1 if old.groups == 1 else channels, bias=old.bias is not None)
    if pretrained and new.weight.shape[0] == old.weight.shape[0] and new.weight.shape[2:] == old.weight.shape[2:] and old.groups == 1:
        with torch.no_grad():
            new.weight.copy_(_first_conv_weight(old.weight, channels))
            if new.bias is not None:
                new.bias.copy_(old.bias if old.bias is not None else torch.zeros_like(new.bias))
    _set(model, conv_name, new)
    lin_name, lin = linears[-1]
    _set(model, lin_name, nn.Linear(lin.in_features, outputs))

    if weights not in ("none", "imagenet"):
        _load_file(model, Path(weights), arch, channels, outputs)
    return model


def _load_file(model: nn.Module, path: Path, arch: str, channels: int, outputs: int) -> None:
    """Load a state dict or a starnav checkpoint into ``model`` (TrainerError naming the file otherwise)."""
    if not path.is_file():
        raise TrainerError(f"--weights: {path}: no such file (use none, imagenet or a weights file)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        state = state.get("model", state) if isinstance(state, dict) else state
        model.load_state_dict(state)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise TrainerError(f"--weights: {path}: not weights of {arch} with {channels} channels and {outputs} outputs ({first})") from None
