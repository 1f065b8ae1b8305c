"""Shared fixtures: seeded generators, dtypes, batch shapes and the motion capture data folder."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
#: The motion capture data folder beside the clone, which the repository does not ship: the raw clips of the
#: Bandai Namco Research Motion Datasets 1 and 2 and of ManipNet (``bandai-1/``, ``bandai-2/``, ``hands/``, as
#: ``tools/build_pose_sets.py --data`` expects them). CI provides it; the tests that need it skip without it.
MOCAP_DATA = REPO.parent / "shared" / "data"

DTYPES = [torch.float32, torch.float64]
BATCH_SHAPES = [(), (3,), (2, 5)]
#: Loose/strict tolerances per dtype for comparisons against closed forms.
ATOL = {torch.float32: 2e-5, torch.float64: 1e-10}


@pytest.fixture
def gen() -> torch.Generator:
    return torch.Generator().manual_seed(1234)


@pytest.fixture(params=DTYPES, ids=["f32", "f64"])
def dtype(request) -> torch.dtype:
    return request.param


@pytest.fixture(params=BATCH_SHAPES, ids=lambda s: "batch" + "x".join(map(str, s)) if s else "single")
def batch(request) -> tuple:
    return request.param


@pytest.fixture(scope="module")
def one_torch_thread():
    """Run a module's tensor work on one torch thread, restored afterwards.

    For modules of small tensors (blocks of ~1M elements), where a second thread gains little and,
    on a machine shared with other busy processes, torch's two-thread barriers stall: measured 63 s
    for the knn and sampling tests with two threads next to one busy process, 13 s with one.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
