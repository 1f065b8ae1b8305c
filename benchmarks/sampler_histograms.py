"""Distance histograms of the training-pose samplers on real data, like Fig. 1 of the paper.

For each sampler (Alg. 1 with half-normal and exponential P, sigma pi/4; Pose-NDF's ambient noise;
flow matching / FM-Dis) around bandai-1's training poses (20 prior joints, ~24k poses), ~20k
samples: histograms of the distance to the source pose and to the nearest data pose (PoseIndex,
qqT keys, 1000 candidates, exact re-rank), in the Riemannian L2 pose distance (top row, with the
density of P for Alg. 1: Prop. 3) and in the paper's L1 (sum over joints, bottom row).

    python -m benchmarks.sampler_histograms [--samples 20000] [--threads 1] [--out-dir DIR]

Writes sampler_histograms.png and sampler_histograms.json (the medians and shares, with the run record) to --out-dir.
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path
from typing import Dict, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from scipy import stats  # noqa: E402
from tqdm import tqdm  # noqa: E402

from benchmarks import _provenance  # noqa: E402
from nrdf_manifolds.data import load_bvh  # noqa: E402
from nrdf_manifolds.labels.knn import PoseIndex  # noqa: E402
from nrdf_manifolds.labels.sampling import sample  # noqa: E402
from nrdf_manifolds.math import pose_distance  # noqa: E402
from nrdf_manifolds.viz import save_figure  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
#: Where results go unless --out-dir says otherwise: a working folder, not the committed benchmarks/results/.
RESULTS = Path("benchmark-results")
SIGMA = math.pi / 4
SAMPLERS = {
    "Alg. 1, half-normal (sigma pi/4)": ("alg1", {"distribution": "halfnormal", "sigma": SIGMA}),
    "Alg. 1, exponential (mean pi/4)": ("alg1", {"distribution": "exponential", "sigma": SIGMA}),
    "Pose-NDF noise": ("posendf", {}),
    "flow matching (FM-Dis)": ("flow-matching", {}),
}


def _load_train(data_dir: Path, clips: int) -> torch.Tensor:
    """The 20 prior joints of every frame of the train clips in ``splits.tsv``, (N, 20, 4)."""
    with open(data_dir / "splits.tsv") as fh:
        files = [r["file"] for r in csv.DictReader(fh, delimiter="\t") if r["split"] == "train"]
    out = []
    for name in tqdm(files[:clips] if clips else files, desc="loading bandai-1 train clips", leave=False):
        motion = load_bvh(data_dir / name)
        idx = [motion.skeleton.index(n) for n in motion.skeleton.prior_joints()]
        out.append(torch.as_tensor(motion.quaternions[:, idx]))
    return torch.cat(out)


@torch.no_grad()  # nothing here differentiates; and no global state left behind for the caller
def main(argv: Sequence[str] = None) -> Dict[str, Dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--data-dir",
        type=Path,
        default=REPO.parent / "shared" / "data" / "bandai-1",
        help="Bandai Namco Research Motion Dataset 1 clips with splits.tsv (default: the motion capture data folder beside the clone)",
    )
    parser.add_argument("--clips", type=int, default=0, help="use only the first N train clips (0: all)")
    parser.add_argument("--samples", type=int, default=20000, help="samples per sampler")
    parser.add_argument("--out-dir", type=Path, default=RESULTS, help="folder for sampler_histograms.png and .json")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    start = time.perf_counter()

    data = _load_train(args.data_dir, args.clips)
    index = PoseIndex(data, norm="l2")
    gen = torch.Generator().manual_seed(0)
    fig, axes = plt.subplots(2, len(SAMPLERS), figsize=(4.2 * len(SAMPLERS), 6.6), squeeze=False)
    summary: Dict[str, Dict[str, float]] = {}
    for col, (title, (method, options)) in enumerate(tqdm(SAMPLERS.items(), desc="samplers")):
        s = sample(data, args.samples, method=method, generator=gen, **options)
        source = {"l2": s.distances, "l1": pose_distance(s.poses, data[s.source], "l1")}
        nearest = {m: index.query(s.poses, norm=m)[0][:, 0] for m in ("l2", "l1")}
        summary[title] = {}
        for row, metric in enumerate(("l2", "l1")):
            ax = axes[row, col]
            a, b = source[metric].numpy(), nearest[metric].numpy()
            bins = np.linspace(0, max(a.max(), b.max()) * 1.02, 60)
            ax.hist(a, bins=bins, alpha=0.55, density=True, label="to source pose")
            ax.hist(b, bins=bins, alpha=0.55, density=True, label="to nearest data pose")
            if method == "alg1" and metric == "l2":
                halfnormal = options["distribution"] == "halfnormal"
                ref = stats.halfnorm(scale=SIGMA) if halfnormal else stats.expon(scale=SIGMA)
                x = np.linspace(0, bins[-1], 200)
                ax.plot(x, ref.pdf(x), "k--", lw=1.2, label="density of P")
            ax.set_title(title if row == 0 else "", fontsize=10)
            norm = "L2 (Riemannian)" if metric == "l2" else "L1 (sum over joints)"
            ax.set_xlabel(f"{norm} pose distance, rad")
            if col == 0:
                ax.set_ylabel("density")
            ax.legend(fontsize=7)
            summary[title][f"median_source_{metric}"] = float(np.median(a))
            summary[title][f"median_nearest_{metric}"] = float(np.median(b))
            summary[title][f"share_nearest_is_closer_{metric}"] = float(np.mean(b < a - 1e-6))
    fig.suptitle(
        f"Distance distributions of {args.samples} samples per sampler around {len(data)} bandai-1 "
        "train poses (20 joints); the nearest pose by PoseIndex (exact re-rank)",
        fontsize=11,
    )
    fig.tight_layout()
    save_figure(fig, args.out_dir / "sampler_histograms.png")
    _provenance.write(args.out_dir / "sampler_histograms.json", vars(args), {"poses": len(data), "samplers": summary})
    print("| sampler | median to source (L2) | median to nearest (L2) | median to source (L1) "
          "| median to nearest (L1) |")  # fmt: skip
    print("|---|---|---|---|---|")
    for title, row in summary.items():
        print(f"| {title} | {row['median_source_l2']:.3f} | {row['median_nearest_l2']:.3f} | "
              f"{row['median_source_l1']:.3f} | {row['median_nearest_l1']:.3f} |")  # fmt: skip
    print(f"wrote {args.out_dir}/sampler_histograms.{{png,json}} in {time.perf_counter() - start:.0f} s")
    return summary


if __name__ == "__main__":
    main()
