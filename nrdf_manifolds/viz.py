"""Drawing skeletons with matplotlib (headless: the Agg backend, PNG files)."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Optional, Sequence, Union

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from .data.skeleton import Skeleton  # noqa: E402
from .files import atomic_path  # noqa: E402

__all__ = ["draw_poses", "save_figure"]


def save_figure(fig: "plt.Figure", path: Union[str, os.PathLike], dpi: int = 110) -> Path:
    """Save ``fig`` to ``path`` atomically (temp file + rename) and close it."""
    path = Path(path)
    try:
        with atomic_path(path, suffix=path.suffix or ".png") as tmp:
            fig.savefig(tmp, dpi=dpi, format=(path.suffix.lstrip(".") or "png"))
    finally:
        plt.close(fig)
    return path


def draw_poses(
    skeleton: Skeleton,
    positions: Union[np.ndarray, torch.Tensor],
    *,
    titles: Optional[Sequence[str]] = None,
    columns: int = 5,
    up: int = 1,
    colors: Optional[Sequence[str]] = None,
    overlay: Optional[Union[np.ndarray, torch.Tensor]] = None,
) -> "plt.Figure":
    """A grid of 3-D stick figures, one per pose.

    Args:
        skeleton: the tree whose bones (joint to parent) are drawn.
        positions: ``(P, J, 3)`` joint positions (``up`` is the vertical axis, BVH's Y by default).
        titles: one caption per pose.
        overlay: optional second ``(P, J, 3)`` set drawn in grey under each pose (e.g. the
            input of a denoising step).
    """
    pos = positions.detach().cpu().numpy() if isinstance(positions, torch.Tensor) else np.asarray(positions)
    if pos.ndim != 3 or pos.shape[1:] != (len(skeleton), 3):
        raise ValueError(f"positions should have shape (P, J={len(skeleton)}, 3), got {pos.shape}")
    under = None
    if overlay is not None:
        under = overlay.detach().cpu().numpy() if isinstance(overlay, torch.Tensor) else np.asarray(overlay)
    count = pos.shape[0]
    columns = max(1, min(columns, count))
    rows = math.ceil(count / columns)
    fig = plt.figure(figsize=(2.6 * columns, 3.0 * rows))
    # Plot coordinates (x, depth, height) from the data's axes with ``up`` as height.
    order = [a for a in range(3) if a != up] + [up]
    everything = pos if under is None else np.concatenate([pos, under])
    centre = everything.reshape(-1, 3).mean(0)
    radius = float(np.abs(everything.reshape(-1, 3) - centre).max()) or 1.0
    for i in range(count):
        ax = fig.add_subplot(rows, columns, i + 1, projection="3d")
        for layer, color, width in ((under, "0.7", 1.0), (pos, None, 1.8)):
            if layer is None:
                continue
            p = layer[i][:, order]
            for j, parent in enumerate(skeleton.parents):
                if parent >= 0:
                    ax.plot(*zip(p[parent], p[j]), color=color or (colors[i] if colors else "C0"), linewidth=width)
        c = centre[order]
        ax.set_xlim(c[0] - radius, c[0] + radius)
        ax.set_ylim(c[1] - radius, c[1] + radius)
        ax.set_zlim(c[2] - radius, c[2] + radius)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=10, azim=-70)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_zticks([])
        if titles is not None:
            ax.set_title(titles[i], fontsize=8)
    fig.tight_layout()
    return fig
