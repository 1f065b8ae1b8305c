"""Diverse pose generation (paper Table 2) on our data: FID, APD and dNN of generated poses.

For the body (Bandai Namco) and the hand (ManipNet), ``--repeats`` x ``--n`` poses per method:

* **NRDF** (the shipped prior): :func:`nrdf_manifolds.tasks.generate`, RDFGrad with the Polyak
  step, from each initialisation: ``data`` (Alg. 1 around training poses, sigma pi/4: the
  paper's text and the library's default), ``reference`` (Alg. 1 around the prior's re-centring
  reference, sigma 2: the official code's analogue) and ``uniform`` (Haar per joint);
* **Pose-NDF-style**: an NRDF trained on Pose-NDF's sampler (``benchmarks/train_baselines.py``,
  from ``benchmarks/train.py``'s ``posendf-sampler`` ablation), projected with Pose-NDF's
  ``sgd-renorm`` (Euclidean step then renormalisation), from the same ``data`` and ``uniform``
  starts;
* **GMM** and **VAE** (VPoser-style): :mod:`nrdf_manifolds.baselines`, sampled directly;
* the comparators of the paper's Table 2 (``benchmarks/train_baselines.py``): **GAN-S** (uniform
  latents on the sphere, decoded), **GFPose-Q** (reverse SDE on quaternions), **GFPose-A** (reverse
  SDE on joint positions: FID and APD of the generated positions themselves, whose bone lengths
  are free, as in the paper; dNN of the rotations fitted to them, which the paper leaves out), and
  **gradient prediction** / **FM-Grad** (their projection from Haar-uniform poses, FM-Grad's clock
  from t = 0; the paper does not generate with them);
* **training data** (``n`` random training poses) and **held-out data** (``n`` random
  validation poses) as references.

Metrics (:mod:`nrdf_manifolds.tasks.metrics`), joint positions by forward kinematics of the full
skeleton with the root at the origin (21 body / 17 hand joints, the root included):

* FID against all poses of the held-out set (body-val 4,335 / hand-val 1,000 poses), in m^2 for
  the body (the paper's unit) and cm^2 for the hand; n/a for the held-out row (it is drawn from
  the reference);
* APD in cm;
* dNN in rad: L2 (Riemannian) geodesic distance to the nearest training pose, exhaustive search.

Intervals: mean +- 1.96 s / sqrt(R) over the R repeats (s the standard deviation of the
per-repeat values, ddof 1; normal approximation). The baselines must be trained first:

    python -m benchmarks.train_baselines --work /tmp/nrdf-baselines
    python -m benchmarks.generate [--repeats 20] [--n 500] [--work /tmp/nrdf-baselines]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np
import torch

from benchmarks import _provenance
from nrdf_manifolds.baselines import load_baseline
from nrdf_manifolds.baselines.score import fit_rotations
from nrdf_manifolds.data import PoseSet
from nrdf_manifolds.files import atomic_path, json_safe
from nrdf_manifolds.model import NRDF
from nrdf_manifolds.tasks import generate, metrics

#: Where results go unless --out says otherwise: a working folder, not the committed
#: benchmarks/results/ (pass --out benchmarks/results/... to update those tables).
RESULTS = Path("benchmark-results")
FID_UNIT = {"body": "m^2", "hand": "cm^2"}
FID_SCALE = {"body": 0.01, "hand": 1.0}  # positions are in cm; FID of positions * scale


#: Table 2 comparators sampled by ``prior.sample``: folder prefix -> row label.
SAMPLED = {"gmm": "GMM", "vae": "VAE", "gans": "GAN-S", "gfposeq": "GFPose-Q", "gradpred": "gradient prediction", "fmgrad": "FM-Grad"}


def _methods(
    body: str, work: Path, model: NRDF, train: torch.Tensor, val: torch.Tensor, max_steps: int
) -> Tuple[Dict[str, Callable], List[str]]:
    """``{label: draw(n, generator) -> (poses, steps or None[, positions])}`` and notes on absent
    methods; ``positions (n, J, 3)`` in skeleton units, root at the origin, where a method
    generates positions rather than rotations (GFPose-A)."""
    notes: List[str] = []

    def data_rows(source: torch.Tensor) -> Callable:
        return lambda n, g: (source[torch.randint(len(source), (n,), generator=g)], None)

    def nrdf(m: NRDF, init: str, method: str) -> Callable:
        def draw(n, g):
            out = generate(m, n, generator=g, init=init, data=train if init == "data" else None, method=method, max_steps=max_steps)
            return out.poses, out.steps

        return draw

    methods: Dict[str, Callable] = {
        "training data": data_rows(train),
        "held-out data": data_rows(val),
        "NRDF (init data)": nrdf(model, "data", "rdfgrad"),
        "NRDF (init reference)": nrdf(model, "reference", "rdfgrad"),
        "NRDF (init uniform)": nrdf(model, "uniform", "rdfgrad"),
    }
    for kind, label in SAMPLED.items():
        folder = work / f"{kind}-{body}"
        if (folder / "config.json").is_file():
            prior = load_baseline(folder)
            prior.check_poses(train[:1])
            methods[label] = (lambda p: lambda n, g: (p.sample(n, g), None))(prior)
        else:
            notes.append(f"{label}: absent, no {folder} (run benchmarks/train_baselines.py)")
    folder = work / f"gfposea-{body}"
    if (folder / "config.json").is_file():
        prior = load_baseline(folder)

        def gfpose_a(n, g, p=prior):
            positions = p.sample_positions(n, g)
            return fit_rotations(p.skeleton, positions, p.joint_names, p.reference), None, positions

        methods["GFPose-A"] = gfpose_a
    else:
        notes.append(f"GFPose-A: absent, no {folder} (run benchmarks/train_baselines.py)")
    folder = work / f"posendf-{body}"
    if (folder / "config.json").is_file():
        posendf = NRDF.load(folder)
        methods["Pose-NDF-style (init data)"] = nrdf(posendf, "data", "sgd-renorm")
        methods["Pose-NDF-style (init uniform)"] = nrdf(posendf, "uniform", "sgd-renorm")
    else:
        notes.append(f"Pose-NDF-style: absent, no {folder} (run benchmarks/train_baselines.py)")
    return methods, notes


def _interval(values: List[float]) -> Dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    half = 1.96 * a.std(ddof=1) / math.sqrt(len(a)) if len(a) > 1 else float("nan")
    return {"mean": float(a.mean()), "ci95": float(half)}


def _fmt(stat: Optional[Dict[str, float]], digits: int) -> str:
    if stat is None:
        return "n/a"
    ci = "-" if math.isnan(stat["ci95"]) else f"{stat['ci95']:.{digits}f}"
    return f"{stat['mean']:.{digits}f} ± {ci}"


def run_body(body: str, args: argparse.Namespace) -> Dict[str, Any]:
    model = NRDF.from_pretrained(body)
    train_set, val_set = PoseSet.from_asset(f"{body}-train"), PoseSet.from_asset(f"{body}-val")
    train, val = model.select(train_set), model.select(val_set)
    skeleton, names = model.skeleton, model.joint_names
    scale = FID_SCALE[body]
    reference = metrics.positions_cm(skeleton, names, val) * scale
    methods, notes = _methods(body, args.work, model, train, val, args.max_steps)
    rows: Dict[str, Dict[str, List[float]]] = {m: {"fid": [], "apd": [], "dnn": [], "seconds": [], "steps": []} for m in methods}
    shown: Dict[str, torch.Tensor] = {}
    for r in range(args.repeats):
        started = time.perf_counter()
        for k, (label, draw) in enumerate(methods.items()):
            g = torch.Generator().manual_seed(args.seed + 1000 * r + k)
            t = time.perf_counter()
            poses, steps, *generated = draw(args.n, g)
            rows[label]["seconds"].append(time.perf_counter() - t)
            if steps is not None:
                rows[label]["steps"].append(float(steps.float().mean()))
            # GFPose-A: the positions it generated (bones of any length), not those of its fitted rotations
            pos = generated[0] * metrics.unit_cm(skeleton) if generated else metrics.positions_cm(skeleton, names, poses)
            rows[label]["apd"].append(metrics.apd(pos))
            if label != "held-out data":
                rows[label]["fid"].append(metrics.fid(pos * scale, reference))
            rows[label]["dnn"].append(float(metrics.dnn(poses, train, norm="l2").mean()))
            if r == 0:
                shown[label] = (poses[: args.show], generated[0][: args.show] * metrics.unit_cm(skeleton) if generated else None)
        print(f"{body} repeat {r + 1}/{args.repeats}: {time.perf_counter() - started:.1f} s", flush=True)
    summary = {
        label: {
            "fid": _interval(v["fid"]) if v["fid"] else None,
            "apd": _interval(v["apd"]),
            "dnn": _interval(v["dnn"]),
            "steps": float(np.mean(v["steps"])) if v["steps"] else None,
            "seconds": float(np.mean(v["seconds"])),
        }
        for label, v in rows.items()
    }
    _draw(body, skeleton, names, train_set.display_rotation, shown, args.out_dir / f"generate-{body}.png")
    return {"summary": summary, "per_repeat": rows, "notes": notes}


def _draw(body: str, skeleton, names, display: torch.Tensor, shown: Dict[str, torch.Tensor], path: Path) -> None:
    from nrdf_manifolds.viz import draw_poses, save_figure

    labels = [label for label in shown if label != "held-out data"]
    from nrdf_manifolds.math.quaternion import qrotate

    count = min(len(shown[label][0]) for label in labels)

    def drawn(label):
        poses, positions = shown[label]
        if positions is not None:  # generated positions (GFPose-A), turned like the others
            p = positions[:count]
            return qrotate(display.to(p).expand(*p.shape[:-1], 4), p)
        return metrics.positions_cm(skeleton, names, poses[:count], root_rotation=display)

    pos = torch.cat([drawn(label) for label in labels])
    titles = [f"{label} #{i}" if i == 0 else f"#{i}" for label in labels for i in range(count)]
    save_figure(draw_poses(skeleton, pos, titles=titles, columns=count), path)


def _targets(summary: Dict[str, Any]) -> List[str]:
    """The issue's targets: NRDF more diverse than the VAE, more realistic than Pose-NDF-style."""
    out = []
    nrdf, vae = summary.get("NRDF (init data)"), summary.get("VAE")
    if nrdf and vae:
        met = nrdf["apd"]["mean"] > vae["apd"]["mean"]
        out.append(
            f"- APD of NRDF (init data) > VAE: {nrdf['apd']['mean']:.2f} vs {vae['apd']['mean']:.2f} cm: **{'met' if met else 'not met'}**"
        )
    for init in ("data", "uniform"):
        a, b = summary.get(f"NRDF (init {init})"), summary.get(f"Pose-NDF-style (init {init})")
        if a and b:
            for key, name in (("dnn", "dNN"), ("fid", "FID")):
                met = a[key]["mean"] < b[key]["mean"]
                out.append(
                    f"- {name} of NRDF < Pose-NDF-style, both from init {init}: {a[key]['mean']:.4g} vs {b[key]['mean']:.4g}: **{'met' if met else 'not met'}**"
                )
    return out


