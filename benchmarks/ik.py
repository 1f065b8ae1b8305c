"""IK from partial joint observations with different priors (paper Tables 3 and 5, Sec. 5.3).

For held-out poses (``body-val``, ``body-test``; ``hand-val`` for the hand) the positions of some
joints are observed (settings: ``occluded-arm``, ``end-effectors``, ``occluded-legs``; hand:
``fingertips``) and :func:`nrdf_manifolds.tasks.ik.solve_ik_batch` completes each with ``H``
hypotheses per prior, every hypothesis stopping at a visible-joint MPJPE below 3 cm (the paper's
rule; 1 cm for the hand, whose fingers are 7-9 cm long and which reaches 3 cm with no iteration
at all). Rows:

* ``none``: the data term alone from the same starts;
* ``GMM`` (``gmm-body``), ``VAE`` (``vae-body``, through its latent, VPoser-Random): the other
  baselines of ``benchmarks/train_baselines.py`` (work folder ``--baselines``; trained by it if
  missing);
* ``Pose-NDF-style``: an NRDF trained on Pose-NDF's sampler (``benchmarks/train.py --only
  posendf-sampler``), a cost with Euclidean Adam + renormalisation, starts projected by
  ``sgd-renorm`` (Pose-NDF's projection);
* ``NRDF``: the shipped prior, RDFGrad projection then data step + RDFGrad step per iteration;
  ``NRDF (Adam on f)``: the same field as a cost in one Adam objective (isolates the optimiser);
  ``NRDF, data starts``: starts by Alg. 1 around training poses (sigma pi/4, the generation
  task's default, :func:`nrdf_manifolds.tasks.generation.initial_poses`) instead of around the
  prior's mean pose (sigma 1), i.e. hypotheses seeded by the prior's own generator, as the VAE's
  are by its latent (diversity against realism).

Metrics (over the hypotheses of all observed poses of a setting): FID between the hypotheses'
joint positions and the held-out set's (root at the origin, turned by the set's display rotation,
metres as the paper's SMPL positions), APD over the ``H`` hypotheses of one observation (cm,
averaged over observations), dNN to the training poses (rad, L2 pose distance, exact search),
the visible-joint MPJPE (cm) and the share of hypotheses below the stop, the hidden joints' error
against the true pose (cm), stage-2 iterations, and wall time per observation (all hypotheses of
a setting run as one batch; the time is the batch's divided by the number of observations).
``+-`` is a 95% interval over observations (1.96 standard errors).

    python -m benchmarks.ik [--poses 40] [--hypotheses 8] [--hand-poses 40] [--out benchmark-results/ik.json]

About 8 minutes with the defaults on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

import numpy as np
import torch

from benchmarks import _provenance
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.files import atomic_path, json_safe
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.tasks.ik import CostPrior, LatentPrior, RDFGradPrior, solve_ik_batch, visibility_mask
from nrdf_manifolds.tasks.metrics import apd, dnn, fid, mpjpe, positions_cm, unit_cm

#: Where results go unless --out says otherwise: a working folder, not the committed
#: benchmarks/results/ (pass --out benchmarks/results/... to update those tables).
RESULTS = Path("benchmark-results")
BODY_SETTINGS = ("occluded-arm", "end-effectors", "occluded-legs")
#: Prior weights, chosen on body-val (12 poses x 8 hypotheses per setting) as the largest of a
#: grid with which at least 99% of the hypotheses reach the 3 cm stop in every setting
#: (NRDF alpha: 0.2, 0.5, 1 [2 diverges]; GMM: 0.001, 0.003, 0.01, 0.1; VAE: 0.001, 0.003,
#: 0.01, 0.1; Pose-NDF-style and NRDF-as-cost: 0.02, 0.1, 0.5).
WEIGHTS = {"gmm": 0.001, "vae": 0.003, "posendf": 0.5, "nrdf": 1.0, "nrdf-adam": 0.5}


def _ci(values: List[float]) -> float:
    v = np.asarray(values, dtype=np.float64)
    return float(1.96 * v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else float("nan")


def _baseline(name: str, work: Path, notes: List[str]):
    """A saved baseline prior from ``work/name``, trained by benchmarks/train_baselines.py if missing."""
    folder = work / name
    try:
        from nrdf_manifolds.baselines import load_baseline
    except ImportError as exc:  # the baselines package is another issue's
        notes.append(f"{name}: nrdf_manifolds.baselines unavailable ({exc}); row skipped")
        return None
    if not (folder / "config.json").is_file():
        try:
            from benchmarks import train_baselines

            train_baselines.main(["--work", str(work), "--only", name, "--quiet"])
        except Exception as exc:  # report the gap instead of failing the whole table
            notes.append(f"{name}: could not be trained ({type(exc).__name__}: {exc}); row skipped")
            return None
    return load_baseline(folder) if not name.startswith("posendf") else NRDF.load(folder)


def _priors(kind: str, model: NRDF, train: torch.Tensor, args, notes: List[str]) -> Dict[str, Dict[str, Any]]:
    """name -> {"prior": spec, "options": extra solve options}, for the rows ``--only`` keeps."""
    wanted = lambda name: not args.only or name in args.only  # noqa: E731
    rows: Dict[str, Dict[str, Any]] = {}
    if wanted("none"):
        rows["none"] = {"prior": "none"}
    if wanted("GMM"):
        gmm = _baseline(f"gmm-{kind}", args.baselines, notes)
        if gmm is not None:
            rows["GMM"] = {"prior": CostPrior(gmm, weight=WEIGHTS["gmm"], name="gmm")}
    if wanted("VAE"):
        vae = _baseline(f"vae-{kind}", args.baselines, notes)
        if vae is not None:
            rows["VAE"] = {"prior": LatentPrior(vae, weight=WEIGHTS["vae"])}
    if wanted("Pose-NDF-style"):
        posendf_folder = args.posendf if kind == "body" else args.baselines / "posendf-hand"
        if (posendf_folder / "config.json").is_file():
            field = NRDF.load(posendf_folder)
            rows["Pose-NDF-style"] = {
                "prior": CostPrior(field, weight=WEIGHTS["posendf"], euclidean=True, stage1_method="sgd-renorm", name="posendf")
            }
        else:
            notes.append(f"Pose-NDF-style {kind} prior: no model at {posendf_folder}; row skipped")
    if wanted("NRDF (Adam on f)"):
        rows["NRDF (Adam on f)"] = {"prior": CostPrior(model, weight=WEIGHTS["nrdf-adam"], stage1_method="rdfgrad", name="nrdf-adam")}
    if wanted("NRDF, data starts"):
        rows["NRDF, data starts"] = {
            "prior": RDFGradPrior(model, weight=WEIGHTS["nrdf"]),
            "options": {"init": "data", "init_data": train, "init_sigma": math.pi / 4},
        }
    if wanted("NRDF"):
        rows["NRDF"] = {"prior": RDFGradPrior(model, weight=WEIGHTS["nrdf"])}
    return rows


def _evaluate(
    setname: str,
    setting: str,
    model: NRDF,
    data: PoseSet,
    train: torch.Tensor,
    reference_pos: torch.Tensor,
    rows: Dict[str, Dict[str, Any]],
    count: int,
    args,
) -> Dict[str, Any]:
    rng = np.random.default_rng(args.seed)
    idx = np.sort(rng.choice(len(data), size=min(count, len(data)), replace=False))
    observed = data.positions(idx)  # (P, J, 3) skeleton units, root at its rest offset
    truth_local = model.select(data.subset(idx))
    skeleton = model.skeleton
    visible = visibility_mask(skeleton, setting)
    hidden = torch.from_numpy(~visible)
    unit = unit_cm(skeleton)
    stop = args.hand_stop_cm if skeleton.kind == "hand" else 3.0
    out: Dict[str, Any] = {
        "set": setname,
        "setting": setting,
        "poses": len(idx),
        "visible": int(visible.sum()),
        "stop_cm": stop,
        "rows": {},
    }
    for name, row in rows.items():
        started = time.perf_counter()
        results = solve_ik_batch(
            observed,
            visible,
            model,
            strategy=row["prior"],
            hypotheses=args.hypotheses,
            max_steps=args.max_iters,
            stop_mpjpe_cm=stop,
            generator=torch.Generator().manual_seed(args.seed),
            **row.get("options", {}),
        )
        seconds = (time.perf_counter() - started) / len(idx)
        poses = torch.cat([r.poses for r in results])
        d = dnn(poses, train)
        shown = positions_cm(skeleton, model.joint_names, poses, root_rotation=data.display_rotation) / 100.0
        per_apd = [apd(r.positions) * unit for r in results]
        per_dnn = [float(x.mean()) for x in d.split(args.hypotheses)]
        per_vis = [float(r.mpjpe_cm.mean()) for r in results]
        per_hidden = [float(mpjpe(r.positions, o, hidden).mean()) * unit for r, o in zip(results, observed)] if bool(hidden.any()) else []
        out["rows"][name] = {
            "fid_m2": fid(shown, reference_pos),
            "apd_cm": float(np.mean(per_apd)),
            "apd_ci": _ci(per_apd),
            "dnn_rad": float(np.mean(per_dnn)),
            "dnn_ci": _ci(per_dnn),
            "mpjpe_visible_cm": float(np.mean(per_vis)),
            "reached_stop": float(torch.cat([r.converged for r in results]).float().mean()),
            "hidden_error_cm": float(np.mean(per_hidden)) if per_hidden else None,
            "iterations": float(torch.cat([r.steps for r in results]).float().mean()),
            "seconds_per_observation": seconds,
        }
        if args.figure and setname == args.figure[0] and setting == args.figure[1] and name in ("NRDF", "VAE"):
            out.setdefault("figure", {})[name] = {
                "positions": results[0].positions[:4],
                "truth": observed[0],
                "mpjpe": results[0].mpjpe_cm[:4],
            }
        r = out["rows"][name]
        print(
            f"  {setname:9s} {setting:14s} {name:17s} FID {r['fid_m2']:.3f} APD {r['apd_cm']:6.2f} dNN {r['dnn_rad']:.3f} "
            f"vis {r['mpjpe_visible_cm']:.2f} stop {r['reached_stop']:.3f} hidden {r['hidden_error_cm'] or 0:.1f} it {r['iterations']:.1f} {seconds:.2f}s",
            flush=True,
        )
    # Reference: the held-out true poses themselves.
    out["truth_dnn_rad"] = float(dnn(truth_local, train).mean())
    return out


def _figure(cases: Dict[str, Any], skeleton, path: Path, title: str) -> None:
    from nrdf_manifolds.viz import draw_poses, save_figure

    names = [n for n in ("NRDF", "VAE") if n in cases]
    positions = torch.cat([cases[n]["positions"] for n in names])
    titles = [f"{n} {h}: {float(e):.1f} cm" for n in names for h, e in enumerate(cases[n]["mpjpe"])]
    truth = cases[names[0]]["truth"].expand(positions.shape[0], -1, -1)
    fig = draw_poses(skeleton, positions, titles=titles, columns=4, overlay=truth)
    fig.subplots_adjust(top=0.9)  # room for the title above draw_poses' tight layout
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


def _findings(cases: List[Dict[str, Any]]) -> List[str]:
    """The comparisons the issue asks about, counted over the cases (so they follow the numbers)."""

    def count(test) -> str:
        hits = [f"{c['set']} {c['setting']}" for c in cases if test(c["rows"])]
        return f"{len(hits)} of {len(cases)}"

    have = lambda *names: lambda rows: all(n in rows for n in names)  # noqa: E731
    out = []
    if all(have("NRDF")(c["rows"]) for c in cases):
        out.append(f"- NRDF: every hypothesis below the stop in {count(lambda r: r['NRDF']['reached_stop'] == 1.0)} cases.")
    if all(have("NRDF", "none")(c["rows"]) for c in cases):
        out.append(f"- NRDF dNN below no prior's in {count(lambda r: r['NRDF']['dnn_rad'] < r['none']['dnn_rad'])} cases.")
    if all(have("NRDF", "VAE")(c["rows"]) for c in cases):
        out.append(
            f"- NRDF APD above the VAE's in {count(lambda r: r['NRDF']['apd_cm'] > r['VAE']['apd_cm'])} cases, "
            f"dNN below the VAE's in {count(lambda r: r['NRDF']['dnn_rad'] < r['VAE']['dnn_rad'])}."
        )
    if all(have("NRDF, data starts", "VAE")(c["rows"]) for c in cases):
        out.append(
            f"- NRDF with data starts: APD above the VAE's in {count(lambda r: r['NRDF, data starts']['apd_cm'] > r['VAE']['apd_cm'])} "
            f"cases, dNN below the VAE's in {count(lambda r: r['NRDF, data starts']['dnn_rad'] < r['VAE']['dnn_rad'])}."
        )
    if all(have("NRDF", "NRDF (Adam on f)")(c["rows"]) for c in cases):
        out.append(
            f"- The same field stepped by RDFGrad (split) rather than as an Adam cost: lower dNN in "
            f"{count(lambda r: r['NRDF']['dnn_rad'] < r['NRDF (Adam on f)']['dnn_rad'])} cases."
        )
    if all(have("NRDF", "Pose-NDF-style")(c["rows"]) for c in cases):
        out.append(
            f"- NRDF dNN below the Pose-NDF-style prior's in {count(lambda r: r['NRDF']['dnn_rad'] < r['Pose-NDF-style']['dnn_rad'])} cases."
        )
    return out


def render(summary: Dict[str, Any], figure_name: str) -> str:
    """The Markdown report of a :func:`main` summary (also ``--render`` from a saved JSON)."""
    a = summary["settings"]
    cases = summary["cases"]
    lines = [
        f"IK from partial joints (paper Tables 3/5) on held-out poses: {a['poses']} body poses per set and setting, "
        f"{a['hand_poses']} hand poses, {a['hypotheses']} hypotheses each, stop at visible MPJPE < 3 cm (hand: "
        f"{a['hand_stop_cm']:g} cm) or {a['max_iters']} iterations; seed {a['seed']}; {summary['seconds']:.0f} s in all on 2 shared "
        "CPU cores (one torch thread; other jobs ran alongside, so times are indicative). `python -m benchmarks.ik` (defaults).",
        "Prior weights chosen on body-val (see WEIGHTS in benchmarks/ik.py): body-val rows are the tuning set, body-test and hand-val are not.",
        "FID: joint positions in metres vs the whole held-out set; APD over the hypotheses of one observation (cm); dNN to the training poses "
        "(rad, L2); 'stop': share of hypotheses below the stop; 'hidden': error of the hidden joints against the true pose (cm); "
        "time: per observation, all its hypotheses (batched per setting; a batch runs until its slowest hypothesis stops).",
        "",
        "Findings (counted from the tables below):",
        *_findings(cases),
        "",
    ]
    for case in cases:
        lines += [
            f"### {case['set']}, {case['setting']} ({case['visible']} joints visible, {case['poses']} poses; the true poses' own dNN: {case['truth_dnn_rad']:.3f} rad)",
            "",
            "| prior | FID | APD (cm) | dNN (rad) | visible MPJPE (cm) | stop | hidden err (cm) | iterations | s / observation |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for name, r in case["rows"].items():
            hidden = "-" if r["hidden_error_cm"] is None else f"{r['hidden_error_cm']:.1f}"
            lines.append(
                f"| {name} | {r['fid_m2']:.3f} | {r['apd_cm']:.2f} ± {r['apd_ci']:.2f} | {r['dnn_rad']:.3f} ± {r['dnn_ci']:.3f} | "
                f"{r['mpjpe_visible_cm']:.2f} | {100 * r['reached_stop']:.1f}% | {hidden} | {r['iterations']:.1f} | {r['seconds_per_observation']:.2f} |"
            )
        lines.append("")
    if summary["notes"]:
        lines += ["Notes:", *[f"- {n}" for n in summary["notes"]], ""]
    lines.append(f"![hypotheses]({figure_name}): {summary['settings'].get('figure_caption', '')}")
    return "\n".join(lines) + "\n"


def main(argv: Optional[List[str]] = None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--poses", type=int, default=40, help="held-out body poses per set and setting")
    parser.add_argument("--hand-poses", type=int, default=40)
    parser.add_argument("--hypotheses", type=int, default=8)
    parser.add_argument("--max-iters", type=int, default=1000)
    parser.add_argument("--hand-stop-cm", type=float, default=1.0)
    parser.add_argument("--sets", nargs="+", default=["body-val", "body-test", "hand-val"])
    parser.add_argument("--only", nargs="+", default=None, help="row names to run (default all)")
    parser.add_argument("--baselines", type=Path, default=Path("/tmp/nrdf-baselines"))
    parser.add_argument("--posendf", type=Path, default=Path("/tmp/nrdf-ablations/models/posendf-sampler"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "ik.json", help="the JSON (the .png beside it)")
    parser.add_argument("--render", action="store_true", help="only print the tables of OUT (no solving)")
    args = parser.parse_args(argv)
    if args.render:
        summary = json.loads(args.out.read_text())
        print(render(summary, args.out.with_suffix(".png").name))
        return summary
    args.figure = ("body-test", "end-effectors")
    args.figure_caption = (
        f"{args.figure[0]}, {args.figure[1]}, first pose: 4 hypotheses each of NRDF (top) and the VAE (bottom), true pose in grey"
    )
    torch.set_num_threads(1)
    started = time.perf_counter()
    notes: List[str] = []
    cases: List[Dict[str, Any]] = []
    figure: Dict[str, Any] = {}
    for kind in ("body", "hand"):
        sets = [s for s in args.sets if s.startswith(kind)]
        if not sets:
            continue
        model = NRDF.from_pretrained(kind)
        train = model.select(PoseSet.from_asset(f"{kind}-train"))
        rows = _priors(kind, model, train, args, notes)
        for setname in sets:
            data = PoseSet.from_asset(setname)
            reference_pos = positions_cm(model.skeleton, model.joint_names, model.select(data), root_rotation=data.display_rotation) / 100.0
            for setting in BODY_SETTINGS if kind == "body" else ("fingertips",):
                case = _evaluate(
                    setname, setting, model, data, train, reference_pos, rows, args.hand_poses if kind == "hand" else args.poses, args
                )
                figure.update(case.pop("figure", {}))
                cases.append(case)
        if figure and kind == "body":
            _figure(figure, model.skeleton, args.out.with_suffix(".png"), args.figure_caption)
    total = time.perf_counter() - started
    summary = {
        "run": _provenance.run_record(),
        "settings": _provenance.portable(vars(args)),
        "weights": WEIGHTS,
        "seconds": total,
        "notes": notes,
        "cases": cases,
    }
    with atomic_path(args.out) as tmp:
        tmp.write_text(json.dumps(json_safe(summary), allow_nan=False, indent=1))
    print(render(summary, args.out.with_suffix(".png").name))
    return summary


# ---------------------------------------------------------------------------------------------
# Its table in the docs (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def ik_table(results: Path) -> str:
    """Per case, NRDF's stop rate, dNN and APD beside the other priors' (``ik.json``)."""
    data = json.loads((results / "ik.json").read_text())
    cases = data["cases"]
    names = list(cases[0]["rows"])
    rows = ["| case | " + " | ".join(f"{n}: dNN / stop" for n in names) + " |", "|---|" + "---|" * len(names)]
    for c in cases:
        cells = []
        for n in names:
            r = c["rows"].get(n)
            cells.append("-" if r is None else f"{r['dnn_rad']:.3f} / {100 * r['reached_stop']:.0f}%")
        rows.append(f"| {c['set']}, {c['setting']} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"ik": ik_table}


if __name__ == "__main__":
    main()
