"""Figures: the training curve (the seed's loss figure) and predicted-versus-true scatter plots."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from starnav.io.atomic import atomic_file


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def loss_curve(history: Sequence[dict[str, Any]], path: Path) -> None:
    """Train and validation loss per epoch (log scale), written atomically."""
    plt = _plt()
    epochs = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    ax.plot(epochs, [h["train_loss"] for h in history], "o-", label="train")
    ax.plot(epochs, [h["val_loss"] for h in history], "s-", label="validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE loss")
    ax.set_yscale("log")
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    with atomic_file(Path(path)) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def scatter(pred: dict[str, np.ndarray], true: dict[str, np.ndarray], path: Path, title: str) -> None:
    """Predicted versus true x, z (1e6 km) and yaw (deg), one panel each."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(12, 4), dpi=100)
    for ax, key, unit in zip(axes, ("x", "z", "yaw_deg"), ("1e6 km", "1e6 km", "deg")):
        t, p = np.asarray(true[key]), np.asarray(pred[key])
        ax.scatter(t, p, s=6, alpha=0.6)
        lo, hi = (0.0, 360.0) if key == "yaw_deg" else (float(min(t.min(), p.min())), float(max(t.max(), p.max())))
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_xlabel(f"true {key} ({unit})")
        ax.set_ylabel(f"predicted {key} ({unit})")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_file(Path(path)) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def full_pose_scatter(pred: dict[str, np.ndarray], true: dict[str, np.ndarray], path: Path, title: str) -> None:
    """Predicted versus true x, z, y (1e6 km), and the attitude errors' histogram (deg)."""
    from trainer.fullpose import attitude_error_deg

    plt = _plt()
    fig, axes = plt.subplots(1, 4, figsize=(16, 4), dpi=100)
    for ax, key in zip(axes, ("x", "z", "y")):
        t, p = np.asarray(true[key]), np.asarray(pred[key])
        ax.scatter(t, p, s=6, alpha=0.6)
        lo, hi = float(min(t.min(), p.min())), float(max(t.max(), p.max()))
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_xlabel(f"true {key} (1e6 km)")
        ax.set_ylabel(f"predicted {key} (1e6 km)")
        ax.grid(alpha=0.3)
    err = attitude_error_deg(pred["rot"], true["rot"])
    axes[3].hist(err, bins=36, range=(0.0, 180.0))
    axes[3].set_xlabel("attitude error (deg)")
    axes[3].set_ylabel("samples")
    axes[3].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_file(Path(path)) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
