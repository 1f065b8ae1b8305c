"""Denoise a BVH clip with the shipped body prior: corrupt it, project it back, write both files.

Reads a Bandai Namco BVH clip, corrupts every frame's prior joints with the paper's Alg. 1 noise
(geodesic distance half-normal with ``--sigma``, direction uniform in the tangent space), projects
the corrupted clip onto the prior's zero set with :func:`nrdf_manifolds.denoise` (RDFGrad,
``ManifoldParameter`` on ``ProductQuaternion`` and the library's default step rule) and with Pose-NDF's Euclidean
SGD + renormalisation, and writes the corrupted and the denoised clips (root motion and every
other channel untouched). It prints steps and distances for both.

    python examples/denoise_bvh.py [CLIP.bvh] [--out-dir denoised] [--sigma 0.3]

The default clip is the repository's ``tests/data/clips/dataset-1_walk_normal_001.bvh``
(Bandai Namco Research Motion Dataset, CC BY-NC 4.0; see its ATTRIBUTION.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Dict, List, Optional

import torch

from nrdf_manifolds import denoise, load_bvh, load_prior, write_bvh
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.math import pose_distance

CLIP = Path(__file__).resolve().parents[1] / "tests" / "data" / "clips" / "dataset-1_walk_normal_001.bvh"


def main(argv: Optional[List[str]] = None) -> Dict[str, Dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("clip", type=Path, nargs="?", default=CLIP)
    parser.add_argument("--out-dir", type=Path, default=Path("denoised"))
    parser.add_argument("--sigma", type=float, default=0.3, help="Alg. 1 noise scale (rad)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    prior = load_prior("body")
    motion = load_bvh(args.clip)
    clean = prior.select(motion)  # (F, 20, 4), the file's local rotations
    F = clean.shape[0]
    # Alg. 1 works in the prior's re-centred frame (data near the identity); it is an isometry.
    noisy_c = sample(
        prior.recenter(clean), F, generator=torch.Generator().manual_seed(args.seed), sources=torch.arange(F), sigma=args.sigma
    ).poses
    noisy = prior.uncenter(noisy_c)
    corrupted = motion.with_rotations(noisy, list(prior.joint_names))

    args.out_dir.mkdir(parents=True, exist_ok=True)
    write_bvh(corrupted, args.out_dir / "corrupted.bvh")
    report: Dict[str, Dict[str, float]] = {}
    for name in ("rdfgrad", "sgd-renorm"):
        result = denoise(corrupted, prior, method=name, max_steps=100)
        result.save(args.out_dir / f"denoised-{name}.bvh")
        report[name] = {
            "mean steps": float(result.steps.double().mean()),
            "median f before": float(result.distances_before.median()),
            "median f after": float(result.distances.median()),
            "median distance to the clean clip (rad)": float(pose_distance(result.poses, clean, "l2").median()),
        }
    print(
        f"{args.clip.name}: {F} frames, noise sigma {args.sigma} rad; "
        f"corrupted clip {float(pose_distance(noisy, clean, 'l2').median()):.3f} rad from the clean one (median)"
    )
    for name, row in report.items():
        print(f"  {name:10s} " + ", ".join(f"{k} {v:.4g}" for k, v in row.items()))
    print(f"wrote {args.out_dir}/corrupted.bvh and denoised-*.bvh")
    return report


if __name__ == "__main__":
    main()
