"""Drawing skeletons with matplotlib (headless: the Agg backend, PNG files).

Figures are :class:`matplotlib.figure.Figure` s on their own Agg canvas, not pyplot figures: drawing
neither selects a backend (a notebook's stays as it is) nor registers a window that needs closing.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Optional, Sequence, Tuple, Union

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .data.skeleton import Skeleton
from .errors import InputError
from .files import atomic_path

__all__ = ["draw_keypoint_fit", "draw_poses", "draw_trajectories", "figure", "save_figure"]


def figure(figsize: Tuple[float, float]) -> Figure:
    """A new :class:`~matplotlib.figure.Figure` of ``figsize`` (width, height) inches on an Agg
    canvas of its own, outside pyplot: it renders to files whatever backend is selected."""
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: Union[str, os.PathLike], dpi: int = 110) -> Path:
    """Save ``fig`` to ``path`` atomically (temp file + rename); a pyplot figure is closed."""
    path = Path(path)
    try:
        with atomic_path(path, suffix=path.suffix or ".png") as tmp:
            fig.savefig(tmp, dpi=dpi, format=(path.suffix.lstrip(".") or "png"))
    finally:
        pyplot = sys.modules.get("matplotlib.pyplot")  # a pyplot figure (a caller's) stays open until closed
        if pyplot is not None and getattr(fig.canvas, "manager", None) is not None:
            pyplot.close(fig)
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
    truth: Optional[Union[np.ndarray, torch.Tensor]] = None,
    targets: Optional[Union[np.ndarray, torch.Tensor]] = None,
    target_mask: Optional[Union[np.ndarray, Sequence[bool]]] = None,
    legend: Optional[str] = None,
) -> Figure:
    """A grid of 3-D stick figures, one per pose, each panel centred on its own pose and all at
    one scale (the largest pose's extent), without axes.

    Args:
        skeleton: the tree whose bones (joint to parent) are drawn.
        positions: ``(P, J, 3)`` joint positions (``up`` is the vertical axis, BVH's Y by default).
        titles: one caption per pose (wrapped to the panel's width).
        overlay: optional second ``(P, J, 3)`` set drawn in grey under each pose (e.g. the
            input of a denoising step).
        truth: optional ``(P, J, 3)`` true poses, drawn dashed in green (e.g. the clean pose
            noise was added to, or the pose IK targets were taken from).
        targets: optional ``(P, J, 3)`` target positions, the joints of ``target_mask (J,)``
            (default all) marked with red crosses (e.g. IK's visible joints).
        legend: a line above the grid saying what the colours are.
    """
    import textwrap

    def as_array(x):
        return None if x is None else (x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x, dtype=float))

    pos = as_array(positions)
    if pos.ndim != 3 or pos.shape[1:] != (len(skeleton), 3):
        raise InputError(f"positions should have shape (P, J={len(skeleton)}, 3), got {pos.shape}")
    under, true, marks = as_array(overlay), as_array(truth), as_array(targets)
    for name, layer in (("overlay", under), ("truth", true), ("targets", marks)):
        if layer is not None and layer.shape != pos.shape:
            raise InputError(f"{name} should have the shape of positions {pos.shape}, got {layer.shape}")
    mask = np.ones(len(skeleton), dtype=bool) if target_mask is None else np.asarray(target_mask, dtype=bool)
    count = pos.shape[0]
    columns = max(1, min(columns, count))
    rows = math.ceil(count / columns)
    top = 0.4 if legend else 0.0
    fig = figure(figsize=(2.6 * columns, 3.0 * rows + top))
    # Plot coordinates (x, depth, height) from the data's axes with ``up`` as height.
    order = [a for a in range(3) if a != up] + [up]
    layers = [x for x in (pos, under, true, marks) if x is not None]
    per_pose = np.concatenate([x[:, mask] if x is marks else x for x in layers], axis=1)  # (P, joints of every layer, 3)
    centres = (np.nanmax(per_pose, 1) + np.nanmin(per_pose, 1)) / 2
    radius = float(np.nanmax(np.abs(per_pose - centres[:, None]))) or 1.0
    for i in range(count):
        ax = fig.add_subplot(rows, columns, i + 1, projection="3d")
        for layer, color, width, style in ((under, "0.7", 1.0, "-"), (true, "tab:green", 1.4, "--"), (pos, None, 1.8, "-")):
            if layer is None:
                continue
            p = layer[i][:, order]
            for j, parent in enumerate(skeleton.parents):
                if parent >= 0:
                    ax.plot(*zip(p[parent], p[j]), color=color or (colors[i] if colors else "C0"), linewidth=width, linestyle=style)
        if marks is not None:
            m = marks[i][mask][:, order]
            ax.scatter(m[:, 0], m[:, 1], m[:, 2], color="tab:red", marker="x", s=40, depthshade=False)
        c = centres[i][order]
        ax.set_xlim(c[0] - radius, c[0] + radius)
        ax.set_ylim(c[1] - radius, c[1] + radius)
        ax.set_zlim(c[2] - radius, c[2] + radius)
        ax.set_box_aspect((1, 1, 1), zoom=1.35)
        ax.view_init(elev=10, azim=-70)
        ax.set_axis_off()
        if titles is not None:
            ax.set_title(textwrap.fill(str(titles[i]), 34), fontsize=8, pad=0)
    if legend:
        fig.suptitle(legend, fontsize=9)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=1 - (0.25 + top) / (3.0 * rows + top), wspace=0.02, hspace=0.15)
    return fig


def _nearest_drawn_parents(parents: Sequence[int], rows: Sequence[int]) -> list:
    """For each of ``rows`` (skeleton joints), the position in ``rows`` of its nearest ancestor
    among them (-1 if none): the bones to draw between a subset of a skeleton's joints."""
    where = {int(r): i for i, r in enumerate(rows)}
    out = []
    for r in rows:
        p = parents[int(r)]
        while p >= 0 and p not in where:
            p = parents[p]
        out.append(where.get(p, -1))
    return out


def draw_keypoint_fit(
    keypoints: Union[np.ndarray, torch.Tensor],
    reprojected: Union[np.ndarray, torch.Tensor],
    confidence: Union[np.ndarray, torch.Tensor],
    parents: Sequence[int],
    rows: Sequence[int],
    *,
    frames: Sequence[int],
    image_size: Optional[Sequence[float]] = None,
    titles: Optional[Sequence[str]] = None,
) -> Figure:
    """Observed 2-D keypoints (dots; hollow where the confidence is 0) against the reprojected
    fit (a stick figure), one panel per frame of ``frames``.

    Args:
        keypoints, reprojected: ``(T, V, 2)`` pixels ``(u, v)`` (rows grow downwards, as in an image).
        confidence: ``(T, V)``; parents: the skeleton's parent list; rows: the ``V`` skeleton
            joints observed (bones join each to its nearest observed ancestor).
        image_size: ``(width, height)`` pixels to frame the panels; default the points' extent.
    """
    kp, rp, conf = (
        x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x) for x in (keypoints, reprojected, confidence)
    )
    bones = _nearest_drawn_parents(parents, rows)
    columns = max(1, min(4, len(frames)))
    nrows = math.ceil(len(frames) / columns)
    fig = figure(figsize=(3.6 * columns, 3.4 * nrows))
    axes = fig.subplots(nrows, columns, squeeze=False)
    for i, t in enumerate(frames):
        ax = axes[i // columns][i % columns]
        seen = conf[t] > 0
        pts = np.concatenate([rp[t], kp[t][seen & np.isfinite(kp[t]).all(-1)]])
        for v, p in enumerate(bones):
            if p >= 0:
                ax.plot(*zip(rp[t][p], rp[t][v]), color="C0", linewidth=1.6)
        ax.scatter(*kp[t][seen].T, s=14, color="C3", zorder=3, label="keypoints")
        ax.scatter(*rp[t][~seen].T, s=14, facecolors="none", edgecolors="0.5", zorder=3, label="missing")
        lo, hi = pts.min(0), pts.max(0)
        pad = 0.1 * float((hi - lo).max() or 1.0)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(hi[1] + pad, lo[1] - pad)  # image rows grow downwards
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        ax.set_title(titles[i] if titles else f"frame {t}", fontsize=9)
    for j in range(len(frames), nrows * columns):
        axes[j // columns][j % columns].axis("off")
    axes[0][0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig


def draw_trajectories(
    series: Sequence[Union[np.ndarray, torch.Tensor]],
    labels: Sequence[str],
    *,
    unit: str,
    fps: float,
    title: str = "",
) -> Figure:
    """One joint's coordinates over time, for several versions of a clip (e.g. truth, per-frame
    denoised, temporally denoised): three stacked panels (x, y, z), time in seconds.

    Args:
        series: each ``(T, 3)`` positions in ``unit``; labels: one per series.
    """
    fig = figure(figsize=(8, 6))
    axes = fig.subplots(3, 1, sharex=True)
    for s, label in zip(series, labels):
        arr = s.detach().cpu().numpy() if isinstance(s, torch.Tensor) else np.asarray(s)
        time = np.arange(arr.shape[0]) / fps
        for a in range(3):
            axes[a].plot(time, arr[:, a], linewidth=1.2, label=label)
    for a, axis in enumerate("xyz"):
        axes[a].set_ylabel(f"{axis} ({unit})")
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(fontsize=8, loc="best")
    if title:
        axes[0].set_title(title, fontsize=10)
    fig.tight_layout()
    return fig
