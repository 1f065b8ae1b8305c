"""FM-Grad's loss: the cosine the paper's text names against its Eq. 40 as printed.

The NRDF paper's supplementary says FM-Grad maximises the cosine similarity between the network's
output and Log_{theta_t}(theta_1), and prints Eq. 40 with squared norms in the denominator and an
absolute value around the ratio. The two are trained here on body-train with the same settings
(:class:`nrdf_manifolds.baselines.DirectionSettings`, ``loss="cosine"`` / ``loss="eq40"``) and
compared on held-out data (body-val):

* ``val cosine``: mean cosine between the prediction and the flow target on 2,000 flow-matching
  interpolants between Haar-uniform poses and body-val poses (1 = the right direction,
  -1 = the opposite one, which the printed form's absolute value scores as well);
* ``output norm``: the median length of the raw output (the printed form shrinks it);
* denoising 128 Alg. 1-noisy body-val poses with each (the paper's projection): mean steps, L2
  distance to the nearest training pose and to the source pose.

    python -m benchmarks.fm_grad_loss [--work /tmp/nrdf-baselines] [--out-dir benchmark-results]

The cosine model is ``WORK/fmgrad-body`` when ``benchmarks/train_baselines.py`` made it (trained
here otherwise); the printed-form model goes to ``WORK/fmgrad-eq40-body``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any, Dict, Optional

import torch

from benchmarks import _provenance
from nrdf_manifolds.baselines import DirectionSettings, fit_flow_matching, load_baseline
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.files import atomic_path, json_safe
from nrdf_manifolds.labels.knn import exact_search
from nrdf_manifolds.labels.sampling import sample
from nrdf_manifolds.math.distance import pose_distance
from nrdf_manifolds.math.quaternion import canonicalize
from nrdf_manifolds.math.sphere import sphere_log
from nrdf_manifolds.model import NRDF

RESULTS = Path("benchmark-results")
VARIANTS = {"cosine": "fmgrad-body", "eq40": "fmgrad-eq40-body"}


def _model(work: Path, loss: str, train: PoseSet, joints) -> Any:
    folder = work / VARIANTS[loss]
    if not (folder / "config.json").is_file():
        fit_flow_matching(train, DirectionSettings(loss=loss), joint_names=joints, progress=True).save(folder)
    return load_baseline(folder)


def main(argv: Optional[list] = None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-baselines"))
    parser.add_argument("--out-dir", type=Path, default=RESULTS)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    started = time.perf_counter()
    train, val = PoseSet.from_asset("body-train"), PoseSet.from_asset("body-val")
    joints = NRDF.from_pretrained("body").joint_names
    rows = []
    for loss in VARIANTS:
        prior = _model(args.work, loss, train, joints)
        pick = lambda ps: ps.local_quaternions()[:, [ps.joint_names.index(n) for n in prior.joint_names]]  # noqa: E731
        train_l, val_l = pick(train), pick(val)
        centred = prior.recenter(val_l)
        fm = sample(centred, 2000, method="flow-matching", generator=torch.Generator().manual_seed(args.seed))
        y = canonicalize(fm.poses)  # the network's input convention; the target is tangent there
        target = sphere_log(y, centred[fm.source])
        with torch.no_grad():
            v = prior.field(y, fm.t)
        cos = torch.nn.functional.cosine_similarity(v.flatten(1), target.flatten(1), dim=-1)
        noisy = sample(val_l, 128, method="alg1", sigma=math.pi / 4, generator=torch.Generator().manual_seed(args.seed + 1))
        out = prior.denoise(noisy.poses)
        rows.append(
            {
                "loss": loss,
                "train_final": prior.provenance.get("fit", {}).get("final"),
                "val_cosine": float(cos.mean()),
                "output_norm_median": float(v.flatten(1).norm(dim=-1).median()),
                "steps_mean": float(out.steps.double().mean()),
                "dnn_before": float(exact_search(train_l, noisy.poses, 1, norm="l2")[0].mean()),
                "dnn_after": float(exact_search(train_l, out.poses, 1, norm="l2")[0].mean()),
                "source_before": float(pose_distance(noisy.poses, val_l[noisy.source]).mean()),
                "source_after": float(pose_distance(out.poses, val_l[noisy.source]).mean()),
            }
        )
    lines = [
        "| loss | val cosine | output norm (median) | denoising steps | dNN before -> after (rad) | source distance before -> after (rad) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['loss']} | {r['val_cosine']:.3f} | {r['output_norm_median']:.3g} | {r['steps_mean']:.1f} | "
            f"{r['dnn_before']:.3f} -> {r['dnn_after']:.3f} | {r['source_before']:.3f} -> {r['source_after']:.3f} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    payload = {
        "run": _provenance.run_record(),
        "settings": {k: str(v) for k, v in _provenance.portable(vars(args)).items()},
        "seconds": time.perf_counter() - started,
        "rows": rows,
    }
    with atomic_path(args.out_dir / "fm_grad_loss.json") as tmp:
        tmp.write_text(json.dumps(json_safe(payload), allow_nan=False, indent=1))
    return payload


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
