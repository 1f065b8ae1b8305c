"""``nrdf denoise``: project the poses of a BVH clip or a pose set onto a prior's zero set."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from ..checks import check_finite
from ..errors import NRDFError
from ._help import HelpFormatter
from ._paths import check_not_input, check_output_file, check_suffix
from ._projection import add_projection_arguments, describe_settings, projection_options

#: Poses per projection call for the pymanopt methods, which solve one problem per pose: the
#: progress bar then moves every few poses rather than once per batch.
_PYMANOPT_BATCH = 8


def add_parser(sub: "argparse._SubParsersAction") -> None:
    from ..optim.projection import METHODS

    p = sub.add_parser(
        "denoise",
        help="project poses onto a prior (RDFGrad or a baseline)",
        description=(
            "Project every pose of INPUT onto the prior's zero set. A BVH input is written back as a "
            "copy of the file with the prior's joints replaced (root motion and other joints untouched); "
            "a pose set input is written as a pose set (--out takes the input's extension)."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument("input", type=Path, help="BVH file or pose set (.npz)")
    p.add_argument("--model", default="body", help="shipped prior (body, hand) or a checkpoint folder")
    p.add_argument("--out", type=Path, required=True, help="output file, of the input's kind: .bvh for a BVH input, .npz for a pose set")
    p.add_argument("--overwrite", action="store_true", help="allow --out to be the input file")
    add_projection_arguments(p, methods=METHODS)
    p.add_argument("--keep-best", action=argparse.BooleanOptionalAction, default=True,
                   help="write each pose's iterate with the lowest predicted distance rather than the last one (default; they differ only where a fixed step overshot)")
    p.add_argument("--batch", type=int, default=1024, help="poses per projection batch (bounds memory)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def _load_model(name: str):
    from ..model import NRDF
    from ..model.checkpoint import PRETRAINED

    return NRDF.from_pretrained(name) if name in PRETRAINED and not Path(name).exists() else NRDF.load(name)


def run(args: argparse.Namespace) -> int:
    import torch
    from tqdm import tqdm

    from ..data import PoseSet, load_bvh, write_bvh
    from ..data.bvh import check_rotation_channels
    from ..math.quaternion import canonicalize, qconj, qmul
    from ..optim.projection import project

    options = projection_options(args)
    check_finite("--batch", args.batch, 1, 1_000_000, integer=True)
    is_bvh = args.input.suffix.lower() == ".bvh"
    check_suffix(args.out, (".bvh",) if is_bvh else (".npz",), "--out", "a BVH clip" if is_bvh else "a pose set")
    check_output_file(args.out)
    if not args.input.is_file():
        raise NRDFError(f"{args.input}: {'not a regular file' if args.input.exists() else 'no such input file'}")
    check_not_input(args.out, [args.input], args.overwrite)
    model = _load_model(args.model)
    if is_bvh:
        source = load_bvh(args.input)
        missing = [n for n in model.joint_names if n not in source.skeleton.names]
        if missing:
            raise NRDFError(f"{args.input}: the skeleton lacks the prior's joints {missing[:5]}")
        check_rotation_channels(source, model.joint_names)  # before an hour of projection, not after
    else:
        source = PoseSet.load(args.input)
        model.check_joints(source.joint_names, what=str(args.input))
    poses = model.select(source)
    if poses.shape[0] == 0:
        raise NRDFError(f"{args.input}: no poses to denoise")
    size = min(args.batch, _PYMANOPT_BATCH) if args.method.startswith("pymanopt") else args.batch
    out, before, after, steps = [], [], [], []
    used = None
    with tqdm(total=poses.shape[0], desc="denoising", unit="pose", disable=args.quiet, leave=False) as bar:
        for start in range(0, poses.shape[0], size):
            batch = poses[start : start + size]
            with torch.no_grad():
                before.append(model(batch))
            result = project(model, batch, method=args.method, keep_best=args.keep_best, **options)
            used = result.settings
            out.append(result.poses.float())
            after.append(result.distances.float())
            steps.append(result.steps)
            bar.update(batch.shape[0])
    projected = torch.cat(out)
    if is_bvh:
        write_bvh(source, args.out, quaternions=projected, joints=list(model.joint_names))
    else:
        stored = canonicalize(qmul(qconj(source.reference), projected)) if source.recentered else projected
        replace(source, quaternions=stored).save(args.out)
    b, a, s = torch.cat(before), torch.cat(after), torch.cat(steps).float()
    print(
        f"denoised {poses.shape[0]} poses with {args.method} ({describe_settings(used)}): median f {float(b.median()):.4f} -> {float(a.median()):.4f} "
        f"(max {float(a.max()):.4f}), steps mean {float(s.mean()):.1f} max {int(s.max())}; wrote {args.out}"
    )
    return 0
