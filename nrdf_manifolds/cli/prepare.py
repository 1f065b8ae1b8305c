"""``nrdf prepare``: BVH clips to a pose set (.npz)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..checks import check_finite
from ..data.poseset import MAX_FPS, PoseSet, load_pose_set, read_splits
from ..errors import PoseSetError
from ._help import HelpFormatter
from ._paths import check_not_input, check_output_file, check_suffix


def add_parser(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser(
        "prepare",
        help="read BVH clips into a pose set",
        description=(
            "Read BVH clips of one skeleton and write the local rotations of the prior's joints "
            "(all but the global orientation) as a pose set (.npz)."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument("bvh", nargs="+", type=Path, help="BVH files (or folders, searched for *.bvh)")
    p.add_argument("--out", type=Path, required=True, help="pose set to write (.npz)")
    p.add_argument("--fps", type=float, default=None, help=f"resample every clip to this frame rate, in (0, {MAX_FPS:g}] (default: the first clip's)")
    p.add_argument("--splits", type=Path, default=None, help="tab-separated file with 'file' and 'split' columns")
    p.add_argument("--split", default=None, help="the split's name, recorded in the set; with --splits, keep only that split's files")
    centre = p.add_mutually_exclusive_group()
    centre.add_argument("--recenter", action="store_true", help="re-centre each joint by its Karcher mean over the set")
    centre.add_argument("--reference", default=None, help="re-centre by the references stored in this pose set (.npz or a shipped set's name)")
    p.add_argument("--overwrite", action="store_true", help="allow --out to be one of the inputs")
    p.add_argument("--quiet", action="store_true", help="no progress bar or report")
    p.set_defaults(run=run)


def _files(inputs):
    files = []
    for path in inputs:
        if path.is_dir():
            files.extend(sorted(path.glob("*.bvh")))
        else:
            files.append(path)
    return files


def run(args: argparse.Namespace) -> int:
    if args.fps is not None:
        check_finite("--fps", args.fps, 0, MAX_FPS, lo_open=True)
    check_suffix(args.out, (".npz",), "--out", "a pose set")
    check_output_file(args.out)
    files = _files(args.bvh)
    check_not_input(args.out, [*files, args.splits, args.reference], args.overwrite)
    if args.splits is not None:
        if args.split is None:
            raise PoseSetError("--splits needs --split NAME (which split to keep)")
        splits = read_splits(args.splits)
        files = [f for f in files if splits.get(f.name) == args.split]
        if not files:
            raise PoseSetError(f"no input file is in split {args.split!r} of {args.splits}")
    if not files:
        raise PoseSetError("no BVH files given")
    for f in files:
        if not f.is_file():
            raise PoseSetError(f"{f}: no such BVH file")
    ref = load_pose_set(args.reference) if args.reference is not None else None  # before the clips: fail fast
    poses = PoseSet.from_bvh(files, fps=args.fps, split=args.split or "all", progress=not args.quiet)
    if args.recenter:
        poses = poses.recenter()
    elif ref is not None:
        if ref.joint_names != poses.joint_names:
            raise PoseSetError(f"{args.reference}: its joints differ from the clips' ({len(ref.joint_names)} vs {len(poses.joint_names)})")
        poses = poses.recenter(ref.reference)
    poses.save(args.out)
    if not args.quiet:
        if poses.recentered:
            print(poses.angle_report())
        print(f"wrote {args.out}: {poses}")
    return 0
