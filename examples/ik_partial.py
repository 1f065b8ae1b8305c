"""Inverse kinematics from partial observations with the shipped body prior.

Takes a held-out real pose (``body-test``: Bandai Namco dataset 2, never trained on), keeps only
some joint positions (a named setting: only the wrists and ankles, an occluded arm, occluded
legs), and completes the pose with :func:`nrdf_manifolds.tasks.solve_ik`: several hypotheses
from varied starts, each optimising the joint rotations (on ``ProductQuaternion``, with the
prior stepped by RDFGrad) and the root so that forward kinematics meets the visible joints,
stopping at the paper's 3 cm. Prints each hypothesis's error on the visible and on the hidden
joints and, with ``--png``, draws them.

    python examples/ik_partial.py [--setting end-effectors] [--hypotheses 6] [--index 0] [--png ik.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Dict, List, Optional

import torch

from nrdf_manifolds import NRDF, PoseSet
from nrdf_manifolds.tasks import solve_ik
from nrdf_manifolds.tasks.ik import visibility_mask


def main(argv: Optional[List[str]] = None) -> Dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--setting", default="end-effectors", choices=("end-effectors", "occluded-arm", "occluded-legs"))
    parser.add_argument("--hypotheses", type=int, default=6)
    parser.add_argument("--index", type=int, default=0, help="which body-test pose")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--png", type=Path, default=None)
    args = parser.parse_args(argv)

    prior = NRDF.from_pretrained("body")
    test = PoseSet.from_asset("body-test")
    skeleton = prior.skeleton
    truth = test.local_quaternions()[args.index]
    # the observation: every joint's position, upright as in the clip; only `visible` is used
    observed = skeleton.forward_kinematics(test.full_quaternions(truth[None]), root_rotations=test.display_rotation[None])[0]
    visible = visibility_mask(skeleton, args.setting)
    result = solve_ik(observed, visible, prior, skeleton, hypotheses=args.hypotheses, generator=torch.Generator().manual_seed(args.seed))

    hidden = torch.as_tensor(~visible)
    hidden_err = (result.positions - observed).norm(dim=-1)[:, hidden].mean(-1) if bool(hidden.any()) else torch.zeros(args.hypotheses)
    print(f"body-test pose {args.index}, setting {args.setting}: {int(visible.sum())} of {len(skeleton)} joints visible")
    for h in range(args.hypotheses):
        print(
            f"  hypothesis {h}: visible MPJPE {float(result.mpjpe_cm[h]):.2f} cm, hidden joints {float(hidden_err[h]):.1f} cm off the truth, "
            f"prior f {float(result.prior_values[h]):.3f}, {int(result.steps[h])} steps"
        )
    if args.png is not None:
        from nrdf_manifolds.viz import draw_poses, save_figure

        fig = draw_poses(
            skeleton,
            result.positions,
            overlay=observed[None].expand_as(result.positions),
            titles=[f"MPJPE {float(m):.1f} cm" for m in result.mpjpe_cm],
        )
        print(f"wrote {save_figure(fig, args.png)}")
    return {"visible_mpjpe_cm": float(result.mpjpe_cm.max()), "converged": float(result.converged.double().mean())}


if __name__ == "__main__":
    main()
