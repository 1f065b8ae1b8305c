"""Stick-figure grids: every layer drawn, each panel centred on its pose at one scale, readable titles;
drawing leaves the caller's matplotlib backend alone."""

from __future__ import annotations

import importlib

import matplotlib
import numpy as np
import pytest

import nrdf_manifolds.viz as viz
from nrdf_manifolds.data.poseset import PoseSet
from nrdf_manifolds.viz import draw_poses


def test_layers_targets_and_tight_panels():
    body = PoseSet.from_asset("body-val")
    pos = body.positions([0, 1, 2]).numpy()
    pos[1] += 500.0  # a pose far away (root motion) still fills its own panel
    targets = pos.copy()
    targets[:, 3] = np.nan  # an unobserved joint, not marked
    mask = np.zeros(pos.shape[1], dtype=bool)
    mask[[5, 9]] = True
    long = "a title long enough that it has to be wrapped to fit over its panel"
    fig = draw_poses(
        body.skeleton, pos, truth=pos + 1.0, overlay=pos - 1.0, targets=targets, target_mask=mask, titles=[long] * 3, legend="blue: result"
    )
    axes = fig.axes
    assert len(axes) == 3 and fig._suptitle.get_text() == "blue: result"
    assert all("\n" in ax.get_title() for ax in axes) and not any(ax.axison for ax in axes)
    spans = [ax.get_xlim()[1] - ax.get_xlim()[0] for ax in axes]
    assert np.allclose(spans, spans[0])  # one scale
    for ax, p in zip(axes, pos):  # each panel centred on its own pose
        assert ax.get_xlim()[0] < p[:, 0].mean() < ax.get_xlim()[1]
    bones = sum(1 for j in body.skeleton.parents if j >= 0)
    assert len(axes[0].lines) == 3 * bones and len(axes[0].collections) == 1  # result, truth, overlay; one set of crosses
    with pytest.raises(ValueError, match="truth"):
        draw_poses(body.skeleton, pos, truth=pos[:2])


def test_importing_and_drawing_keep_the_selected_backend(tmp_path):
    """A notebook's backend stays selected: importing viz, drawing, saving and a training run's loss plot
    (``model.run_folder.plot_history``) select no backend of their own (they once called ``matplotlib.use("Agg")``)."""
    before = matplotlib.get_backend()
    matplotlib.use("svg")  # a backend viz would never pick, so a switch to Agg shows
    try:
        importlib.reload(viz)  # what a fresh import of the module runs
        body = PoseSet.from_asset("body-val")
        fig = viz.draw_poses(body.skeleton, body.positions([0, 1]).numpy())
        path = viz.save_figure(fig, tmp_path / "poses.png")
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # rendered by the figure's own Agg canvas
        assert matplotlib.get_backend() == "svg"
        from nrdf_manifolds.model.run_folder import plot_history as _plot

        _plot([{"epoch": 1, "train_loss": 0.5}, {"epoch": 2, "train_loss": 0.25}], tmp_path / "loss.png")
        assert (tmp_path / "loss.png").stat().st_size > 0
        assert matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use(before)
