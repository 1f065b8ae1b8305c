"""``nrdf denoise``: project the poses of a BVH clip or a pose set onto a prior's zero set."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from ..errors import NRDFError
from ._paths import check_output_file
from ._projection import add_projection_arguments, describe_settings, projection_options


def add_parser(sub: "argparse._SubParsersAction") -> None:
    from ..project import METHODS

    p = sub.add_parser(
        "denoise",
        help="project poses onto a prior (RDFGrad or a baseline)",
        description=(
            "Project every pose of INPUT onto the prior's zero set. A BVH input is written back as a "
            "copy of the file with the prior's joints replaced (root motion and other joints untouched); "
            "a pose set input is written as a pose set."
        ),
    )
    p.add_argument("input", type=Path, help="BVH file or pose set (.npz)")
    p.add_argument("--model", default="body", help="shipped prior (body, hand) or a checkpoint folder")
    p.add_argument("--out", type=Path, required=True, help="output file (same kind as the input)")
    add_projection_arguments(p, methods=METHODS)
    p.add_argument("--keep-best", action=argparse.BooleanOptionalAction, default=True,
                   help="write each pose's iterate with the lowest predicted distance rather than the last one (default; they differ only where a fixed step overshot)")
    p.add_argument("--batch", type=int, default=1024, help="poses per projection batch")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(run=run)


def _load_model(name: str):
    from ..model import NRDF
    from ..model.checkpoint import PRETRAINED

    return NRDF.from_pretrained(name) if name in PRETRAINED and not Path(name).exists() else NRDF.load(name)


def run(args: argparse.Namespace) -> int:
    import torch
    from tqdm import tqdm

    from ..data import PoseSet, load_bvh, write_bvh
    from ..math.quaternion import canonicalize, qconj, qmul
    from ..project import project

    options = projection_options(args)
    check_output_file(args.out)
    if not args.input.is_file():
        raise NRDFError(f"{args.input}: no such input file")
    model = _load_model(args.model)
    is_bvh = args.input.suffix.lower() == ".bvh"
    if is_bvh:
        source = load_bvh(args.input)
        missing = [n for n in model.joint_names if n not in source.skeleton.names]
        if missing:
            raise NRDFError(f"{args.input}: the skeleton lacks the prior's joints {missing[:5]}")
    else:
        source = PoseSet.load(args.input)
        model.check_joints(source.joint_names, what=str(args.input))
    poses = model.select(source)
    out, before, after, steps = [], [], [], []
    used = None
    for start in tqdm(range(0, poses.shape[0], args.batch), desc="denoising", unit="batch", disable=args.quiet):
        batch = poses[start : start + args.batch]
        with torch.no_grad():
            before.append(model(batch))
        result = project(model, batch, method=args.method, keep_best=args.keep_best, **options)
        used = result.settings
        out.append(result.poses.float())
        after.append(result.distances.float())
        steps.append(result.steps)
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
