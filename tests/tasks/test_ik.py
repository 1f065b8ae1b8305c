"""IK from partial observations on held-out real poses with the shipped priors (paper Sec. 5.3)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.errors import PoseError, SettingError
from nrdf_manifolds.math.quaternion import qmul, qnormalize, to_matrix
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.tasks import IKResult, solve_ik
from nrdf_manifolds.tasks.ik import (
    CostPrior,
    LatentPrior,
    kabsch,
    solve_ik_batch,
    visibility_mask,
)
from nrdf_manifolds.tasks.ik.alignment import align_root, rigid_joints
from nrdf_manifolds.tasks.ik.problem import full_quaternions, joint_index
from nrdf_manifolds.tasks.metrics import mpjpe

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def body():
    return NRDF.from_pretrained("body")


def body_val_set() -> PoseSet:
    return PoseSet.from_asset("body-val")


@pytest.fixture(scope="module")
def body_val():
    return body_val_set()


def _check_result(r: IKResult, model: NRDF, H: int) -> None:
    J, K = len(model.skeleton), model.num_joints
    assert r.poses.shape == (H, K, 4) and r.root_positions.shape == (H, 3) and r.root_rotations.shape == (H, 4)
    assert r.positions.shape == (H, J, 3) and r.mpjpe_cm.shape == (H,) and r.steps.shape == (H,)
    for t in (r.poses, r.root_positions, r.root_rotations, r.positions, r.mpjpe_cm):
        assert bool(torch.isfinite(t).all())
    torch.testing.assert_close(torch.linalg.vector_norm(r.poses, dim=-1), torch.ones(H, K), atol=1e-5, rtol=0)
    assert bool((r.poses[..., 0] >= 0).all()) and r.joint_names == model.joint_names
    # The stored fields reproduce the stored positions.
    again = r.skeleton.forward_kinematics(r.full_quaternions(), r.root_positions, r.root_rotations)
    torch.testing.assert_close(again, r.positions, atol=1e-3, rtol=0)


@pytest.mark.slow  # two IK solves to a 0.5 cm stop (seconds); the 3 cm end-effector case below stays fast
def test_all_joints_visible_recovers_a_held_out_pose(body, body_val):
    observed = body_val.positions(1000)[0]  # never trained on; root turned by the data's orientation
    visible = visibility_mask(body.skeleton, "all")
    # A tight stop: alpha 0.5 lets the data term win near the solution (alpha 1, the 3 cm default,
    # converges to 0.5 cm within 400 iterations on some poses only; see RDFGradPrior).
    r = solve_ik(observed, visible, body, hypotheses=2, stop_mpjpe_cm=0.5, prior_weight=0.5, generator=torch.Generator().manual_seed(0))
    _check_result(r, body, 2)
    assert bool(r.converged.all()) and float(r.mpjpe_cm.max()) < 0.5
    assert float(mpjpe(r.positions, observed).max()) < 1.0  # every joint, in cm
    # Joint positions do not fix the twist of a bone about its own axis; the prior does. Without
    # it the same stop leaves poses the prior rates implausible (measured f 0.8-0.9).
    free = solve_ik(observed, visible, body, hypotheses=2, stop_mpjpe_cm=0.5, strategy="none", generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        f_free = body(free.poses.float())
    assert float(r.prior_values.max()) < 0.25 * float(f_free.min())


def test_end_effectors_reach_the_3cm_stop_and_ignore_hidden_rows(body, body_val):
    visible = visibility_mask(body.skeleton, "end-effectors")
    observed = body_val.positions([5, 2500]).clone()
    observed[:, ~torch.from_numpy(visible)] = float("nan")  # hidden rows may hold anything
    results = solve_ik_batch(observed, visible, body, hypotheses=4, generator=torch.Generator().manual_seed(1))
    for r, truth in zip(results, observed):
        _check_result(r, body, 4)
        assert bool(r.converged.all()) and float(r.mpjpe_cm.max()) < 3.0
        assert float(mpjpe(r.positions, truth, torch.from_numpy(visible)).max()) < 3.0
        assert int(r.steps.max()) < 1000
    # Diverse hypotheses: the hidden joints differ between them.
    hidden = ~torch.from_numpy(visible)
    spread = (results[0].positions[:, hidden] - results[0].positions[:1, hidden]).norm(dim=-1).max()
    assert float(spread) > 1.0


def test_hand_fingertips():
    hand = NRDF.from_pretrained("hand")
    observed = PoseSet.from_asset("hand-val").positions(300)[0]
    visible = visibility_mask(hand.skeleton, "fingertips")
    assert [hand.skeleton.names[j] for j in np.flatnonzero(visible)] == list(hand.skeleton.groups["fingertips"])
    r = solve_ik(observed, visible, hand, hypotheses=3, stop_mpjpe_cm=0.5, generator=torch.Generator().manual_seed(0))
    _check_result(r, hand, 3)
    assert bool(r.converged.all())
    # mpjpe_cm is in cm: the hand's unit is 10 cm.
    units = mpjpe(r.positions, observed, torch.from_numpy(visible))
    torch.testing.assert_close(r.mpjpe_cm, 10 * units, atol=1e-3, rtol=1e-4)


def test_visibility_masks_from_the_skeleton_groups(body):
    sk = body.skeleton
    hidden = lambda s: {sk.names[j] for j in np.flatnonzero(~visibility_mask(sk, s))}  # noqa: E731
    assert hidden("occluded-arm") == set(sk.groups["left_arm"])
    assert hidden("occluded-legs") == set(sk.groups["left_leg"]) | set(sk.groups["right_leg"])
    assert set(sk.names) - hidden("end-effectors") == {"Hand_L", "Hand_R", "Foot_L", "Foot_R"}
    with pytest.raises(ValueError, match="unknown IK setting 'fingertips' for a body"):
        visibility_mask(sk, "fingertips")


def test_bad_observations_and_masks_are_rejected(body, body_val):
    J = len(body.skeleton)
    observed = body_val.positions(0)[0]
    visible = np.ones(J, dtype=bool)
    with pytest.raises(PoseError, match=r"observed should have shape \(21, 3\)"):
        solve_ik(observed[:-1], visible, body)
    with pytest.raises(PoseError, match=r"visible should have shape \(21,\)"):
        solve_ik(observed, visible[:-1], body)
    with pytest.raises(PoseError, match="no joint as visible"):
        solve_ik(observed, np.zeros(J, dtype=bool), body)
    with pytest.raises(PoseError, match="boolean mask"):
        solve_ik(observed, np.ones(J, dtype=np.int64), body)
    with pytest.raises(PoseError, match="boolean mask"):
        solve_ik(observed, torch.ones(J), body)
    bad = observed.clone()
    bad[8] = float("nan")
    with pytest.raises(PoseError, match=r"NaN or infinite positions for visible joints \['Hand_L'\]"):
        solve_ik(bad, visible, body)
    with pytest.raises(ValueError, match="hypotheses must be an integer >= 1, got 0"):
        solve_ik(observed, visible, body, hypotheses=0)
    # complex positions (the imaginary part would be dropped), finite ones beyond any capture,
    # a Python list holding a 400-digit integer (an object array)
    with pytest.raises(PoseError, match="observed must be real"):
        solve_ik(observed.numpy() + 1j, visible, body)
    with pytest.raises(PoseError, match="beyond any real one"):
        solve_ik(observed.double() * 1e200, visible, body)
    with pytest.raises(PoseError, match="observed must be numbers, got dtype object"):
        solve_ik([[10**400, 0, 0]] + observed[1:].tolist(), visible, body)
    # A NaN or infinite step would return NaN poses; it is refused by name.
    for options, message in (
        ({"lr": float("inf")}, "lr must be a finite number > 0, got inf"),
        ({"lr": float("nan")}, "lr must be a finite number > 0, got nan"),
        ({"prior_weight": float("nan")}, "prior_weight must be a finite number >= 0, got nan"),
        ({"prior_weight": -1.0}, "prior_weight must be a finite number >= 0, got -1.0"),
        ({"stop_mpjpe_cm": float("inf")}, "stop_mpjpe_cm must be a finite number >= 0"),
        ({"init_sigma": 0.0}, "init_sigma must be a finite number > 0"),
    ):
        with pytest.raises(SettingError, match=re.escape(message)):
            solve_ik(observed, visible, body, hypotheses=1, max_steps=1, **options)
    with pytest.raises(ValueError, match="unknown prior"):
        solve_ik(observed, visible, body, strategy="vposer")


def test_kabsch_recovers_a_rigid_motion():
    g = torch.Generator().manual_seed(0)
    points = torch.randn(3, 7, 3, generator=g, dtype=torch.float64)
    R = to_matrix(qnormalize(torch.randn(3, 4, generator=g, dtype=torch.float64)))
    t = torch.randn(3, 3, generator=g, dtype=torch.float64)
    Rk, tk = kabsch(points, points @ R.transpose(-1, -2) + t[:, None])
    torch.testing.assert_close(Rk, R)
    torch.testing.assert_close(tk, t)


class _ToyVAE:
    """A stand-in VAE: decode(z) turns the reference pose by small rotations linear in z."""

    def __init__(self, reference: torch.Tensor, latent_dim: int = 6):
        self.reference, self.latent_dim = reference, latent_dim
        self.mix = torch.randn(latent_dim, reference.shape[0] * 3, generator=torch.Generator().manual_seed(0)) * 0.1

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        v = (z @ self.mix).reshape(*z.shape[:-1], -1, 3)
        turn = qnormalize(torch.cat((torch.ones_like(v[..., :1]), v), -1))
        return qmul(self.reference, turn)


def test_cost_latent_and_no_prior_paths_run(body, body_val):
    observed = body_val.positions(42)[0]
    visible = visibility_mask(body.skeleton, "occluded-legs")
    gen = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    cost = CostPrior(lambda x: (x[..., 0] - 1).pow(2).sum(-1), weight=0.1, name="toy")
    for prior in ("none", cost, CostPrior(body, weight=0.1, euclidean=True, stage1_method="sgd-renorm"), _ToyVAE(body.reference)):
        r = solve_ik(observed, visible, body, strategy=prior, hypotheses=2, max_steps=30, generator=gen())
        _check_result(r, body, 2)
        assert (r.prior_values is None) == (prior == "none")
    assert isinstance(LatentPrior(_ToyVAE(body.reference)).vae, _ToyVAE)


@pytest.mark.slow
def test_benchmark_script_runs_and_reports(tmp_path, capsys):
    """python -m benchmarks.ik end to end at a tiny size (its full run is the results table): it writes the
    JSON and the figure, prints its tables, and the report's table is made from that JSON."""
    import json

    from benchmarks import ik as bench_ik

    out = tmp_path / "ik.json"
    summary = bench_ik.main(
        [
            "--poses",
            "2",
            "--hand-poses",
            "2",
            "--hypotheses",
            "2",
            "--sets",
            "body-test",
            "hand-val",
            "--only",
            "none",
            "NRDF",
            "--out",
            str(out),
        ]
    )
    assert [c["setting"] for c in summary["cases"]] == ["occluded-arm", "end-effectors", "occluded-legs", "fingertips"]
    assert all(set(c["rows"]) == {"none", "NRDF"} for c in summary["cases"])
    printed = capsys.readouterr().out
    assert "### body-test, end-effectors" in printed and "| NRDF |" in printed and "Findings" in printed
    json.loads(out.read_text())
    assert "NRDF: dNN / stop" in bench_ik.ik_table(tmp_path)
    assert out.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"


