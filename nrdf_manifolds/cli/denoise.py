"""``nrdf denoise``: project the poses of a BVH clip or a pose set onto a prior's zero set."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..checks import check_finite
from ..errors import NRDFError
from ._help import HelpFormatter
from ._paths import check_not_input, check_output_file, check_suffix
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
    p.add_argument("--model", default="body", help="shipped prior (body, hand) or a checkpoint folder")
    p.add_argument("--out", type=Path, required=True, help="output file, of the input's kind: .bvh for a BVH input, .npz for an AMASS clip or a pose set")
    p.add_argument("--overwrite", action="store_true", help="allow --out to be the input file")
    add_projection_arguments(p, methods=METHODS)
    p.add_argument("--keep-best", action=argparse.BooleanOptionalAction, default=True,
                   help="write each pose's iterate with the lowest predicted distance rather than the last one (default; they differ only where a fixed step overshot)")
    p.add_argument("--batch", type=int, default=1024, help="poses per projection batch (bounds memory)")
    p.add_argument("--temporal", type=float, default=None,
                   help="weight of the temporal term for a clip: its frames denoised together so the result does not jitter "
                        "(default: the measured-best weight for a BVH clip or an AMASS clip with a body model; 0: every "
                        "frame projected on its own, as for a pose set)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ..tasks.denoising import denoise

    options = projection_options(args)
    check_finite("--batch", args.batch, 1, 1_000_000, integer=True)
    is_bvh = args.input.suffix.lower() == ".bvh"
    check_suffix(args.out, (".bvh",) if is_bvh else (".npz",), "--out", "a BVH clip" if is_bvh else "a pose set")
    check_output_file(args.out)
    if not args.input.is_file():
        raise NRDFError(f"{args.input}: {'not a regular file' if args.input.exists() else 'no such input file'}")
    check_not_input(args.out, [args.input], args.overwrite)
    if args.temporal is not None:
        check_finite("--temporal", args.temporal, 0)
    result = denoise(args.input, args.model, method=args.method, keep_best=args.keep_best, batch_size=args.batch,
                     temporal=args.temporal, progress=not args.quiet, **options)
    result.save(args.out)
    b, a, s = result.distances_before, result.distances, result.steps.float()
    how = f"{args.method} ({describe_settings(result.settings)})"
    if result.temporal > 0:
        how = f"the temporal term (weight {result.temporal:g}, {int(s.max())} iterations) and RDFGrad"
    print(
        f"denoised {a.shape[0]} poses with {how}: median f {float(b.median()):.4f} -> {float(a.median()):.4f} "
        f"(max {float(a.max()):.4f})"
        + ("" if result.temporal > 0 else f", steps mean {float(s.mean()):.1f} max {int(s.max())}") + f"; wrote {args.out}"
    )
    return 0
