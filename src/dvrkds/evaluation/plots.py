"""Figures of the paper: loss curves, a test trajectory per axis, error densities per split, and a
rectified image with the projected outlines of the true, uncorrected and corrected poses (Fig. 1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def loss_curves(curves: dict[str, dict[str, list[float]]], path: Path) -> None:
    """curves: {run name: {'train': [...], 'validation': [...]}} -> PNG."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, c in curves.items():
        for split, style in (("train", "-"), ("validation", "--")):
            if c.get(split):
                ax.plot(np.arange(1, len(c[split]) + 1), c[split], style, label=f"{name} ({split})")
    ax.set_xlabel("epoch")
    ax.set_ylabel("self-supervised loss")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def trajectory_axes(t_s: np.ndarray, series: dict[str, np.ndarray], path: Path, title: str = "") -> None:
    """series: {label: (N, 3) positions (mm)} -> one panel per axis."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, a in enumerate("xyz"):
        for label, p in series.items():
            axes[i].plot(t_s, p[:, i], label=label, lw=1.2 if label == "truth" else 0.9)
        axes[i].set_ylabel(f"{a} (mm)")
        axes[i].grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=len(series))
    axes[-1].set_xlabel("time (s)")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def error_densities(errors: dict[str, np.ndarray], path: Path) -> None:
    """errors: {split: (N,) Euclidean hand-eye errors (mm)} -> densities (paper Fig. 4)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for split, e in errors.items():
        if len(e):
            ax.hist(e, bins=40, density=True, histtype="step", lw=1.5, label=f"{split} (n={len(e)})")
    ax.set_xlabel("uncorrected hand-eye error (mm)")
    ax.set_ylabel("density")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def outline_overlay(image_bgr: np.ndarray, masks: dict[str, np.ndarray], path: Path) -> None:
    """Draw the outline of each (H, W) mask over a rectified image: truth green, uncorrected red,
    corrected cyan (paper Fig. 1)."""
    import cv2

    colors = {"truth": (0, 220, 0), "reference mask": (0, 220, 0), "uncorrected": (0, 0, 255), "corrected": (255, 255, 0)}
    out = image_bgr.copy()
    for name, mask in masks.items():
        contours, _ = cv2.findContours((mask > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, colors.get(name, (255, 255, 255)), 2, cv2.LINE_AA)
    y = 20
    for name in masks:
        cv2.putText(out, name, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.6, colors.get(name, (255, 255, 255)), 2, cv2.LINE_AA)
        y += 22
    cv2.imwrite(str(path), out)
