"""``nrdf train``: train an NRDF prior from a training set (see :mod:`nrdf_manifolds.train`)."""

from __future__ import annotations

import argparse

from ._help import HelpFormatter

def add_parser(sub: "argparse._SubParsersAction") -> None:
    from ..train import add_arguments

    p = sub.add_parser(
        "train",
        help="train a distance-field prior",
        description=(
            "Train an NRDF on a training set from `nrdf make-training-set`: L1 to the label plus a term "
            "keeping data poses at 0, Adam, validation and a checkpoint every epoch (resumed when the "
            "output folder holds the same run). Under torchrun --nproc_per_node=N -m nrdf_manifolds.train "
            "it trains with DistributedDataParallel."
        ),
        formatter_class=HelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ..train import run as train_run
    from ._paths import check_output_folder

    check_output_folder(args.out)

    return train_run(args)
