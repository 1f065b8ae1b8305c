"""``nrdf ik``: complete a pose from partial joint observations (several hypotheses).

Input (``--observed``), positions in the skeleton's units (cm for the body, about 10 cm per unit
for the hand), for the joints of the model's skeleton (``nrdf ik --model body --list-joints``):

* ``.npz``: ``positions`` ``(J, 3)`` float for every skeleton joint, in skeleton order, and
  ``visible`` ``(J,)`` bool; optional ``joint_names`` ``(J,)`` str to check the order. Rows of
  invisible joints are ignored (NaN allowed).
* ``.json``: ``{"positions": {"Hand_L": [x, y, z], ...}}`` (the named joints are the visible
  ones), or ``{"positions": [[x, y, z], ...], "visible": [true, ...]}`` in skeleton order
  (``null`` rows allowed for invisible joints).
* ``.bvh`` with ``--frame F``: the joint positions of that frame of a clip on the model's skeleton
  (a real pose to hide joints from, for demos); ``--setting`` then says which joints stay visible
  (default all) and the PNG draws the true pose in grey under each hypothesis.

``--setting`` (``occluded-arm``, ``end-effectors``, ``occluded-legs``; hand: ``fingertips``)
further hides joints of any input: a joint is observed when the input has it and the setting
keeps it.

Output: a pose set (``.npz``, :class:`~nrdf_manifolds.data.PoseSet`, written atomically) with one
pose per hypothesis (the model's joints; ``nrdf show`` draws them); its provenance ``"ik"``
records per hypothesis the root position and rotation, the visible-joint MPJPE (cm), whether
the stop was reached, the steps and the prior's value. ``--png`` also draws them.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Optional, Tuple

from ..checks import check_array, check_finite
from ..errors import InputError, NRDFError, missing_joints
from ._help import HelpFormatter
from ._paths import check_not_input, check_output_file, check_suffix
from ._projection import add_projection_arguments

if TYPE_CHECKING:  # numpy is imported by the functions that run, not by --help
    import numpy as np

_FORMATS = """Observation formats (--observed), positions in the skeleton's units (cm for the body,
about 10 cm per unit for the hand), for the joints of the model's skeleton in its order
(nrdf ik --model body --list-joints):

* .npz: 'positions' (J, 3) float for every skeleton joint and 'visible' (J,) bool; optionally
  'joint_names' (J,) str to check the order. Rows of invisible joints are ignored (NaN allowed).
* .json: {"positions": {"Hand_L": [x, y, z], ...}} (the named joints are the visible ones), or
  {"positions": [[x, y, z], ...], "visible": [true, ...]} in skeleton order (null rows allowed
  for invisible joints).
* .bvh with --frame F: the joint positions of that frame of a clip on the model's skeleton;
  --setting then says which joints stay visible and --png draws the true pose in grey.

