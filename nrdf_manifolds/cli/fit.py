"""``nrdf fit``: fit a skeleton's motion to 2-D keypoints with a prior (the library side:
:func:`nrdf_manifolds.tasks.fit.fit_motion`; the file formats: :mod:`nrdf_manifolds.tasks.fit.files`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError
from ._help import HelpFormatter
from ._paths import check_not_input, check_output_file, check_suffix

_FORMAT = """KEYPOINTS (.npz): keypoints (T, J, 2) pixels; confidence (T, J) in [0, 1] (0: missing); joints (J,)
skeleton joint names; intrinsics (3, 3); optional: extrinsics (4, 4) world-to-camera (default identity),
joint_weights (J,), root_rotation (T, 4) and root_translation (T, 3) when known (held fixed),
init_rotations (T, K, 4) a prediction to refine (the prior's joints, local, w x y z).
--out (.npz): rotations (T, K, 4), root_rotation (T, 4), root_translation (T, 3), positions (T, J, 3)
world frame in the skeleton's units, joints, prior_joints, reprojection_px (T, J), prior_values (T,).
Details: docs/fitting.md."""


def add_parser(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser(
        "fit",
        help="fit poses to 2-D keypoints with a prior (SMPLify-style)",
        description=(
            "Fit the model's skeleton to the 2-D keypoints of every frame of KEYPOINTS through a pinhole camera: "
            "a Geman-McClure reprojection error with confidences and joint weights (paper Eq. 18), a temporal "
            "term across frames and the prior (paper Eq. 16), all frames at once. The root rotation and "
            "translation are solved for unless the file gives them."
        ),
        epilog=_FORMAT,
        formatter_class=HelpFormatter,
    )
    p.add_argument("keypoints", type=Path, help="keypoints file (.npz, format below)")
    p.add_argument(
        "--model",
        default="body",
        help="shipped prior (body, hand), a checkpoint folder or official:FOLDER: the skeleton and the default prior",
    )
    p.add_argument("--out", type=Path, required=True, help="fit file to write (.npz, format below)")
    p.add_argument(
        "--prior",
        default="nrdf",
        help="nrdf (the model), none, or the folder of a baseline prior with a cost (GMM, VAE, Pose-NDF-style, GAN-S)",
    )
    p.add_argument(
        "--scheme",
        choices=("hybrid", "penalty"),
        default=None,
        help="how an NRDF prior enters: hybrid (data steps alternating with RDFGrad projections) or penalty (lambda f in the loss); default: the library's",
    )
    p.add_argument(
        "--prior-weight",
        type=float,
        default=None,
        help="the prior's weight lambda (RDFGrad's alpha for hybrid); default: the prior kind's own",
    )
    p.add_argument(
        "--temporal",
        dest="temporal_weight",
        metavar="TEMPORAL",
        type=float,
        default=None,
        help="weight of the temporal term (0: frames independent); default: the library's",
    )
    p.add_argument("--sigma", type=float, default=100.0, help="Geman-McClure scale, pixels")
    p.add_argument("--max-steps", type=int, default=None, help="iterations at most; default: the library's")
    p.add_argument("--png", type=Path, default=None, help="also draw keypoints against the reprojected fit into this PNG")
    p.add_argument(
        "--bvh-template",
        type=Path,
        default=None,
        help="also write the fitted motion as a BVH of this clip's skeleton (next to --out, .bvh)",
    )
    p.add_argument("--overwrite", action="store_true", help="allow an output to be an input file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from ..data import load_bvh
    from ..files import staged_paths
    from ..model.nrdf import load_prior
    from ..tasks.fit import DEFAULT_FIT, FitSettings, fit_motion
    from ..tasks.fit.files import read_keypoints, write_fit, write_fit_bvh

    check_suffix(args.out, (".npz",), "--out", "a fit file")
    check_suffix(args.png, (".png",), "--png", "a PNG image")
    check_output_file(args.out)
    check_output_file(args.png, "--png")
    bvh_out = None if args.bvh_template is None else args.out.with_suffix(".bvh")
    inputs = [args.keypoints, args.bvh_template]
    for path, what in ((args.out, "--out"), (args.png, "--png"), (bvh_out, "the BVH output")):
        check_not_input(path, inputs, args.overwrite, what)
    data = read_keypoints(args.keypoints)
    model = load_prior(args.model)
    skeleton = model.skeleton
    if skeleton is None:
        raise InputError(f"model {args.model}: its checkpoint records no skeleton, which fitting needs")
    template = load_bvh(args.bvh_template) if args.bvh_template is not None else None
    prior = _prior(args.prior, model)
    term = data.term(skeleton, args.sigma)
    overrides = {
        k: v
        for k, v in (
            ("scheme", args.scheme),
            ("prior_weight", args.prior_weight),
            ("temporal_weight", args.temporal_weight),
            ("max_steps", args.max_steps),
        )
        if v is not None
    }
    if data.init_rotations is not None and data.init_rotations.shape[1] != model.num_joints:
        raise InputError(f"{args.keypoints}: init_rotations has {data.init_rotations.shape[1]} joints, the prior {model.num_joints}")
    result = fit_motion(
        model,
        [term],
        strategy=prior,
        init_rotations=data.init_rotations,
        root_rotations=data.root_rotation,
        root_positions=data.root_translation,
        progress=not args.quiet,
        settings=DEFAULT_FIT,
        **overrides,
    )
    with torch.no_grad():
        residuals = term.residuals(result.positions.double())
    written = [args.out] + ([bvh_out] if template is not None else []) + ([args.png] if args.png is not None else [])
    with staged_paths(*written) as staged:  # every output staged before any is moved into place: all or none
        write_fit(staged[0], result, data.joints, residuals)
        if template is not None:
            write_fit_bvh(staged[1], result, template)
        if args.png is not None:
            from ..viz import draw_keypoint_fit, save_figure

            T = result.frames
            frames = sorted({0, T // 3, (2 * T) // 3, T - 1})
            uv = term.camera.project(result.positions.double())[:, list(term.index)]
            titles = [
                f"frame {t}: median {float(residuals[t][data.confidence[t] > 0].median()) if bool((data.confidence[t] > 0).any()) else float('nan'):.1f} px"
                for t in frames
            ]
            save_figure(
                draw_keypoint_fit(data.keypoints, uv, data.confidence, skeleton.parents, term.index, frames=frames, titles=titles),
                staged[-1],
            )
    seen = data.confidence > 0
    err = residuals[seen]
    # fit_motion records the FitSettings it ran with (FitResult types it object: its module is below solve's)
    assert isinstance(result.settings, FitSettings)
    print(
        f"fit: {result.frames} frames, {len(data.joints)} keypoint joints ({int(seen.sum())} observed), prior {result.prior}"
        f"{f' ({result.settings.scheme})' if result.prior == 'nrdf' else ''}, {result.iterations} iterations in {result.seconds:.1f} s: reprojection error median "
        f"{float(err.median()):.1f} px, p90 {float(err.quantile(0.9)):.1f} px; wrote {' and '.join(map(str, written))}"
    )
    return 0


def _prior(spec: str, model):
    if spec in ("nrdf", "none"):
        return None if spec == "nrdf" else "none"
    folder = Path(spec)
    if not folder.is_dir():
        raise InputError(f"--prior {spec}: not nrdf, none, or a baseline prior folder")
    from ..baselines import load_baseline

    return load_baseline(folder)
