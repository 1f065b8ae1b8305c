"""Shared fixtures: seeded generators, dtypes, batch shapes and the motion capture data folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
#: The motion capture data folder beside the clone, which the repository does not ship: the raw clips of the
#: Bandai Namco Research Motion Datasets 1 and 2 and of ManipNet (``bandai-1/``, ``bandai-2/``, ``hands/``, as
#: ``tools/build_pose_sets.py --data`` expects them); ``NRDF_MOCAP_DATA`` names another folder. Without it
#: the tests over every data clip (tests/data/test_bvh.py) check the repository's clips only, and the test
#: report's header says so; CI (.ci/run sets ``NRDF_REQUIRE_MOCAP_DATA=1``) has it and fails without it.
MOCAP_DATA = Path(os.environ.get("NRDF_MOCAP_DATA") or REPO.parent / "shared" / "data")


def pytest_configure(config) -> None:
    if os.environ.get("NRDF_REQUIRE_MOCAP_DATA") and not any(MOCAP_DATA.glob("*/*.bvh")):
        raise pytest.UsageError(
            f"NRDF_REQUIRE_MOCAP_DATA is set but {MOCAP_DATA} holds no */*.bvh clips: the data-clip tests "
            "would run on the repository's clips only (set NRDF_MOCAP_DATA to the data folder)"
        )


def pytest_report_header(config) -> str:
    clips = len(list(MOCAP_DATA.glob("*/*.bvh")))
    if clips:
        return f"motion capture data: {clips} clips in {MOCAP_DATA}"
    return f"motion capture data: none at {MOCAP_DATA}: the data-clip tests check the repository's clips only"


# Under pytest-xdist (setup.cfg runs one worker per core) each worker is one process on one core:
# a second torch thread per worker would only oversubscribe the cores.
if os.environ.get("PYTEST_XDIST_WORKER"):
    torch.set_num_threads(1)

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


# ---------------------------------------------------------------- AMASS-format files (synthetic)
# No AMASS clip or SMPL model may be shipped (their licenses forbid it): the tests write files of
# the same layout from seeded random numbers.
AMASS_WIDTHS = {"smpl": 72, "smplh": 156, "smplx": 165}


def write_amass_file(path, *, model="smplh", frames=12, seed=0, fps=120.0, rate_key=None, gender="female", extra=None):
    """Write an AMASS-layout clip: seeded axis-angles (angles up to about 170 degrees), translation,
    betas, gender; the SMPL-X layout with the copies of ``poses``' columns AMASS's SMPL-X release
    stores. Returns the path."""
    import numpy as np

    rng = np.random.default_rng(seed)
    width = AMASS_WIDTHS[model]
    axes = rng.normal(size=(frames, width // 3, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    poses = (axes * rng.uniform(0, 3.0, size=(frames, width // 3, 1))).reshape(frames, width)
    arrays = {
        "trans": rng.normal(size=(frames, 3)),
        "gender": np.array(gender) if isinstance(gender, str) else gender,
        "betas": rng.normal(size=16),
        "poses": poses,
    }
    arrays[rate_key or ("mocap_frame_rate" if model == "smplx" else "mocap_framerate")] = np.array(fps)
    if model == "smplh":
        arrays["dmpls"] = rng.normal(size=(frames, 8))
    if model == "smplx":
        arrays.update(
            root_orient=poses[:, :3], pose_body=poses[:, 3:66], pose_jaw=poses[:, 66:69], pose_eye=poses[:, 69:75], pose_hand=poses[:, 75:]
        )
    arrays.update(extra or {})
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return path


def write_body_model_file(path, *, model="smpl", vertices=300, betas=10, seed=0):
    """Write a synthetic SMPL-family body model ``.npz`` (J_regressor rows sum to 1 over a few
    vertices each, metre-sized template, small shape directions, the model's kintree_table with
    the root's parent as 4294967295, as SMPL stores it). Returns the path."""
    import numpy as np

    from nrdf_manifolds.data.amass import SMPL_MODELS

    _, names, parents = SMPL_MODELS[AMASS_WIDTHS[model]]
    rng = np.random.default_rng(seed)
    J = len(names)
    template = rng.normal(scale=0.5, size=(vertices, 3))
    regressor = np.zeros((J, vertices))
    for j in range(J):
        picked = rng.choice(vertices, size=6, replace=False)
        weights = rng.uniform(0.1, 1.0, size=6)
        regressor[j, picked] = weights / weights.sum()
    tree = np.array([[4294967295 if p < 0 else p for p in parents], list(range(J))], dtype=np.int64)
    np.savez(
        path,
        J_regressor=regressor,
        v_template=template,
        shapedirs=rng.normal(scale=0.01, size=(vertices, 3, betas)),
        kintree_table=tree,
        f=rng.integers(0, vertices, size=(10, 3)),
    )
    return path


@pytest.fixture(autouse=True)
def grad_mode_is_left_as_found():
    """Fail a test (and restore the mode) that leaves autograd switched off for the tests after
    it: a benchmark's ``torch.set_grad_enabled(False)`` run in-process once broke every later
    training test of the slow run."""
    yield
    if not torch.is_grad_enabled():
        torch.set_grad_enabled(True)
        pytest.fail("the test left torch's grad mode disabled")
