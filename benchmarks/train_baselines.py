"""Train the baseline priors of the generation benchmark (paper Table 2) into a work folder.

* ``gmm-body`` / ``gmm-hand``: :func:`nrdf_manifolds.baselines.fit_gmm` on body-train / hand-train
  (8 full-covariance components over re-centred rotation vectors);
* ``vae-body`` / ``vae-hand``: :func:`nrdf_manifolds.baselines.fit_vae` (VPoser-style, latent 32,
  beta 0.01, 40 epochs);
* ``gradpred-body`` / ``gradpred-hand``: :func:`nrdf_manifolds.baselines.fit_gradient_prediction`
  (gradient prediction w/o time: 100,000 Alg. 1 samples, unit direction to the nearest pose);
* ``fmgrad-body`` / ``fmgrad-hand``: :func:`nrdf_manifolds.baselines.fit_flow_matching` (FM-Grad);
* ``gfposeq-body`` / ``gfposeq-hand`` and ``gfposea-body`` / ``gfposea-hand``:
  :func:`nrdf_manifolds.baselines.fit_score` on quaternions and on joint positions (GFPose-Q / -A);
* ``gans-body`` / ``gans-hand``: :func:`nrdf_manifolds.baselines.fit_gan` (GAN-S);
* ``posendf-body`` / ``posendf-hand``: the Pose-NDF-style distance field, an NRDF trained on
  Pose-NDF's sampler (``benchmarks/train.py``'s ``posendf-sampler`` ablation: L2 labels,
  ``--posendf-samples`` samples, ``--posendf-epochs`` epochs). For the body, an existing ablation
  model (``--posendf-body-from``, default ``/tmp/nrdf-ablations/models/posendf-sampler``) is
  copied instead of trained again.

Every prior is a folder ``WORK/<name>``; existing ones are kept (delete a folder to retrain it).
Each network prior's default settings are sized to train in a few minutes on one CPU thread;
``--device cuda`` trains the network priors on a GPU (the saved priors are CPU tensors either way).
``summary.json`` records the seconds each took.

    python -m benchmarks.train_baselines [--work /tmp/nrdf-baselines] [--only gmm-body vae-hand ...] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Dict

import torch

from benchmarks import _provenance
from nrdf_manifolds.baselines import (
    DirectionSettings,
    GANSettings,
    GMMSettings,
    ScoreSettings,
    VAESettings,
    fit_flow_matching,
    fit_gan,
    fit_gmm,
    fit_gradient_prediction,
    fit_score,
    fit_vae,
)
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.files import atomic_path, json_safe
from nrdf_manifolds.model import NRDF

KINDS = ("gmm", "vae", "gradpred", "fmgrad", "gfposeq", "gfposea", "gans", "posendf")
NAMES = tuple(f"{kind}-{body}" for kind in KINDS for body in ("body", "hand"))


#: ``--smoke``: the network comparators at toy size, for testing the pipeline end to end.
SMOKE: Dict[str, Dict[str, Any]] = {
    "direction": {"hidden": 32, "embed": 32, "samples": 256, "epochs": 1, "candidates": 20, "max_steps": 20, "time_steps": 25},
    "score": {"hidden": 32, "embed": 32, "steps": 10, "warmup": 0, "sample_steps": 10, "denoise_steps": 5},
    "gan": {"hidden": 32, "joint_features": 8, "disc_hidden": 32, "epochs": 1},
}


def _done(folder: Path) -> bool:
    return (folder / "config.json").is_file()


def _posendf(body: str, folder: Path, work: Path, samples: int, epochs: int, candidates: int) -> None:
    from nrdf_manifolds.labels.training_set import BuildSettings, build_training_set
    from nrdf_manifolds.model.recipes import BEFORE_RECIPE
    from nrdf_manifolds.model.training import TrainSettings, train

    sets = work / "sets"
    sets.mkdir(parents=True, exist_ok=True)
    train_path, val_path = sets / f"{body}-posendf-{samples}.npz", sets / f"{body}-val.npz"
    if not train_path.exists():
        build_training_set(f"{body}-train", train_path, BuildSettings(samples=samples, sampler="posendf", candidates=candidates))
    if not val_path.exists():
        # Validation (it only monitors this baseline's training): Alg. 1 noise around held-out
        # poses, labelled against the training poses (benchmarks/train.py's train-only column).
        build_training_set(f"{body}-val", val_path, BuildSettings(samples=5000, seed=1, candidates=candidates), label_set=f"{body}-train")
    train(train_path, folder, TrainSettings(**{**BEFORE_RECIPE, "norm": "l2", "epochs": epochs, "batch_size": 512}), val_set=val_path)


def main(argv=None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-baselines"))
    parser.add_argument("--only", nargs="+", choices=NAMES, default=list(NAMES))
    parser.add_argument("--vae-epochs", type=int, default=VAESettings().epochs)
    parser.add_argument("--vae-beta", type=float, default=VAESettings().beta)
    parser.add_argument("--gmm-components", type=int, default=GMMSettings().n_components)
    parser.add_argument("--posendf-samples", type=int, default=100_000)
    parser.add_argument("--posendf-epochs", type=int, default=6)
    parser.add_argument("--posendf-candidates", type=int, default=1000)
    parser.add_argument("--posendf-body-from", type=Path, default=Path("/tmp/nrdf-ablations/models/posendf-sampler"))
    parser.add_argument("--device", default="cpu", help="where the network priors train (cpu or cuda)")
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="development runs only: tiny networks trained for a few steps (tests the pipeline, not the priors)",
    )
    parser.add_argument("--out-dir", type=Path, default=None, help="also write train_baselines.{md,json} (training time per prior) there")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)

    summary_path = args.work / "summary.json"
    summary: Dict[str, Any] = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    for name in args.only:
        kind, body = name.split("-")
        folder = args.work / name
        if _done(folder):
            print(f"{name}: present in {folder}, kept")
            summary.setdefault(name, {"folder": str(folder), "trained": False})
            continue
        started = time.perf_counter()
        poses = PoseSet.from_asset(f"{body}-train")
        joints = NRDF.from_pretrained(body).joint_names  # the baselines take the shipped prior's joints, in its order
        if kind == "gmm":
            settings = GMMSettings(n_components=args.gmm_components)
            fit_gmm(poses, settings, joint_names=joints).save(folder)
        elif kind == "vae":
            settings = VAESettings(epochs=args.vae_epochs, beta=args.vae_beta)
            fit_vae(poses, settings, joint_names=joints, progress=not args.quiet).save(folder)
        elif kind in ("gradpred", "fmgrad"):
            settings = DirectionSettings(device=args.device, **(SMOKE["direction"] if args.smoke else {}))
            fit = fit_gradient_prediction if kind == "gradpred" else fit_flow_matching
            fit(poses, settings, joint_names=joints, progress=not args.quiet).save(folder)
        elif kind in ("gfposeq", "gfposea"):
            settings = ScoreSettings(
                representation="quaternion" if kind == "gfposeq" else "positions",
                device=args.device,
                **(SMOKE["score"] if args.smoke else {}),
            )
            fit_score(poses, settings, joint_names=joints, progress=not args.quiet).save(folder)
        elif kind == "gans":
            settings = GANSettings(device=args.device, **(SMOKE["gan"] if args.smoke else {}))
            fit_gan(poses, settings, joint_names=joints, progress=not args.quiet).save(folder)
        elif body == "body" and _done(args.posendf_body_from):
            shutil.copytree(args.posendf_body_from, folder)
            settings = {"copied_from": str(args.posendf_body_from)}
        else:
            settings = {"samples": args.posendf_samples, "epochs": args.posendf_epochs}
            _posendf(body, folder, args.work, args.posendf_samples, args.posendf_epochs, args.posendf_candidates)
        seconds = time.perf_counter() - started
        print(f"{name}: {seconds:.1f} s -> {folder}")
        summary[name] = {
            "folder": str(folder),
            "trained": True,
            "seconds": round(seconds, 1),
            "settings": asdict(settings) if hasattr(settings, "__dataclass_fields__") else settings,
        }
    with atomic_path(summary_path) as tmp:
        tmp.write_text(json.dumps(json_safe(summary), allow_nan=False, indent=1))
    if args.out_dir is not None:
        _report(args, args.out_dir)
    return summary


def _report(args: argparse.Namespace, out_dir: Path) -> None:
    """``train_baselines.{md,json}``: every prior of ``--only`` in ``--work`` with the training
    time and data size its own saved provenance records (so priors kept from earlier runs count
    what their training took)."""
    from nrdf_manifolds.baselines.base import CONFIG

    rows = []
    for name in args.only:
        config = args.work / name / CONFIG
        if not config.is_file():
            continue
        c = json.loads(config.read_text())
        fit = (c.get("provenance") or {}).get("fit") or {}
        rows.append(
            {
                "prior": name,
                "format": c.get("format", "").rsplit(".", 1)[-1],
                "poses": fit.get("poses"),
                "seconds": fit.get("seconds"),
                "device": (fit.get("settings") or {}).get("device", "cpu"),
            }
        )
    lines = ["| prior | class | training poses | training (s) | device |", "|---|---|---|---|---|"]
    for r in rows:
        secs = "-" if r["seconds"] is None else f"{r['seconds']:.0f}"
        lines.append(f"| {r['prior']} | {r['format']} | {r['poses'] or '-'} | {secs} | {r['device']} |")
    lines += [
        "",
        "Seconds from each prior's own provenance, one torch thread (other jobs may share the machine); "
        "the Pose-NDF-style fields are NRDF checkpoints, timed in `benchmarks/train.py`'s results.",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    out_dir.mkdir(parents=True, exist_ok=True)
    payload = {"run": _provenance.run_record(), "settings": {k: str(v) for k, v in _provenance.portable(vars(args)).items()}, "rows": rows}
    with atomic_path(out_dir / "train_baselines.json") as tmp:
        tmp.write_text(json.dumps(json_safe(payload), allow_nan=False, indent=1))


if __name__ == "__main__":
    torch.set_num_threads(1)
    started = time.perf_counter()
    main()
    print(f"total {time.perf_counter() - started:.0f} s")