The output (--out, .npz) is a pose set of one pose per hypothesis (nrdf show draws it); its
provenance "ik" records each hypothesis' root position and rotation, visible-joint MPJPE (cm),
convergence, steps and prior value."""


def add_parser(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser(
        "ik",
        help="complete poses from partial joint positions (IK with a prior)",
        usage="%(prog)s --observed FILE --out HYPOTHESES.npz [options]\n       %(prog)s --list-joints [--model MODEL]",
        description=(
            "Solve inverse kinematics from the observed joint positions of --observed (npz, json, or a BVH "
            "frame) with the prior as a loss term (paper Sec. 5.3): several diverse hypotheses, each "
            "stopping once the visible joints are within --stop-cm."
        ),
        epilog=_FORMATS,
        formatter_class=HelpFormatter,
    )
    needed = p.add_argument_group("required (unless --list-joints)")
    needed.add_argument("--observed", type=Path, help="observations: .npz, .json or .bvh (with --frame); formats below")
    needed.add_argument("--out", type=Path, help="output pose set (.npz) of the hypotheses")
    p.add_argument(
        "--model", default="body", help="shipped prior (body, hand), a checkpoint folder, or official:FOLDER (the paper's released prior)"
    )
    p.add_argument("--frame", type=int, default=None, help="frame of a BVH input (0-based)")
    from ..tasks.ik.visibility import SETTING_DESCRIPTIONS

    settings = "; ".join(f"{k}: {v}" for k, v in SETTING_DESCRIPTIONS.items() if k != "all")
    p.add_argument("--setting", default=None, help=f"hide joints by a named setting ({settings}); default: every joint the input has")
    p.add_argument("--hypotheses", type=int, default=8, help="number of solutions")
    p.add_argument("--prior", choices=("nrdf", "none"), default="nrdf", help="nrdf: the model with RDFGrad; none: no prior")
    p.add_argument(
        "--prior-weight",
        type=float,
        default=None,
        help="RDFGrad step scale alpha per iteration, >= 0 (default 1: a full projection after each data step)",
    )
    add_projection_arguments(p, step_only=True)
    p.add_argument("--stop-cm", type=float, default=3.0, help="stop a hypothesis once its visible-joint MPJPE is below this (cm)")
    p.add_argument(
        "--body-model",
        type=Path,
        default=None,
        help="SMPL-family body model (.npz) giving the bone offsets of a prior that records none (--model official:FOLDER)",
    )
    p.add_argument(
        "--unit-cm",
        type=float,
        default=None,
        help="centimetres per skeleton unit (default: known for the Bandai body, the ManipNet hand and AMASS, else "
        "estimated from the skeleton's size and printed)",
    )
    p.add_argument(
        "--joint-map",
        type=Path,
        default=None,
        help='JSON file naming this skeleton\'s joints for --setting: {"Hand_L": "LeftHand", ...} (the Bandai names of '
        'the settings) or {"end_effectors": ["LeftHand", ...]} (a group\'s joints)',
    )
    p.add_argument("--max-steps", type=int, default=1000, help="stage-2 iterations at most, >= 1")
    p.add_argument("--seed", type=int, default=0, help="seed of the starting poses")
    p.add_argument("--png", type=Path, default=None, help="also draw the hypotheses into this PNG")
    p.add_argument("--overwrite", action="store_true", help="allow --out or --png to be the --observed file")
    p.add_argument("--list-joints", action="store_true", help="print the skeleton's joints in order and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def _read_npz(path: Path, names: Tuple[str, ...]) -> Tuple[np.ndarray, np.ndarray]:
    import numpy as np

    from ..files import read_npz

    arrays = read_npz(path, NRDFError, "observation file", ("positions", "visible"))
    if "joint_names" in arrays:
        given = tuple(str(n) for n in np.asarray(arrays["joint_names"]).reshape(-1))
        if given != names:
            raise InputError(
                f"{path}: joint_names do not match the model's skeleton ({len(given)} given, {len(names)} expected: {', '.join(names[:4])}...)"
            )
    positions, visible = arrays["positions"], arrays["visible"]
    check_array(f"{path}: positions", positions, error=NRDFError, finite=False)  # real numbers (NaN allowed for invisible joints)
    return positions.astype(np.float64), visible


def _read_json(path: Path, names: Tuple[str, ...]) -> Tuple[np.ndarray, np.ndarray]:
    import numpy as np

    from ..files import loads_json, read_text_bounded

    data = loads_json(read_text_bounded(path, NRDFError), NRDFError, str(path))
    if not isinstance(data, dict) or "positions" not in data:
        raise InputError(f"{path}: expected an object with 'positions' (see `nrdf ik --help`)")
    J = len(names)
    given = data["positions"]
    positions = np.full((J, 3), np.nan)
    if isinstance(given, dict):
        unknown = [n for n in given if n not in names]
        if unknown:
            raise InputError(f"{path}: unknown joints {unknown[:5]}; the skeleton's joints are {', '.join(names)}")
        visible = np.zeros(J, dtype=bool)
        for name, xyz in given.items():
            row = np.asarray(xyz, dtype=object)
            if row.shape != (3,) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) <= 1e300 for v in row):
                raise InputError(f"{path}: position of {name} should be three numbers, got {xyz!r}")
            positions[names.index(name)] = np.asarray(xyz, dtype=np.float64)
            visible[names.index(name)] = True
        return positions, visible
    if not isinstance(given, list) or "visible" not in data:
        raise InputError(f"{path}: 'positions' should be an object {{joint: [x, y, z]}}, or a list with a 'visible' list")
    if len(given) != J:
        raise InputError(f"{path}: 'positions' has {len(given)} rows, the skeleton has {J} joints")
    for j, xyz in enumerate(given):
        if xyz is None:
            continue
        if (
            not isinstance(xyz, list)
            or len(xyz) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) <= 1e300 for v in xyz)
        ):
            raise InputError(f"{path}: row {j} ({names[j]}) should be three numbers or null, got {xyz!r}")
        positions[j] = xyz
    visible = data["visible"]
    if not isinstance(visible, list) or not all(isinstance(v, bool) for v in visible):
        raise InputError(f"{path}: 'visible' should be a list of true/false")
    return positions, np.asarray(visible, dtype=bool)


def _read_bvh(path: Path, frame: Optional[int], skeleton) -> np.ndarray:
    import torch

    from ..data import load_bvh

    if frame is None:
        raise InputError(f"{path}: a BVH input needs --frame (which frame's joint positions to observe)")
    motion = load_bvh(path)
    if not 0 <= frame < motion.num_frames:
        raise InputError(f"{path}: --frame {frame} out of range for {motion.num_frames} frames")
    missing = [n for n in skeleton.names if n not in motion.skeleton.names]
    if missing:
        raise InputError(f"{path}: the clip " + missing_joints(missing, len(skeleton.names), "the model skeleton's"))
    # The file's own forward kinematics, every joint's translation channels included: a joint the
    # model's skeleton drops (Bandai's joint_Root, which translates in some clips) moves the
    # joints below it, and the model's root position absorbs that.
    world = motion.positions(dtype=torch.float64)[frame].numpy()
    return world[motion.skeleton.indices(skeleton.names)]


def _body_model_skeleton(path: Path, skeleton):
    """The model's skeleton with bone offsets from an SMPL-family body model's mean-shape rest joints
    (each joint's position minus its parent's), for a prior that records none."""
    import numpy as np

    from ..data.amass import load_body_model
    from ..data.skeleton import SMPL_BODY_JOINTS, SMPL_BODY_PARENTS, Skeleton

    names = SMPL_BODY_JOINTS if skeleton is None else skeleton.names
    if tuple(names) != tuple(SMPL_BODY_JOINTS):
        raise InputError("--body-model gives SMPL's bone offsets; this model's skeleton is not SMPL's body")
    model = load_body_model(path)
    if model.num_joints < len(SMPL_BODY_JOINTS) or tuple(model.parents[: len(SMPL_BODY_JOINTS)]) != tuple(SMPL_BODY_PARENTS):
        raise InputError(f"{path}: not an SMPL-family body model (its first {len(SMPL_BODY_JOINTS)} joints' tree is not SMPL's)")
    rest = model.joint_positions()[: len(SMPL_BODY_JOINTS)]
    offsets = np.array([rest[j] - (rest[p] if p >= 0 else 0.0) for j, p in enumerate(SMPL_BODY_PARENTS)])
    return Skeleton(tuple(SMPL_BODY_JOINTS), tuple(SMPL_BODY_PARENTS), offsets)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from ..data import PoseSet
    from ..model.nrdf import load_prior
    from ..tasks.ik import SETTINGS, RDFGradPrior, solve_ik, visibility_mask

    if not args.list_joints:  # before loading anything: a bad option or output path fails at once
        if args.observed is None or args.out is None:
            raise InputError("--observed and --out are required (or --list-joints)")
        check_finite("--hypotheses", args.hypotheses, 1, 10_000, integer=True)
        check_finite("--max-steps", args.max_steps, 1, 1_000_000, integer=True)  # >= 1, as the projection's --max-steps
        check_finite("--stop-cm", args.stop_cm, 0)
        check_finite("--seed", args.seed, 0, 2**62, integer=True)
        if args.frame is not None:
            check_finite("--frame", args.frame, 0, integer=True)
        check_suffix(args.out, (".npz",), "--out", "a pose set of the hypotheses")
        check_suffix(args.png, (".png",), "--png", "a PNG image")
        check_output_file(args.out)
        check_output_file(args.png, "--png")
        check_not_input(args.out, [args.observed], args.overwrite)
        check_not_input(args.png, [args.observed], args.overwrite, "--png")
    model = load_prior(args.model)
    skeleton = model.skeleton
    if args.body_model is not None:
        skeleton = _body_model_skeleton(args.body_model, skeleton)
    if skeleton is None:
        raise InputError(f"model {args.model}: its checkpoint records no skeleton, which IK needs")
    if not skeleton.has_offsets and not args.list_joints:
        raise InputError(
            f"model {args.model}: its skeleton's bone offsets are unknown (SMPL's come with its body model): pass --body-model MODEL.npz"
        )
    names = skeleton.names
    if args.list_joints:
        print("\n".join(f"{j}\t{n}" for j, n in enumerate(names)))
        return 0
    from ._ik_units import read_joint_map, skeleton_unit

    joint_map = read_joint_map(args.joint_map)
    unit = skeleton_unit(skeleton, args.unit_cm)
    settings = SETTINGS.get(skeleton.kind, ("all",)) + (SETTINGS["body"] if joint_map else ())
    if args.setting is not None and args.setting not in settings:
        raise InputError(
            f"--setting {args.setting!r} is not one for a {skeleton.kind} skeleton; choose from {', '.join(dict.fromkeys(settings))}"
            + ("" if joint_map else " (or name its joints with --joint-map)")
        )
    if not args.observed.is_file():
        raise InputError(f"{args.observed}: {'not a regular file' if args.observed.exists() else 'no such observation file'}")
    suffix = args.observed.suffix.lower()
    truth = None
    if suffix == ".bvh":
        positions = _read_bvh(args.observed, args.frame, skeleton)
        visible = np.ones(len(names), dtype=bool)
        truth = positions
    elif args.frame is not None:
        raise InputError("--frame applies to a BVH input only")
    elif suffix == ".npz":
        positions, visible = _read_npz(args.observed, names)
    elif suffix == ".json":
        positions, visible = _read_json(args.observed, names)
    else:
        raise InputError(f"{args.observed}: unknown observation format {suffix!r}; use .npz, .json or .bvh")
    if args.setting is not None:
        if visible.dtype != np.bool_ or visible.shape != (len(names),):
            raise InputError(
                f"{args.observed}: visible should be a bool mask of shape ({len(names)},), got {visible.dtype} {visible.shape}"
            )
        try:
            visible = visible & visibility_mask(skeleton, args.setting, joint_map)
        except ValueError as exc:
            raise InputError(
                f"--setting {args.setting}: {exc}; name this skeleton's joints with --joint-map FILE.json, e.g. "
                '{"Hand_L": "LeftHand", "Hand_R": "RightHand", "Foot_L": "LeftFoot", "Foot_R": "RightFoot"}'
            ) from None

    if args.step_rule is not None and args.prior != "nrdf":
        raise InputError("--step-rule applies to --prior nrdf")
    strategy = "none" if args.prior == "none" else (RDFGradPrior(model, step_rule=args.step_rule) if args.step_rule else None)
    result = solve_ik(
        positions,
        visible,
        model,
        skeleton,
        strategy=strategy,
        hypotheses=args.hypotheses,
        prior_weight=args.prior_weight,
        max_steps=args.max_steps,
        stop_mpjpe_cm=args.stop_cm,
        unit_cm=unit.cm,
        generator=torch.Generator().manual_seed(args.seed),
        progress=not args.quiet,
    )
    H = args.hypotheses
    info = {
        "observed": args.observed.name,
        "frame": args.frame,
        "setting": args.setting,
        "visible_joints": [n for n, v in zip(names, visible.tolist()) if v],
        "prior": result.prior,
        "stop_mpjpe_cm": args.stop_cm,
        "root_positions": result.root_positions.tolist(),
        "root_rotations": result.root_rotations.tolist(),
        "mpjpe_cm": result.mpjpe_cm.tolist(),
        "converged": result.converged.tolist(),
        "steps": result.steps.tolist(),
        "prior_values": None if result.prior_values is None else result.prior_values.tolist(),
    }
    out = PoseSet(
        quaternions=result.poses,
        skeleton=skeleton,
        joint_names=result.joint_names,
        clips=(f"ik:{args.observed.stem}",),
        clip_ids=np.zeros(H, dtype=np.int32),
        frame_ids=np.arange(H, dtype=np.int32),
        fps=1.0,
        split="all",
        provenance={"ik": info},
        display_rotation=result.root_rotations[0],
    )
    from ..files import staged_paths

    with staged_paths(args.out, args.png) as (out_tmp, png_tmp):  # both or neither
        out.save(out_tmp)
        if args.png is not None:
            from ..viz import draw_poses, save_figure

            titles = [f"{h}: {float(e):.1f} cm" for h, e in enumerate(result.mpjpe_cm)]
            overlay = None if truth is None else torch.from_numpy(truth).float().expand(H, -1, -1)
            marks = torch.from_numpy(np.asarray(positions, dtype=np.float32)).expand(H, -1, -1)
            save_figure(
                draw_poses(
                    skeleton,
                    result.positions,
                    titles=titles,
                    truth=overlay,
                    targets=marks,
                    target_mask=visible,
                    columns=min(H, 4),
                    legend="blue: hypotheses; red x: the visible targets" + ("; green dashed: the true pose" if truth is not None else ""),
                ),
                png_tmp,
            )
    e = result.mpjpe_cm
    f = "" if result.prior_values is None else f", prior f median {float(result.prior_values.median()):.3f}"
    print(
        f"ik: {H} hypotheses from {int(visible.sum())} of {len(names)} joints visible"
        f"{f' ({args.setting})' if args.setting else ''}: visible MPJPE mean {float(e.mean()):.2f} cm (max {float(e.max()):.2f}), "
        f"{int(result.converged.sum())}/{H} below {args.stop_cm:g} cm, steps mean {float(result.steps.float().mean()):.1f}"
        f"{f}; wrote {args.out}" + (f" and {args.png}" if args.png else "")
    )
    return 0