def test_every_option_is_an_explicit_keyword():
    """The options are in the signature (help() lists them), keyword-only and typed;
    a misspelt one is refused instead of being ignored."""
    import inspect

    one, batch = inspect.signature(solve_ik), inspect.signature(solve_ik_batch)
    options = [p for p in one.parameters.values() if p.kind is inspect.Parameter.KEYWORD_ONLY]
    assert {p.name for p in options} >= {
        "strategy",
        "hypotheses",
        "prior_weight",
        "max_steps",
        "stop_mpjpe_cm",
        "lr",
        "init",
        "init_sigma",
        "init_data",
        "stage1_steps",
        "root_rotation",
        "unit_cm",
        "generator",
        "progress",
    }
    assert all(p.annotation is not inspect.Parameter.empty for p in one.parameters.values())
    assert not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in one.parameters.values())
    assert list(batch.parameters) == list(one.parameters)
    assert [(p.default, p.kind) for p in batch.parameters.values()] == [(p.default, p.kind) for p in one.parameters.values()]


def test_a_misspelt_option_raises_type_error(body, body_val):
    observed = body_val.positions(0)[0]
    visible = visibility_mask(body.skeleton, "all")
    with pytest.raises(TypeError, match="alhpa"):
        solve_ik(observed, visible, body, alhpa=1)
    with pytest.raises(TypeError, match="alhpa"):
        solve_ik_batch(observed, visible, body, alhpa=1)
    with pytest.raises(TypeError):
        solve_ik(observed, visible, body, None, "none")  # the options are keyword-only


