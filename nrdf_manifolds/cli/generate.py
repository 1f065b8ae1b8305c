"""``nrdf generate``: generate diverse poses with a prior (paper Sec. 4.2) and write them as a pose set."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..checks import check_finite
from ..errors import InputError, NRDFError
from ._help import HelpFormatter
from ._paths import check_not_input, check_output_file, check_suffix
from ._projection import add_projection_arguments, describe_settings, projection_options

#: Most poses one command generates (each is a projection; 10**7 body poses are 3 GB).
MAX_POSES = 10_000_000


def add_parser(sub: "argparse._SubParsersAction") -> None:
    from ..optim.settings import METHODS
    from ..tasks.choices import INITS

    p = sub.add_parser(
        "generate",
        help="generate poses on a prior's zero set",
        description=(
            "Draw N poses away from the prior's manifold and project them onto its zero set "
            "(paper Sec. 4.2). The result is a pose set (.npz) of the prior's joints, re-centred by "
            "the prior's reference like the shipped sets; --png also draws some of them."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--model", default="body", help="shipped prior (body, hand), a checkpoint folder, or official:FOLDER (the paper's released prior)"
    )
    p.add_argument("--n", type=int, default=500, help="number of poses")
    p.add_argument("--out", type=Path, required=True, help="pose set to write (.npz)")
    p.add_argument("--overwrite", action="store_true", help="allow --out to be the --data file")
    p.add_argument("--png", type=Path, help="also draw the first --png-count poses into this PNG")
    p.add_argument("--png-count", type=int, default=10, help="poses drawn in the PNG")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument(
        "--init", choices=INITS, default="data", help="initial poses: Alg. 1 around data poses, around the prior's reference, or uniform"
    )
    p.add_argument(
        "--data",
        help="pose set (shipped name or .npz) whose poses init=data perturbs; default the shipped prior's training set (body-train, hand-train)",
    )
    p.add_argument("--sigma", type=float, help="Alg. 1 half-normal scale (default pi/4 for data, 2 for reference)")
    add_projection_arguments(p, methods=METHODS)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def _data_set(args: argparse.Namespace):
    from ..data.poseset import PoseSet, load_pose_set
    from ..model.checkpoint import PRETRAINED

    if args.data is not None:
        return load_pose_set(args.data)
    if args.model in PRETRAINED and not Path(args.model).exists():
        return PoseSet.from_asset(f"{args.model}-train")
    if args.init == "data":
        found = _training_poses(Path(args.model))
        if found is not None:
            print(f"data poses: the checkpoint's training set {found.provenance['training_set']} (found beside {args.model})")
            return found
        args.init = "reference"
        print(
            f"no --data, and the checkpoint's training set is not beside {args.model}: starting from Alg. 1 noise around "
            "the prior's reference pose (--init reference; pass --data POSES.npz for --init data)"
        )
    return None


def _training_poses(folder: Path):
    """The data poses of the training set a checkpoint was trained on, as a pose set, when that
    set (the name its config records) lies beside the checkpoint folder or in it and is the same
    set (its recorded fingerprint); else ``None``."""
    import numpy as np

    from ..data.poseset import PoseSet
    from ..data.skeleton import Skeleton
    from ..errors import CheckpointError
    from ..labels.training_set import load_training_set
    from ..model.checkpoint import read_config

    try:
        facts = read_config(folder)["provenance"]["training"]["train_set"]
        name, fingerprint = Path(str(facts["path"])).name, facts["poseset"]
    except (CheckpointError, KeyError, TypeError):
        return None
    for candidate in (folder.parent / name, folder / name):
        if not candidate.exists():
            continue
        try:
            ts = load_training_set(candidate, verify=False)
        except NRDFError:
            continue
        meta = ts.meta["poseset"]
        if meta.get("fingerprint") != fingerprint:
            continue
        n = int(ts.clean.shape[0])
        return PoseSet(
            quaternions=ts.clean,
            skeleton=Skeleton.from_dict(meta["skeleton"]),
            joint_names=tuple(ts.joint_names),
            clips=("training poses",),
            clip_ids=np.zeros(n, dtype=np.int32),
            frame_ids=np.arange(n, dtype=np.int32),
            fps=30.0,
            reference=ts.reference,
            recentered=bool(meta.get("recentered")),
            provenance={"training_set": str(candidate)},
        )
    return None


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from ..data.poseset import PoseSet
    from ..model.nrdf import load_prior
    from ..tasks.generation import generate

    # Every argument is checked before any work, so that a bad one leaves no output behind.
    check_finite("--n", args.n, 1, MAX_POSES, integer=True)  # the library has no cap
    options = projection_options(args)
    check_finite("--png-count", args.png_count, 1, 1000, integer=True)
    check_finite("--seed", args.seed, 0, 2**62, integer=True)
    if args.sigma is not None:
        check_finite("--sigma", args.sigma, 0, 1e6, lo_open=True)
    check_suffix(args.out, (".npz",), "--out", "a pose set")
    check_suffix(args.png, (".png",), "--png", "a PNG image")
    if args.data is not None and args.init != "data":  # the library never sees --data then
        raise InputError(f"--data is only used with --init data (got --init {args.init})")
    check_output_file(args.out)
    check_output_file(args.png, "--png")
    check_not_input(args.out, [args.data], args.overwrite)
    check_not_input(args.png, [args.data], args.overwrite, "--png")
    model = load_prior(args.model)
    if model.skeleton is None:
        raise InputError(f"{args.model}: the checkpoint records no skeleton; cannot write a pose set")
    source = _data_set(args)
    data = None
    if source is not None:
        try:
            data = model.select(source)  # a pose set without the prior's joints: PoseSetError naming them
        except NRDFError as exc:
            raise type(exc)(f"{args.data or source.provenance.get('training_set') or f'{args.model}-train'}: {exc}") from None
    result = generate(
        model,
        args.n,
        generator=torch.Generator().manual_seed(args.seed),
        init=args.init,
        data=data if args.init == "data" else None,
        sigma=args.sigma,
        method=args.method,
        progress=not args.quiet,
        **options,
    )
    display = source.display_rotation if source is not None else None
    ref = model.reference.detach().to(torch.float32)
    stored = model.recenter(result.poses).to(torch.float32)
    out = PoseSet(
        quaternions=stored,
        skeleton=model.skeleton,
        joint_names=model.joint_names,
        clips=("generated",),
        clip_ids=np.zeros(args.n, dtype=np.int32),
        frame_ids=np.arange(args.n, dtype=np.int32),
        fps=float(source.fps) if source is not None else 30.0,
        split="all",
        reference=ref,
        recentered=True,
        provenance={
            "generated": {
                "model": args.model,
                "n": args.n,
                "seed": args.seed,
                "init": args.init,
                "data": args.data or (source.provenance.get("training_set", f"{args.model}-train") if source is not None else None),
                "sigma": args.sigma,
                "method": args.method,
                "settings": result.settings.to_dict(),
            }
        },
        display_rotation=display,
    )
    fig = None
    if args.png is not None:
        from ..viz import draw_poses

        count = min(args.png_count, args.n)
        f = result.distances
        fig = draw_poses(out.skeleton, out.positions(list(range(count))), titles=[f"#{i} f={float(f[i]):.3f}" for i in range(count)])
    from ..files import staged_paths

    with staged_paths(args.out, args.png) as (out_tmp, png_tmp):  # both or neither
        out.save(out_tmp)
        if fig is not None:
            from ..viz import save_figure

            save_figure(fig, png_tmp)
    s = result.steps.float()
    print(
        f"sampled {args.n} poses with {args.method} ({describe_settings(result.settings)}) from init={args.init}: f median {float(result.distances.median()):.4f} "
        f"max {float(result.distances.max()):.4f}, steps mean {float(s.mean()):.1f} max {int(s.max())}; wrote {args.out}"
        + (f" and {args.png}" if args.png is not None else "")
    )
    return 0
