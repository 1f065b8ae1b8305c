"""Fit the body to 2-D keypoints of a clip it has never seen, with and without the shipped prior.

Takes a clip (default: the repository's Bandai Namco walk), photographs it with a random camera 3-6 m away, makes the keypoints a detector
would give (5 px noise, 10% outliers, 10% missing), writes them as a keypoints file, turns the true
rotations into a rough "prediction" (0.15 rad per joint and frame), and refines that prediction with
``nrdf fit`` once with the NRDF prior and once without. Prints both fits' PA-MPJPE against the truth.

    python examples/fit_keypoints.py [--clip CLIP.bvh] [--frames 30] [--out-dir nrdf-scratch/fit] [--iters 200]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import torch

from nrdf_manifolds import NRDF, load_bvh
from nrdf_manifolds.cli import main as nrdf
from nrdf_manifolds.math.quaternion import qnormalize
from nrdf_manifolds.math.sphere import sphere_exp
from nrdf_manifolds.tasks.fit.clips import clip_variables
from nrdf_manifolds.tasks.fit.synthetic import random_camera, synthetic_keypoints
from nrdf_manifolds.tasks.metrics import pa_mpjpe

CLIP = Path(__file__).resolve().parents[1] / "tests" / "data" / "clips" / "dataset-1_walk_normal_001.bvh"


def main(argv: Optional[List[str]] = None) -> Dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clip", type=Path, default=CLIP)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--iters", type=int, default=None, help="iterations at most (default: the library's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--out-dir", type=Path, default=Path("nrdf-scratch") / "fit", help="where the keypoints, fits and figures go (ignored by git)"
    )
    args = parser.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)

    body = NRDF.from_pretrained("body")
    clip = clip_variables(load_bvh(args.clip), body.skeleton, body.joint_names)
    T = min(args.frames, clip.poses.shape[0])
    truth = clip.positions[:T]
    g = torch.Generator().manual_seed(args.seed)
    camera = random_camera(truth, (300.0, 600.0), generator=g)
    keypoints, confidence = synthetic_keypoints(truth, camera, generator=g)
    v = 0.15 * torch.randn(clip.poses[:T].shape, generator=g)
    v = v - (v * clip.poses[:T]).sum(-1, keepdim=True) * clip.poses[:T]
    prediction = qnormalize(sphere_exp(clip.poses[:T], v))
    src = args.out_dir / "keypoints.npz"
    np.savez(
        src,
        keypoints=keypoints.numpy(),
        confidence=confidence.numpy(),
        joints=np.array(body.skeleton.names),
        intrinsics=camera.intrinsics.numpy(),
        extrinsics=camera.extrinsics.numpy(),
        init_rotations=prediction.numpy(),
        root_rotation=clip.root_rotations[:T].numpy(),
        root_translation=clip.root_positions[:T].numpy(),
    )
    out: Dict[str, float] = {}
    for prior in ("nrdf", "none"):
        fit = args.out_dir / f"fit-{prior}.npz"
        extra = [] if args.iters is None else ["--max-steps", str(args.iters)]
        nrdf(["fit", str(src), "--out", str(fit), "--prior", prior, "--png", str(fit.with_suffix(".png")), "--quiet", *extra])
        with np.load(fit) as f:
            out[prior] = float(pa_mpjpe(torch.from_numpy(f["positions"]).double(), truth).mean())
    x = body.skeleton.forward_kinematics(
        body.skeleton.fill_rotations(prediction, body.joint_names), clip.root_positions[:T], clip.root_rotations[:T]
    )
    out["prediction"] = float(pa_mpjpe(x.double(), truth).mean())
    print(
        f"PA-MPJPE over {T} frames: prediction {out['prediction']:.2f} cm, fit without a prior {out['none']:.2f} cm, "
        f"with NRDF {out['nrdf']:.2f} cm (figures in {args.out_dir})"
    )
    return out


if __name__ == "__main__":
    main()