# ------------------------------------------------------------------ the root-alignment rule
# Documented (tasks.ik, alignment.align_root): Kabsch on the visible joints that move rigidly
# with the root (the root and its children) when at least 3 of them are visible; else Kabsch on
# all visible joints when there are at least 3; else root_rotation and matched centroids.


def _posed(model, pose: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``(J, 3)`` positions of one ``(K, 4)`` pose turned by ``R`` about the root placed at ``t``."""
    sk = model.skeleton
    full = full_quaternions(pose[None], sk, joint_index(sk, model.joint_names))
    return sk.forward_kinematics(full, t[None], R[None])[0]


def _same_rotation(a: torch.Tensor, b: torch.Tensor, atol: float) -> None:
    torch.testing.assert_close(to_matrix(a.double()), to_matrix(b.double()).expand_as(to_matrix(a.double())), atol=atol, rtol=0)


@pytest.mark.parametrize("kind", ["body", "hand"])
def test_the_root_is_aligned_on_the_rigid_joints_whatever_the_start(kind, body):
    """Every joint visible: the root and its children (4 on the body, 6 on the hand) fix the root
    exactly, so with max_steps=0 every hypothesis' root is the truth, however far its start pose
    (uniform random joints) is from the observed one. Aligning on all visible joints instead
    turns the root towards the wrong pose (measured: about 30-90 degrees off)."""
    model = body if kind == "body" else NRDF.from_pretrained("hand")
    data = body_val_set() if kind == "body" else PoseSet.from_asset("hand-val")
    pose = model.select(data.subset([7]))[0]
    R = qnormalize(torch.tensor([0.3, -0.5, 0.7, 0.2]))
    t = torch.tensor([10.0, -4.0, 95.0]) if kind == "body" else torch.tensor([0.5, 1.0, -0.2])
    observed = _posed(model, pose, R, t)
    r = solve_ik(
        observed,
        np.ones(len(model.skeleton), dtype=bool),
        model,
        strategy="none",
        init="uniform",
        hypotheses=6,
        max_steps=0,
        generator=torch.Generator().manual_seed(0),
    )
    assert r.steps.tolist() == [0] * 6
    _same_rotation(r.root_rotations, R, atol=1e-4)
    torch.testing.assert_close(r.root_positions, t.expand(6, 3), atol=1e-4 * float(t.norm()), rtol=0)
    # The rigid joints land on their observations; the others do not (the start poses are random).
    rigid = rigid_joints(model.skeleton)
    torch.testing.assert_close(r.positions[:, rigid], observed[rigid].expand(6, -1, 3), atol=1e-3 * float(t.norm()), rtol=0)
    assert float(mpjpe(r.positions[:, ~rigid], observed[~rigid]).min()) > 10 * 1e-3 * float(t.norm())


def test_the_root_is_aligned_on_the_rigid_joints_of_a_partial_observation(body, body_val):
    """occluded-arm hides no rigid joint: the same exact root from a real held-out pose's
    observation, with the default prior's stage 1 (projected starts)."""
    pose = body.select(body_val.subset([1000]))[0]
    R, t = qnormalize(torch.tensor([0.9, 0.1, -0.3, 0.2])), torch.tensor([-20.0, 3.0, 90.0])
    observed = _posed(body, pose, R, t)
    visible = visibility_mask(body.skeleton, "occluded-arm")
    r = solve_ik(observed, visible, body, hypotheses=4, max_steps=0, generator=torch.Generator().manual_seed(1))
    _same_rotation(r.root_rotations, R, atol=1e-4)
    torch.testing.assert_close(r.root_positions, t.expand(4, 3), atol=1e-2, rtol=0)


def test_align_root_on_the_rigid_joints_ignores_the_other_visible_ones(body, body_val):
    """align_root directly: with 3 rigid joints visible, moving every other visible target does
    not change the root at all (and aligning on all visible joints would)."""
    sk = body.skeleton
    index = joint_index(sk, body.joint_names)
    starts = body.select(body_val.subset([3, 1500, 2200]))
    truth = body.select(body_val.subset([9]))[0]
    R, t = qnormalize(torch.tensor([0.2, 0.4, -0.1, 0.9])), torch.tensor([1.0, 2.0, 80.0])
    visible = torch.ones(len(sk), dtype=torch.bool)
    visible[sk.indices(["UpperLeg_R"])] = False  # Hips, Spine, UpperLeg_L: exactly 3 rigid joints
    target = _posed(body, truth, R, t)[visible].expand(3, -1, 3).clone()
    R0, t0 = align_root(starts, sk, index, visible, target)
    _same_rotation(R0, R, atol=1e-4)
    torch.testing.assert_close(t0, t.expand(3, 3), atol=1e-3, rtol=0)
    moved = target.clone()
    moved[:, ~rigid_joints(sk)[visible]] += (
        torch.randn(moved[:, ~rigid_joints(sk)[visible]].shape, generator=torch.Generator().manual_seed(0)) * 20
    )
    R1, t1 = align_root(starts, sk, index, visible, moved)
    torch.testing.assert_close(R1, R0)
    torch.testing.assert_close(t1, t0)


def test_align_root_falls_back_to_all_visible_joints(body, body_val):
    """occluded-legs leaves 2 rigid joints (Hips, Spine): Kabsch on all visible joints."""
    sk = body.skeleton
    index = joint_index(sk, body.joint_names)
    starts = body.select(body_val.subset([3, 1500]))
    visible = torch.from_numpy(visibility_mask(sk, "occluded-legs"))
    assert int(rigid_joints(sk)[visible].sum()) == 2
    target = _posed(
        body, body.select(body_val.subset([9]))[0], qnormalize(torch.tensor([0.2, 0.4, -0.1, 0.9])), torch.tensor([1.0, 2.0, 80.0])
    )[visible]
    R0, t0 = align_root(starts, sk, index, visible, target.expand(2, -1, 3))
    rest = sk.forward_kinematics(full_quaternions(starts, sk, index), torch.zeros(2, 3))[:, visible]
    Rk, tk = kabsch(rest.double(), target.double())
    torch.testing.assert_close(to_matrix(R0.double()), Rk, atol=1e-5, rtol=0)
    torch.testing.assert_close(t0, tk.float(), atol=1e-4, rtol=0)


def test_align_root_with_fewer_than_three_visible_joints_matches_centroids(body, body_val):
    """Two visible joints fix no rotation: ``root_rotation`` (normalised; default identity) and
    the root position that puts the posed centroid on the observed one."""
    sk = body.skeleton
    index = joint_index(sk, body.joint_names)
    starts = body.select(body_val.subset([3, 1500]))
    visible = torch.zeros(len(sk), dtype=torch.bool)
    visible[sk.indices(["Hips", "Hand_L"])] = True
    target = torch.tensor([[[0.0, 0.0, 90.0], [40.0, 10.0, 100.0]]]).expand(2, 2, 3)
    for given, expected in (
        (None, torch.tensor([1.0, 0.0, 0.0, 0.0])),
        (torch.tensor([0.0, 0.0, 0.0, 2.0]), torch.tensor([0.0, 0.0, 0.0, 1.0])),
    ):
        R0, t0 = align_root(starts, sk, index, visible, target, given)
        torch.testing.assert_close(R0, expected.expand(2, 4))
        posed = sk.forward_kinematics(full_quaternions(starts, sk, index), t0, R0)[:, visible]
        torch.testing.assert_close(posed.mean(1), target.mean(1), atol=1e-4, rtol=0)


def test_stage_two_field_steps_never_stop_on_their_own(body):
    """Between data steps a pose is pulled back onto the zero set however near it is: the field
    optimiser has no stopping rule (the default zero-set stop would switch the prior off for good)."""
    import geoopt

    from nrdf_manifolds import ProductQuaternionExact
    from nrdf_manifolds.tasks.ik.strategies import RDFGradPrior

    x = geoopt.ManifoldParameter(qnormalize(torch.randn(3, body.num_joints, 4)), manifold=ProductQuaternionExact(body.num_joints))
    opt = RDFGradPrior(body).prior_optimiser(x)
    assert opt.defaults["tol"] == 0 and opt.defaults["stop_on_zero"] is False
    for _ in range(2):
        opt.step(lambda: _field_closure(opt, body, x))
    assert bool(opt.active(x).all())


def _field_closure(opt, field, x):
    opt.zero_grad()
    f = field(x)
    f.sum().backward()
    return f
