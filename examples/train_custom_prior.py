"""Train an NRDF prior for your own skeleton from BVH files, then use it.

Any BVH skeleton works: the prior's joints are the file's rotating joints below the one that
carries the global orientation (``Skeleton.prior_joints``), and the network follows their
kinematic tree. This example trains a small prior on the repository's ManipNet right-hand clip
(16 finger joints): the first 150 frames for training, the last 50 held out, then projects noisy
held-out poses with RDFGrad. The same three calls on your files, with the defaults of
``BuildSettings`` and ``TrainSettings``, give a full-size prior (``nrdf make-training-set`` and
``nrdf train`` are the same steps on the command line).

    python examples/train_custom_prior.py [CLIP.bvh ...] [--out prior-hand] [--samples 20000] [--epochs 4]

The default clip is ``tests/data/clips/cube_med2_rightHand_first200.bvh`` (ManipNet, CC BY-NC-SA
4.0; see its ATTRIBUTION.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Dict, List, Optional

import torch

from nrdf_manifolds import NRDF, PoseSet, project
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.labels.training_set import BuildSettings, build_training_set
from nrdf_manifolds.model.training import TrainSettings, train

CLIP = Path(__file__).resolve().parents[1] / "tests" / "data" / "clips" / "cube_med2_rightHand_first200.bvh"


def main(argv: Optional[List[str]] = None) -> Dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("clips", type=Path, nargs="*", default=[CLIP])
    parser.add_argument("--out", type=Path, default=Path("prior-hand"))
    parser.add_argument("--samples", type=int, default=20000, help="Alg. 1 training samples")
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--held-out", type=float, default=0.25, help="share of the frames held out (the last ones)")
    args = parser.parse_args(argv)

    poses = PoseSet.from_bvh(args.clips, recenter=True)
    n_val = max(1, int(len(poses) * args.held_out))
    train_poses = poses.subset(slice(0, len(poses) - n_val))
    val_poses = poses.subset(slice(len(poses) - n_val, len(poses)))
    print(
        f"{len(poses)} poses of {poses.num_joints} joints ({', '.join(poses.joint_names[:3])}, ...): "
        f"{len(train_poses)} to train on, {len(val_poses)} held out"
    )

    args.out.mkdir(parents=True, exist_ok=True)
    # Labels: the distance to the nearest training pose (FAISS + exact re-ranking). The validation
    # samples are drawn around the held-out poses and labelled against training and held-out poses
    # together, so a held-out pose counts as plausible (distance 0), as a prior should treat it.
    build_training_set(train_poses, args.out / "train.npz", BuildSettings(samples=args.samples, candidates=200), progress=True)
    build_training_set(
        val_poses,
        args.out / "val.npz",
        BuildSettings(samples=2000, candidates=200, seed=1),
        label_set=[train_poses, val_poses],
        progress=True,
    )
    settings = TrainSettings(epochs=args.epochs, batch_size=256, encoder_hidden=16, encoder_out=8, decoder=(128, 64), val_samples=2000)
    train(args.out / "train.npz", args.out / "model", settings, val_set=args.out / "val.npz", progress=True)

    prior = NRDF.load(args.out / "model")  # validated, never unpickled
    noisy = prior.uncenter(sample(val_poses.quaternions, 64, generator=torch.Generator().manual_seed(0)).poses)
    result = project(prior, noisy)  # the library's default projection settings
    report = {
        "median f before": float(result.history[0].median()),
        "median f after": float(result.distances.median()),
        "mean steps": float(result.steps.double().mean()),
    }
    print(f"prior in {args.out / 'model'}; held-out noisy poses: " + ", ".join(f"{k} {v:.4g}" for k, v in report.items()))
    return report


if __name__ == "__main__":
    main()
