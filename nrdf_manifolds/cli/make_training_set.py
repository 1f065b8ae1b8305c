"""``nrdf make-training-set``: noisy poses labelled with their distance to a pose set."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from ..errors import InputError
from ..labels.choices import SAMPLERS as METHODS
from ..math.choices import DEFAULT_POSE_NORM, POSE_NORMS
from ._help import HelpFormatter
from ._paths import check_not_input, check_output_file, check_output_folder, check_suffix

#: ``--index`` choices: the names of ``labels.knn.INDEX_PRESETS`` (kept literal so that ``--help``
#: does not import FAISS; a test checks they agree).
INDEX_CHOICES = ("exact", "large", "large-sq8", "large-flat")


def add_parser(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser(
        "make-training-set",
        help="sample noisy poses and label them by nearest-neighbour search",
        description=(
            "Draw noisy poses around a pose set (Alg. 1 or a baseline sampler), find each one's "
            "nearest data pose (FAISS candidates re-ranked by the exact geodesic distance) and write "
            "them with their per-joint distances. Resumes an interrupted run; runs under "
            "torchrun --nproc_per_node=N with the same result. An --out name ending in .shards (or --sharded) "
            "writes a folder of memory-mapped shards instead of one .npz, for sets larger than memory "
            "(nrdf train streams it)."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument("poseset", help="pose set (.npz) or a shipped set's name, e.g. body-train")
    p.add_argument("--out", type=Path, required=True, help="training set to write: NAME.npz, or NAME.shards (a folder of shards)")
    p.add_argument(
        "--label-set",
        action="append",
        default=None,
        help="label by the nearest pose of this set instead; repeat it to label against the union of several "
        "(validation: held-out poses around, '--label-set TRAIN --label-set VAL' for the distance to all the data)",
    )
    p.add_argument("--samples", type=int, required=True, help="number of noisy poses")
    p.add_argument(
        "--sampler",
        choices=METHODS,
        default="alg1",
        help="alg1 (the paper), posendf, flow-matching, gaussian (fine-tuning: normalised N(0, I))",
    )
    p.add_argument("--sigma", type=float, default=math.pi / 4, help="alg1: scale of the distance distribution (default pi/4 = 0.785)")
    p.add_argument(
        "--distribution",
        choices=("halfnormal", "exponential", "uniform"),
        default="halfnormal",
        help="alg1: distribution of the distance h",
    )
    p.add_argument("--candidates", type=int, default=1000, help="FAISS candidates re-ranked exactly per query")
    p.add_argument("--norm", choices=POSE_NORMS, default=DEFAULT_POSE_NORM, help="pose norm defining the nearest pose and the labels")
    p.add_argument(
        "--index",
        choices=INDEX_CHOICES,
        default="exact",
        help="nearest-neighbour index over the label poses: exact (FAISS flat) or large (PCA + IVF-SQ8 for millions of poses; "
        "large-sq8, large-flat: other inverted files); candidates re-ranked exactly either way",
    )
    p.add_argument(
        "--mirror",
        action="store_true",
        help="add the left-right mirror images of the poses (and of the --label-set poses): twice the poses, for a body "
        "skeleton with _L/_R (left_/right_, Left/Right) joint pairs",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed of the samples (chunk c draws from seed and c)")
    p.add_argument("--chunk", type=int, default=8192, help="samples per resumable chunk")
    p.add_argument(
        "--sharded", action="store_true", help="write the sharded layout (a folder, one shard per --chunk) whatever --out's name"
    )
    p.add_argument(
        "--val-poses",
        default=None,
        help="held-out poses (.npz or a shipped set's name) for the validation set beside --out (default: every 10th clip of "
        "the pose set, left out of the training samples; see --val-fraction)",
    )
    p.add_argument(
        "--val-fraction",
        type=float,
        default=None,
        help="share of the pose set's clips held out for validation when no --val-poses is given (default 0.1; 0: no validation set)",
    )
    p.add_argument(
        "--val-samples",
        dest="val_count",
        metavar="VAL_SAMPLES",
        type=int,
        default=None,
        help="validation samples (default: a fifth of --samples, at most 20,000)",
    )
    p.add_argument(
        "--finetune-samples",
        dest="finetune_count",
        metavar="FINETUNE_SAMPLES",
        type=int,
        default=None,
        help="second-stage samples, normalised N(0, I) poses (default: --samples, at most 100,000; 0: none)",
    )
    p.add_argument(
        "--samples-only",
        action="store_true",
        help="write only the samples: no second-stage or validation set beside --out, no held-out clips (implied by "
        "--label-set and by a --sampler other than alg1)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file (even one of the inputs)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    # Imported here: FAISS is loaded only by the commands that search.
    from ..labels.training_set import BuildSettings, build_training_set

    settings = BuildSettings(
        samples=args.samples,
        sampler=args.sampler,
        sigma=args.sigma,
        distribution=args.distribution,
        candidates=args.candidates,
        norm=args.norm,
        seed=args.seed,
        chunk=args.chunk,
        index=args.index,
        mirror=args.mirror,
    )
    if args.sharded or args.out.suffix.lower() == ".shards":
        check_output_folder(args.out)
    else:
        check_suffix(args.out, (".npz", ".shards"), "--out", "a training set")
        check_output_file(args.out)
    check_not_input(args.out, [args.poseset, *(args.label_set or [])], args.overwrite)
    start = time.perf_counter()
    if not (args.samples_only or args.label_set or args.sampler != "alg1"):
        return _with_companions(args, settings, start)
    if any(v is not None for v in (args.val_poses, args.val_fraction, args.val_count, args.finetune_count)):
        raise InputError(
            "--val-poses, --val-fraction, --val-samples and --finetune-samples make the sets beside --out, "
            "which --samples-only, --label-set and a --sampler other than alg1 leave out"
        )
    out = build_training_set(
        args.poseset,
        args.out,
        settings,
        label_set=None if not args.label_set else (args.label_set[0] if len(args.label_set) == 1 else args.label_set),
        progress=not args.quiet,
        overwrite=args.overwrite,
        sharded=True if args.sharded else None,
    )
    if out is not None and not args.quiet:
        print(f"wrote {out}: {args.samples} samples ({args.sampler}, {args.norm}) in {time.perf_counter() - start:.1f} s")
    return 0


def _with_companions(args: argparse.Namespace, settings, start: float) -> int:
    """The training set with its second-stage and validation sets beside it (what ``nrdf train OUT`` finds by itself)."""
    from ..labels.companions import build_training_bundle, companion_paths

    for path in companion_paths(args.out).values():
        check_output_file(path)
        check_not_input(path, [args.poseset, args.val_poses], args.overwrite)
    written = build_training_bundle(
        args.poseset,
        args.out,
        settings,
        val_poses=args.val_poses,
        val_fraction=args.val_fraction,
        val_count=args.val_count,
        finetune_count=args.finetune_count,
        progress=not args.quiet,
        overwrite=args.overwrite,
        sharded=True if args.sharded else None,
    )
    if written["train"] is not None:  # rank 0
        seconds = time.perf_counter() - start
        beside = [f"{written['finetune']} (second stage, N(0, I) poses)"] if written["finetune"] else []
        beside += [f"{written['val']} ({written['held_out']})"] if written["val"] else []
        print(
            f"wrote {written['train']}: {args.samples} samples ({args.sampler}, {args.norm})"
            + (f"; beside it {' and '.join(beside)}" if beside else "")
            + ("" if written["val"] else f"; {written['held_out']}")
            + f"; {seconds:.1f} s"
        )
    return 0
