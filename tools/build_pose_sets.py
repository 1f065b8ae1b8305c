"""Rebuild the shipped pose sets from the raw motion capture with ``nrdf prepare``.

    python tools/build_pose_sets.py --data DATA [--out nrdf_manifolds/assets]

``DATA`` holds the raw clips: ``bandai-1/`` and ``bandai-2/`` (Bandai Namco Research Motion
Dataset 1 and 2, with bandai-1's ``splits.tsv``) and ``hands/`` (ManipNet), see ATTRIBUTION.md.

Body (Bandai Namco Research Motion Dataset): ``body-train`` and ``body-val`` from bandai-1 by its
``splits.tsv``, ``body-test`` from all of bandai-2. Hand (ManipNet right hand): ``hand-train`` from
cube_med2, cyl_med3, mug1, teapot2, teapot3 and ``hand-val`` from mug3, resampled from 120 to 30 fps.
Each train set is re-centred by its own per-joint Karcher mean, the other sets by the train set's.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import List

from nrdf_manifolds.cli import main as nrdf

ASSETS = Path(__file__).resolve().parents[1] / "nrdf_manifolds" / "assets"

HAND_TRAIN = ("cube_med2", "cyl_med3", "mug1", "teapot2", "teapot3")
HAND_VAL = ("mug3",)


def commands(data: Path, out: Path) -> List[List[str]]:
    """The ``nrdf prepare`` argument lists that make every shipped set, in order."""
    b1, b2, hands = data / "bandai-1", data / "bandai-2", data / "hands"
    splits = str(b1 / "splits.tsv")
    body_ref = str(out / "body-train.npz")
    hand_ref = str(out / "hand-train.npz")

    def hand_files(names):
        return [str(hands / f"{n}_rightHand.bvh") for n in names]

    return [
        ["prepare", str(b1), "--splits", splits, "--split", "train", "--recenter", "--out", body_ref],
        ["prepare", str(b1), "--splits", splits, "--split", "val", "--reference", body_ref, "--out", str(out / "body-val.npz")],
        [
            "prepare",
            str(b2),
            "--splits",
            str(b2 / "splits.tsv"),
            "--split",
            "test",
            "--reference",
            body_ref,
            "--out",
            str(out / "body-test.npz"),
        ],
        ["prepare", *hand_files(HAND_TRAIN), "--fps", "30", "--split", "train", "--recenter", "--out", hand_ref],
        ["prepare", *hand_files(HAND_VAL), "--fps", "30", "--split", "val", "--reference", hand_ref, "--out", str(out / "hand-val.npz")],
    ]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="folder with bandai-1/, bandai-2/ and hands/ (see ATTRIBUTION.md)")
    parser.add_argument("--out", type=Path, default=ASSETS, help="where to write the sets")
    args = parser.parse_args(argv)
    for cmd in commands(args.data, args.out):
        print("nrdf " + " ".join(cmd))
        status = nrdf(cmd)
        if status:
            return status
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
