"""``nrdf denoise``: project the poses of a BVH clip or a pose set onto a prior's zero set."""

from __future__ import annotations

import argparse
from pathlib import Path

from ._help import HelpFormatter
from ._paths import check_not_input, check_output_file
from ._projection import add_projection_arguments, describe_settings, projection_options


def add_parser(sub: "argparse._SubParsersAction") -> None:
    from ..optim.settings import METHODS

    p = sub.add_parser(
        "denoise",
        help="project poses onto a prior (RDFGrad or a baseline)",
        description=(
            "Project every pose of INPUT onto the prior's zero set. A BVH input is written back as a "
            "copy of the file with the prior's joints replaced (root motion and other joints untouched), an AMASS "
            "clip (.npz with a 'poses' array) as a copy with those joints' axis-angle rewritten (every other array "
            "bit for bit); a pose set input is written as a pose set (--out takes the input's extension)."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument("input", type=Path, help="BVH file, AMASS clip or pose set (.npz)")
    p.add_argument(
        "--model", default="body", help="shipped prior (body, hand), a checkpoint folder, or official:FOLDER (the paper's released prior)"
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output file, of the input's kind: .bvh for a BVH input, .npz for an AMASS clip or a pose set",
    )
    p.add_argument("--overwrite", action="store_true", help="allow --out to be the input file")
    add_projection_arguments(p, methods=METHODS)
    from ..optim.settings import default_settings

    p.add_argument(
        "--keep-best",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="write each pose's iterate with the lowest predicted distance rather than the last one (they differ only where a "
        f"fixed step overshot; default: {'--keep-best' if default_settings().keep_best else '--no-keep-best'})",
    )
    p.add_argument("--batch-size", type=int, default=1024, help="poses per projection batch (bounds memory)")
    p.add_argument(
        "--temporal",
        type=float,
        default=None,
        help="weight of the temporal term for a clip: its frames denoised together so the result does not jitter "
        "(default: the measured-best weight for a BVH clip or an AMASS clip with a body model; 0: every "
        "frame projected on its own, as for a pose set)",
    )
    p.add_argument(
        "--add-noise",
        type=float,
        default=None,
        metavar="SIGMA",
        help="first add Alg. 1 noise to every pose (random direction, half-normal distance of scale SIGMA rad, e.g. 0.3), "
        "seeded by --seed: to try the prior on a clean clip",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of --add-noise")
    p.add_argument(
        "--unit-cm",
        type=float,
        default=None,
        help="centimetres per skeleton unit, for the printed joint movements (default: known for the Bandai body, the "
        "ManipNet hand and AMASS, else estimated from the skeleton's size and printed)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ..data.units import length_unit
    from ..tasks.denoising import check_output, denoise

    # Checked before any work by the library's own checks; denoise checks the rest (batch size,
    # input file, temporal weight) before it projects.
    options = projection_options(args)
    check_output(args.input, args.out)
    check_output_file(args.out)
    check_not_input(args.out, [args.input], args.overwrite)
    if args.unit_cm is not None:
        length_unit(None, args.unit_cm)  # a given unit needs no skeleton
    result = denoise(
        args.input,
        args.model,
        method=args.method,
        batch_size=args.batch_size,
        temporal=args.temporal,
        progress=not args.quiet,
        add_noise=args.add_noise,
        seed=args.seed,
        **options,
    )
    result.save(args.out)
    b, a, s = result.distances_before, result.distances, result.steps.float()
    assert b is not None and a is not None  # denoise() projects onto a field, whose values it records (tasks.denoising)
    how = f"{args.method} ({describe_settings(result.settings)})"
    if result.temporal > 0:
        how = f"the temporal term (weight {result.temporal:g}, {int(s.max())} iterations) and RDFGrad"
    print(
        f"denoised {a.shape[0]} poses with {how}: median f {float(b.median()):.4f} -> {float(a.median()):.4f} rad "
        f"(max {float(a.max()):.4f} rad)" + ("" if result.temporal > 0 else f", steps mean {float(s.mean()):.1f} max {int(s.max())}")
    )
    for line in movement_lines(result, args.model, args.unit_cm):
        print(line)
    print(f"wrote {args.out}")
    return 0


#: ``nrdf denoise`` warns when input that looked clean moved a median of more than this (rad) and
#: more than :data:`MOVED_PER_F` times its median predicted distance.
MOVED_FAR = 0.05
MOVED_PER_F = 2.0


def movement_lines(result, model, unit_cm=None):
    """How far the poses moved (median and max, rad and cm), the noise's effect with --add-noise,
    and a warning when clean-looking input moved far."""
    import torch

    from ..data.units import length_unit
    from ..math.distance import pose_distance
    from ..model.nrdf import load_prior
    from ..tasks.metrics import positions_cm

    out = []
    moved = result.moved()
    skeleton = getattr(result.output, "skeleton", None)
    prior = load_prior(model) if not hasattr(model, "skeleton") else model
    if skeleton is None or not all(n in skeleton.names for n in result.joint_names) or not skeleton.has_offsets:
        skeleton = prior.skeleton
    try:
        unit = length_unit(skeleton, unit_cm)
    except ValueError as exc:
        unit, cm_text = None, f" (joint movement unknown: {exc})"
    if unit is not None and skeleton is None:  # a given --unit-cm, and neither the output nor the prior has the skeleton
        unit, cm_text = None, " (joint movement unknown: no skeleton of the prior's joints, in the input or the prior)"
    if unit is not None and skeleton is not None and not skeleton.has_offsets:
        unit, cm_text = None, " (joint movement unknown: the skeleton's offsets are unknown, e.g. an AMASS clip without its body model)"
    if unit is not None and skeleton is not None:

        def pos(x):
            return positions_cm(skeleton, result.joint_names, x.to(torch.float64), unit_cm=unit.cm)

        joints = (pos(result.inputs) - pos(result.poses)).norm(dim=-1).mean(-1)
        cm_text = f"; joints a median {float(joints.median()):.2f} cm (max {float(joints.max()):.2f} cm, mean over the skeleton's joints)"
        if unit.estimated or unit_cm is not None:
            out.append(unit.describe())
    out.append(
        f"moved the poses a median {float(moved.median()):.4f} rad (max {float(moved.max()):.4f} rad, L2 over the prior's "
        f"{len(result.joint_names)} joints){cm_text}"
    )
    if result.clean is not None:
        noise = pose_distance(result.clean, result.inputs, "l2")
        left = pose_distance(result.clean, result.poses.to(result.clean.dtype), "l2")
        out.append(
            f"the added noise put the poses a median {float(noise.median()):.4f} rad from the input; denoised, they are a median "
            f"{float(left.median()):.4f} rad from it (max {float(left.max()):.4f} rad)"
        )
    else:
        f0 = float(result.distances_before.median())
        if float(moved.median()) > max(MOVED_FAR, MOVED_PER_F * f0):
            out.append(
                f"warning: the input looked clean to the prior (median f {f0:.4f} rad) but moved a median {float(moved.median()):.3f} rad: "
                "the prior does not know these motions and denoising changes real motion; check the output, and for a prior "
                "of your own check the quality report of nrdf train (train on more clips of such motions)"
            )
    return out
