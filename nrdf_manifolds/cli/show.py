"""``nrdf show``: draw poses of a pose set as skeletons (PNG)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..checks import check_finite
from ..errors import PoseSetError
from ._help import HelpFormatter
from ._paths import check_not_input, check_output_file, check_suffix


def add_parser(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser(
        "show",
        help="draw poses of a pose set, BVH clip or AMASS clip",
        description="Draw poses of a pose set, a BVH clip or an AMASS clip (with --body-model) as stick figures in a PNG grid.",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "poseset",
        help="pose set (.npz), BVH clip (.bvh), AMASS clip (.npz) or a shipped set's name (body-train, body-val, body-test, hand-train, hand-val)",
    )
    p.add_argument(
        "--body-model", type=Path, default=None, help="SMPL-family body model (.npz) of an AMASS clip, whose offsets drawing needs"
    )
    p.add_argument("--index", type=int, nargs="+", default=[0], help="indices of the poses to draw")
    p.add_argument("--out", type=Path, required=True, help="PNG file to write")
    p.add_argument("--columns", type=int, default=5, help="poses per row")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    check_finite("--columns", args.columns, 1, 100, integer=True)
    if len(args.index) > 1000:
        raise PoseSetError(f"--index lists {len(args.index)} poses; draw at most 1000 at a time")
    check_suffix(args.out, (".png",), "--out", "a PNG image")
    check_output_file(args.out)
    check_not_input(args.out, [args.poseset])
    from ..viz import draw_poses, save_figure

    poses = _read(args)
    bad = [i for i in args.index if not -len(poses) <= i < len(poses)]
    if bad:
        raise PoseSetError(f"indices {bad} out of range for {len(poses)} poses")
    titles = [f"{i}: {poses.clips[poses.clip_ids[i]]} @{poses.frame_ids[i]}" for i in args.index]
    fig = draw_poses(poses.skeleton, poses.positions(list(args.index)), titles=titles, columns=args.columns)
    save_figure(fig, args.out)
    print(f"wrote {args.out} ({len(args.index)} poses)")
    return 0


def _read(args: argparse.Namespace):
    """The poses of a pose set, a BVH clip (every frame) or an AMASS clip."""
    from ..data.amass import is_amass_file
    from ..data.poseset import PoseSet, load_pose_set

    path = Path(args.poseset)
    if path.suffix.lower() == ".bvh":
        if not path.is_file():
            raise PoseSetError(f"{path}: no such BVH file")
        return PoseSet.from_bvh(path)
    if path.suffix.lower() == ".npz" and path.is_file() and is_amass_file(path):
        if args.body_model is None:
            raise PoseSetError(
                f"{path}: an AMASS clip stores rotations only; drawing it needs its body model's offsets: pass --body-model MODEL.npz"
            )
        return PoseSet.from_amass(path, body_model=args.body_model)
    if args.body_model is not None:
        raise PoseSetError("--body-model is for an AMASS clip")
    return load_pose_set(args.poseset)
