"""``nrdf prepare``: BVH clips or AMASS files to a pose set (.npz)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import List, Tuple

from ..data.choices import MAX_FPS
from ..errors import PoseSetError
from ._help import HelpFormatter
from ._paths import check_not_input, check_output_file, check_suffix


def add_parser(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser(
        "prepare",
        help="read BVH clips or AMASS files into a pose set",
        description=(
            "Read BVH clips of one skeleton, or AMASS .npz files (SMPL, SMPL-H, SMPL-X poses), and write the local "
            "rotations of the prior's joints (all but the global orientation; for AMASS the 21 SMPL body joints below "
            "the pelvis) as a pose set (.npz)."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "clips",
        nargs="+",
        type=Path,
        metavar="CLIP",
        help="BVH files or AMASS .npz files, or folders: searched for *.bvh, and recursively for AMASS *.npz (files with a 'poses' array)",
    )
    p.add_argument("--out", type=Path, required=True, help="pose set to write (.npz)")
    p.add_argument(
        "--fps", type=float, default=None, help=f"resample every clip to this frame rate, in (0, {MAX_FPS:g}] (default: the first clip's)"
    )
    p.add_argument(
        "--body-model",
        type=Path,
        default=None,
        help="AMASS only: an SMPL-family body model (.npz with J_regressor, v_template, shapedirs, kintree_table) for the "
        "skeleton's rest offsets (nrdf show needs them); without it only rotations are stored",
    )
    p.add_argument(
        "--splits",
        type=Path,
        default=None,
        help="tab-separated file with 'file' and 'split' columns ('file': the file name, or for AMASS also its path below the folder given)",
    )
    p.add_argument("--split", default=None, help="the split's name, recorded in the set; with --splits, keep only that split's files")
    centre = p.add_mutually_exclusive_group()
    centre.add_argument("--recenter", action="store_true", help="re-centre each joint by its Karcher mean over the set")
    centre.add_argument(
        "--reference", default=None, help="re-centre by the references stored in this pose set (.npz or a shipped set's name)"
    )
    p.add_argument("--overwrite", action="store_true", help="allow --out to be one of the inputs")
    p.add_argument("--quiet", action="store_true", help="no progress bar or report (the final line stays)")
    p.set_defaults(run=run)


def _files(inputs):
    """``(file, its name for --splits and the clip list)`` of every input, folders expanded: BVH
    clips by file name as before, AMASS clips by their path below the folder's parent (AMASS
    file names repeat across subjects)."""
    from ..data.amass import find_amass_files

    files: List[Tuple[Path, str]] = []
    for path in inputs:
        if path.is_dir():
            files.extend((f, f.name) for f in sorted(path.glob("*.bvh")))
            top = Path(path.resolve().name)  # "CMU" for CMU/, also when given as "."
            files.extend(((f, (top / f.relative_to(path)).as_posix()) for f in find_amass_files(path)))
        else:
            files.append((path, path.name))
    return files


def _is_amass(path: Path) -> bool:
    return path.suffix.lower() == ".npz"


def run(args: argparse.Namespace) -> int:
    from ..data.poseset import PoseSet, load_pose_set, read_splits

    check_suffix(args.out, (".npz",), "--out", "a pose set")
    check_output_file(args.out)
    files = _files(args.clips)
    check_not_input(args.out, [*(f for f, _ in files), args.splits, args.reference, args.body_model], args.overwrite)
    if args.splits is not None:
        if args.split is None:
            raise PoseSetError("--splits needs --split NAME (which split to keep)")
        splits = read_splits(args.splits)
        files = [(f, name) for f, name in files if (splits.get(name) or splits.get(f.name)) == args.split]
        if not files:
            raise PoseSetError(f"no input file is in split {args.split!r} of {args.splits}")
    if not files:
        raise PoseSetError("no BVH or AMASS files given")
    amass = [_is_amass(f) for f, _ in files]  # a missing file: the reader's error naming it
    if any(amass) and not all(amass):
        raise PoseSetError("the inputs mix BVH clips and AMASS files; one skeleton per pose set")
    if args.body_model is not None and not all(amass):
        raise PoseSetError("--body-model is for AMASS inputs; a BVH file has its own offsets")
    ref = load_pose_set(args.reference) if args.reference is not None else None  # before the clips: fail fast
    if all(amass):
        poses = PoseSet.from_amass(
            [f for f, _ in files],
            body_model=args.body_model,
            fps=args.fps,
            split=args.split or "all",
            clip_names=[name[:-4] if name.lower().endswith(".npz") else name for _, name in files],
            progress=not args.quiet,
        )
    else:
        poses = PoseSet.from_bvh([f for f, _ in files], fps=args.fps, split=args.split or "all", progress=not args.quiet)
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
        from ..data.units import length_unit

        try:
            print(length_unit(poses.skeleton).describe().replace("--unit-cm", "--unit-cm to nrdf denoise and nrdf ik"))
        except ValueError as exc:
            print(f"length unit: unknown ({exc})")
    print(f"wrote {args.out}: {poses}")
    return 0