def _caveats() -> List[str]:
    """What the table does and does not show (static; the numbers above come from the run)."""
    return [
        "",
        "### Reading the table",
        "",
        "- NRDF (init data), the library's default, starts from Alg. 1 noise around training poses (the paper's "
        "Sec. 4.2 text) and lands on the prior's zero set: its FID and APD match the training data's, so its "
        "diversity is bounded by the data's. The field's zero set is wider than the training poses (held-out poses "
        "lie 0.5 rad from them and get f = 0), which is why dNN is 0.3 rad, not 0.",
        "- NRDF (init reference) needs no data but stays near the mean pose; from uniform starts the field, trained "
        "on noise up to about 2 rad, projects more diverse and less realistic poses.",
        "- The APD target depends on the VAE's KL weight: at the default beta = 0.01 the VAE is less diverse "
        "than NRDF; a single check (not part of this run) at beta = 0.003 gave samples as diverse as the data "
        "(APD 15.3 cm) with a larger dNN (0.74 rad), at beta = 0.1 APD 11.4 cm and dNN 0.47 rad.",
        "- Pose-NDF-style is our NRDF network trained on Pose-NDF's noise (L2 nearest-neighbour labels, not "
        "Pose-NDF's 1 - |<q, p>| distance averaged over 5 neighbours) and projected with Pose-NDF's sgd-renorm. Its "
        "training noise stays close to the data, and its field has zeros far from it: uniform starts (dNN about "
        "4.8 rad on the body) reach f = 0 in a few steps still about 4 rad from any training pose, the failure "
        "the paper reports for Pose-NDF (its Table 2: APD 37.8 cm, FID 3.92).",
        "- GMM samples are as diverse as the data with a low FID (the FID compares only the means and "
        "covariances of the positions, which a Gaussian model of the rotations reproduces well); on the body its dNN is twice NRDF's, "
        "on the hand slightly above it.",
    ]


