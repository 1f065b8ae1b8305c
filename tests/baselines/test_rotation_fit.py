"""Rotations fitted to joint positions reproduce them by forward kinematics, on the shipped
skeletons and on bones turned back on themselves."""

from __future__ import annotations

import pytest
import torch

from nrdf_manifolds.baselines.rotation_fit import fit_rotations
from nrdf_manifolds.baselines.score import ScorePrior, ScoreSettings
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.data.skeleton import Skeleton
from nrdf_manifolds.errors import PoseError
from nrdf_manifolds.math.quaternion import canonicalize, identity, qnormalize


@pytest.mark.parametrize("asset", ["body-train", "hand-train"])
def test_the_ik_fit_reproduces_forward_kinematics(asset):
    poses = PoseSet.from_asset(asset)
    q = poses.local_quaternions()[::97].double()
    prior = ScorePrior(poses.joint_names, ScoreSettings(representation="positions", hidden=32, embed=32), skeleton=poses.skeleton)
    x = prior.positions(q)
    fitted = fit_rotations(poses.skeleton, x, poses.joint_names)
    assert fitted.shape == q.shape and fitted.dtype == torch.float64 and bool((fitted[..., 0] >= 0).all())
    torch.testing.assert_close(prior.positions(fitted), x, atol=1e-5, rtol=0)
    # Joints with one or more children get their rotation back up to a twist about a single
    # bone; leaves keep the identity.
    leaves = [k for k, j in enumerate(poses.skeleton.indices(poses.joint_names)) if not poses.skeleton.children(j)]
    assert leaves and torch.equal(fitted[:, leaves], torch.tensor([1.0, 0, 0, 0], dtype=torch.float64).expand(len(q), len(leaves), 4))
    # Anchored at the true rotations, the fit returns them: what the positions leave open (a
    # leaf's rotation, the twist about a single bone) is taken from the anchor.
    torch.testing.assert_close(fit_rotations(poses.skeleton, x, poses.joint_names, q), canonicalize(qnormalize(q)), atol=1e-9, rtol=0)
    anchored = fit_rotations(poses.skeleton, x, poses.joint_names, poses.reference)
    torch.testing.assert_close(prior.positions(anchored), x, atol=1e-5, rtol=0)
    torch.testing.assert_close(anchored[:, leaves], poses.reference[leaves].double().expand(len(q), len(leaves), 4))
    # Leading dimensions of any shape.
    torch.testing.assert_close(
        fit_rotations(poses.skeleton, x[:6].unflatten(0, (2, 3)), poses.joint_names), fitted[:6].unflatten(0, (2, 3))
    )


def test_the_ik_fit_of_bones_turned_back_and_of_a_wahba_joint():
    # root a -> b -> c along x, and a second child d of b along y.
    skeleton = Skeleton(("a", "b", "c", "d"), (-1, 0, 1, 1), [[0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 2, 0]])
    names = ("a", "b")
    folded = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 0, 0], [1, -2, 0]], dtype=torch.float64)  # b turned by 180 deg about z
    q = fit_rotations(skeleton, folded, names)
    full = torch.cat([q, identity(2, dtype=torch.float64)])
    torch.testing.assert_close(skeleton.forward_kinematics(full, root_positions=torch.zeros(3, dtype=torch.float64)), folded)
    chain = Skeleton(("a", "b", "c"), (-1, 0, 1), [[0, 0, 0], [1, 0, 0], [1, 0, 0]])
    back = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 0, 0]], dtype=torch.float64)  # one child, exactly opposite
    q = fit_rotations(chain, back, ("a", "b"))
    assert bool(torch.isfinite(q).all()) and abs(float(q[1, 0])) < 1e-12
    full = torch.cat([q, identity(1, dtype=torch.float64)])
    torch.testing.assert_close(chain.forward_kinematics(full, root_positions=torch.zeros(3, dtype=torch.float64)), back)
    with pytest.raises(PoseError, match=r"\(\.\.\., 3, 3\)"):
        fit_rotations(chain, back[:2], ("a", "b"))
