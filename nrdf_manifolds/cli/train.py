"""``nrdf train``: train an NRDF prior from a training set (the library side:
:func:`nrdf_manifolds.model.training.train`).

Under torchrun, ``torchrun --nproc_per_node=N -m nrdf_manifolds.cli train TRAIN.npz --out DIR``
trains with DistributedDataParallel (gloo on the CPU, nccl with ``--device cuda``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import NRDFError
from ._help import HelpFormatter


def add_parser(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser(
        "train",
        help="train a distance-field prior",
        description=(
            "Train an NRDF on a training set from `nrdf make-training-set`: L1 to the label plus a term "
            "keeping data poses at 0, Adam, validation and a checkpoint every epoch (resumed when the "
            "output folder holds the same run). Under torchrun --nproc_per_node=N -m nrdf_manifolds.cli train "
            "it trains with DistributedDataParallel."
        ),
        formatter_class=HelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(run=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..labels.choices import LABEL_NORMS
    from ..model.recipes import BODY_MIN_EPOCHS, BODY_VISITS_PER_POSE, RECIPES
    from ..model.settings import FEATURE_STATS, TrainSettings

    d = TrainSettings()
    p.add_argument(
        "train_set", type=Path, help="training set from nrdf make-training-set: a .npz (read into memory) or a .shards folder (streamed)"
    )
    p.add_argument("--out", type=Path, required=True, help="checkpoint folder (resumed if it holds this run)")
    p.add_argument(
        "--val",
        type=Path,
        default=None,
        help="validation set: noisy held-out poses (labelled against training and held-out poses: make-training-set --label-set TRAIN "
        "--label-set VAL; default: TRAIN.val.npz beside the training set, which make-training-set writes)",
    )
    p.add_argument(
        "--finetune",
        type=Path,
        default=None,
        help="second-stage set (normalised N(0, I) poses, --sampler gaussian; default: TRAIN.finetune.npz beside the training set, "
        "which make-training-set writes)",
    )
    p.add_argument("--finetune-epochs", type=int, default=d.finetune_epochs, help="epochs of the second stage (with --finetune)")
    p.add_argument(
        "--finetune-mix",
        type=float,
        default=None,
        help="main-set samples mixed into the second stage, per N(0, I) sample (e.g. 1: as many; keeps the accuracy near the data; "
        f"default: chosen by the skeleton, {d.finetune_mix:g} for a body or any other skeleton, {RECIPES['hand']['finetune_mix']:g} for a hand)",
    )
    p.add_argument(
        "--norm",
        choices=LABEL_NORMS,
        default=d.norm,
        help="label norm: l2 (Riemannian), l1 (paper), mean (official code), chord (Euclidean quaternion distance, 'w/o dq')",
    )
    p.add_argument(
        "--epochs",
        type=int,
        default=None,
        help=f"epochs of the main stage (default: chosen by the data, {d.epochs} for a hand; for any other skeleton "
        f"{BODY_VISITS_PER_POSE} x data poses / samples, between {BODY_MIN_EPOCHS} and {d.epochs})",
    )
    p.add_argument("--batch-size", type=int, default=d.batch_size, help="noisy poses per batch (plus clean ones)")
    p.add_argument("--clean-fraction", type=float, default=d.clean_fraction, help="clean poses per noisy pose in a batch, in [0, 1]")
    p.add_argument("--clean-weight", type=float, default=d.clean_weight, help="weight of the mean prediction on clean poses")
    p.add_argument("--lr", type=float, default=d.lr, help="Adam learning rate at the start of the cosine decay")
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the initial weights and the batches")
    p.add_argument("--encoder-hidden", type=int, default=d.encoder_hidden, help="hidden width of each joint's encoder")
    p.add_argument("--encoder-out", type=int, default=d.encoder_out, help="code width of each joint's encoder")
    p.add_argument("--decoder", type=int, nargs="+", default=list(d.decoder), help="decoder hidden widths")
    p.add_argument(
        "--eikonal",
        dest="eikonal_weight",
        metavar="EIKONAL",
        type=float,
        default=d.eikonal_weight,
        help="weight of the eikonal term (|grad f| - c)^2 keeping the field's gradient norm that of an exact field (l2, l1, mean labels)",
    )
    p.add_argument(
        "--gradient-weight",
        type=float,
        default=None,
        help="weight of the gradient term |grad f - grad d|^2 against the exact distance field's gradient (direction to each sample's nearest data pose; "
        f"default: chosen by the skeleton, {d.gradient_weight:g} for a body or any other skeleton, {RECIPES['hand']['gradient_weight']:g} for a hand)",
    )
    p.add_argument(
        "--gradient-fraction",
        type=float,
        default=d.gradient_fraction,
        help="share of each batch's noisy poses the gradient term is evaluated on",
    )
    p.add_argument(
        "--gradient-min-distance",
        type=float,
        default=d.gradient_min_distance,
        help="apply the gradient term only to samples at least this far from the data (rad)",
    )
    p.add_argument(
        "--output-beta",
        type=float,
        default=d.output_beta,
        help="sharpness of the output Softplus (1: the paper's; large: a flat zero set and a linear rise, as a distance field)",
    )
    p.add_argument(
        "--segment-fraction",
        type=float,
        default=d.segment_fraction,
        help="extra samples per noisy pose on the geodesic to its nearest data pose, labelled exactly (l2 labels)",
    )
    p.add_argument(
        "--feature-stats",
        choices=FEATURE_STATS,
        default=d.feature_stats,
        help="poses whose features fix the input standardisation: the data poses (clean) or the noisy training samples",
    )
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where to train")
    p.add_argument(
        "--quiet", action="store_true", help="no progress output (the recipe, the quality report, its warnings and the final line stay)"
    )


def _data_facts(path: Path):
    """``(data poses, joints, skeleton kind, samples)`` of the training set at ``path``, read
    without verifying it (the samples from the ``.npy`` header alone), or ``None`` when it cannot be
    read (the training then names the problem)."""
    import json
    import zipfile

    import numpy as np

    from ..data.skeleton import Skeleton
    from ..files import npz_shapes
    from ..labels.training_set import is_sharded, load_training_set

    try:
        if is_sharded(path):
            ts = load_training_set(path, verify=False)
            clean, meta, samples = ts.clean, ts.meta, len(ts)
        else:
            with np.load(path, allow_pickle=False) as z:
                clean, meta = z["clean"], json.loads(str(z["meta"]))
            samples = npz_shapes(path)["noisy"][0]
        kind = Skeleton.from_dict(meta["poseset"]["skeleton"]).kind
        return int(clean.shape[0]), int(clean.shape[1]), kind, int(samples)
    except (OSError, ValueError, KeyError, IndexError, TypeError, NRDFError, EOFError, zipfile.BadZipFile):
        return None


def _beside(given, found: Path, what: str, notes: list):
    """The set the user gave, else the one make-training-set wrote beside the training set, if any."""
    if given is not None:
        return given
    if found.is_file():
        notes.append(f"{what}: {found} (found beside the training set)")
        return found
    return None


def run(args: argparse.Namespace) -> int:
    from ..labels.companions import companion_paths
    from ..model.checkpoint import CONFIG, WEIGHTS
    from ..model.recipes import choose_recipe
    from ..model.training import TrainSettings, train
    from ._paths import check_output_folder

    check_output_folder(args.out)
    facts = _data_facts(args.train_set)
    beside = companion_paths(args.train_set)
    # Printed once the training has run (an error before it stays the command's one line).
    notes: list = []
    val = _beside(args.val, beside["val"], "validation set", notes)
    finetune = _beside(args.finetune, beside["finetune"], "second-stage set", notes)
    if finetune is None:
        notes.append(
            f"no second-stage set: training the main stage only (pass --finetune, or build the training set with "
            f"nrdf make-training-set, which writes {beside['finetune'].name} beside it)"
        )
    if val is None:
        notes.append(
            f"no validation set: no quality report (pass --val, or build the training set with nrdf make-training-set, "
            f"which writes {beside['val'].name} beside it)"
        )
    given = {"gradient_weight": args.gradient_weight, "finetune_mix": args.finetune_mix, "epochs": args.epochs}
    recipe = choose_recipe(*facts) if facts else None
    chosen = {**(recipe.overrides if recipe else {}), **{k: v for k, v in given.items() if v is not None}}
    if recipe is not None:
        own = [f"--{k.replace('_', '-')} {v:g}" for k, v in given.items() if v is not None]
        notes.append(f"recipe {recipe.name}: {recipe.reason}" + (f"; given: {', '.join(own)}" if own else ""))
    d = TrainSettings()
    settings = TrainSettings(
        norm=args.norm,
        epochs=chosen.get("epochs", d.epochs),
        finetune_epochs=args.finetune_epochs if finetune else 0,
        finetune_mix=chosen.get("finetune_mix", d.finetune_mix),
        batch_size=args.batch_size,
        clean_fraction=args.clean_fraction,
        clean_weight=args.clean_weight,
        lr=args.lr,
        seed=args.seed,
        encoder_hidden=args.encoder_hidden,
        encoder_out=args.encoder_out,
        decoder=tuple(args.decoder),
        eikonal_weight=args.eikonal_weight,
        gradient_weight=chosen.get("gradient_weight", d.gradient_weight),
        gradient_fraction=args.gradient_fraction,
        gradient_min_distance=args.gradient_min_distance,
        segment_fraction=args.segment_fraction,
        output_beta=args.output_beta,
        feature_stats=args.feature_stats,
    )
    model = train(args.train_set, args.out, settings, val_set=val, finetune_set=finetune, device=args.device, progress=not args.quiet)
    if model is None:  # not rank 0 under torchrun
        return 0
    print("\n".join(notes))
    if val is not None:
        from ..tasks.quality import assess, report_lines, save_report

        report = assess(model, args.train_set, val, progress=not args.quiet)
        save_report(report, args.out)
        print("\n".join(report_lines(report)))
    print(f"wrote {args.out}/{WEIGHTS} and {CONFIG}" + (" and quality.json" if val is not None else ""))
    return 0