def main(argv=None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--n", type=int, default=500)
    parser.add_argument("--work", type=Path, default=Path("/tmp/nrdf-baselines"))
    parser.add_argument("--bodies", nargs="+", choices=("body", "hand"), default=["body", "hand"])
    parser.add_argument("--max-steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--show", type=int, default=5, help="samples per method drawn in the PNG")
    parser.add_argument("--jobs", type=int, default=1, help="processes: 2 runs the body and the hand side by side (one torch thread each)")
    parser.add_argument(
        "--out-dir", type=Path, default=RESULTS, help="folder for the table, JSON and PNGs (the committed ones: benchmarks/results)"
    )
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.n < 2:
        parser.error("--repeats must be >= 1 and --n >= 2")
    started = time.perf_counter()
    if args.jobs > 1 and len(args.bodies) > 1:  # one process per skeleton, one torch thread each
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(
            min(args.jobs, len(args.bodies)),
            mp_context=multiprocessing.get_context("spawn"),
            initializer=torch.set_num_threads,
            initargs=(1,),
        ) as pool:
            futures = {body: pool.submit(run_body, body, args) for body in args.bodies}
            results = {body: f.result() for body, f in futures.items()}
    else:
        results = {body: run_body(body, args) for body in args.bodies}
    total = time.perf_counter() - started

    lines = [
        f"Pose generation (paper Table 2) on our data: {args.repeats} repeats x {args.n} poses per method "
        f"(the paper: 20 x 500), projection at most {args.max_steps} steps; {total / 60:.1f} min on this 2-core machine "
        f"(one torch thread{f' per process, {args.jobs} processes' if args.jobs > 1 else ''}). `python -m benchmarks.generate "
        f"--repeats {args.repeats} --n {args.n}` after `python -m benchmarks.train_baselines`.",
        "",
        "± is the 95% interval of the mean over repeats (1.96 s / sqrt(R), normal approximation). FID: Fréchet "
        "distance of Gaussians fitted to the flattened joint positions (root at the origin, root joint included) "
        "against all poses of the held-out set (body-val, hand-val), body in m^2 (the paper's unit), hand in cm^2. "
        "APD: mean over pairs of poses of the mean joint distance, cm (hand: 1 BVH unit = 10 cm). dNN: L2 geodesic "
        "distance to the nearest training pose, rad (exhaustive search). Steps: mean projection steps; s: seconds "
        f"per {args.n} poses.",
    ]
    for body, res in results.items():
        unit = FID_UNIT[body]
        lines += ["", f"### {body}", "", f"| method | FID ({unit}) ↓ | APD (cm) ↑ | dNN (rad) ↓ | steps | s |", "|---|---|---|---|---|---|"]
        for label, s in res["summary"].items():
            steps = "-" if s["steps"] is None else f"{s['steps']:.1f}"
            lines.append(
                f"| {label} | {_fmt(s['fid'], 4 if body == 'body' else 3)} | {_fmt(s['apd'], 2)} | {_fmt(s['dnn'], 3)} | {steps} | {s['seconds']:.1f} |"
            )
        lines += [""] + [f"- {note}" for note in res["notes"]]
        lines += ["Targets (NRDF more diverse than the VAE, more realistic than Pose-NDF-style):"] + _targets(res["summary"])
        lines += ["", f"![{body} samples](generate-{body}.png)"]
    lines += _caveats()
    text = "\n".join(lines) + "\n"
    print(text)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    payload = {
        "run": _provenance.run_record(),
        "settings": {k: str(v) for k, v in _provenance.portable(vars(args)).items()},
        "minutes": total / 60,
        "results": results,
    }
    with atomic_path(args.out_dir / "generate.json") as tmp:
        tmp.write_text(json.dumps(json_safe(payload), allow_nan=False, indent=1))
    return results


# ---------------------------------------------------------------------------------------------
# Its table in the docs (collected by ``python -m benchmarks.report`` through :data:`SECTIONS`)


def generate_table(results: Path, body: str = "body") -> str:
    """FID, APD and dNN per method with 95% intervals (``generate.json``)."""
    data = json.loads((results / "generate.json").read_text())["results"][body]["summary"]

    def cell(m, fmt):
        return "-" if m is None else f"{m['mean']:{fmt}} ± {m['ci95']:{fmt}}"

    rows = [f"| {body} | FID | APD (cm) | dNN (rad) | steps |", "|---|---|---|---|---|"]
    for name, r in data.items():
        steps = "-" if r.get("steps") is None else f"{r['steps']:.1f}"
        rows.append(f"| {name} | {cell(r['fid'], '.3f')} | {cell(r['apd'], '.2f')} | {cell(r['dnn'], '.3f')} | {steps} |")
    return "\n".join(rows)


#: The generated sections of the README and docs pages this benchmark owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"generate": generate_table}


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
