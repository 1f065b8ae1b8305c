"""The paper's Tables 1, 2 and 4 (``benchmarks/reference/paper_tables.json``) next to ours, with the ranks of the
rows both have: ``denoise.json`` (Table 1), ``generate.json`` (Table 2), ``fit.json`` (Table 4)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

#: The paper's Tables 1, 2 and 4, typed from the paper once.
PAPER = Path(__file__).resolve().parent / "reference" / "paper_tables.json"


#: Our row standing for each row of the paper's Table 1 (``denoise.json``, re-centred tables).
TABLE1_ROWS = {
    "Pose-NDF": "Pose-NDF-style: posendf-sampler field, SGD + renorm lr=1",
    "GFPose-Q": "GFPose-Q",
    "Gradient prediction w/o time": "gradient prediction w/o time",
    "FM-Dis (w/o time)": "ablation fm-sampler, project() defaults",
    "FM-Grad (w/ time)": "FM-Grad (w/ time)",
    "NRDF (alpha = 1)": "paper (Eq. 8, a=1, prop2)",
}


#: Our row standing for each row of the paper's Table 2 (``generate.json``).
TABLE2_ROWS = {
    "GMM": "GMM",
    "VPoser": "VAE",
    "GAN-S": "GAN-S",
    "Pose-NDF": "Pose-NDF-style (init uniform)",
    "GFPose-A": "GFPose-A",
    "GFPose-Q": "GFPose-Q",
    "FM-Dis": None,
    "NRDF (alpha = 0.01)": "NRDF (init data)",
}


#: The paper's Table 4 rows and ours (``fit.json``'s keypoint table).
TABLE4_ROWS = {
    "SMPLer-X": "initial prediction",
    "+ No prior": "no prior",
    "+ VPoser": "VAE (latent)",
    "+ Pose-NDF": "Pose-NDF-style",
    "+ FM-Dis": "FM-Dis",
    "+ NRDF": "NRDF (penalty)",
}


def _ranks(values: Dict[str, Optional[float]], higher_better: bool = False) -> Dict[str, int]:
    present = sorted((v, k) for k, v in values.items() if v is not None and v == v)
    if higher_better:
        present = present[::-1]
    return {k: i + 1 for i, (_, k) in enumerate(present)}


def _concordance(a: Dict[str, int], b: Dict[str, int]) -> str:
    keys = [k for k in a if k in b]
    pairs = [(i, j) for n, i in enumerate(keys) for j in keys[n + 1 :]]
    same = sum((a[i] - a[j]) * (b[i] - b[j]) > 0 for i, j in pairs)
    return f"{same} of {len(pairs)} pairs in the same order"


def _side_by_side(paper: Dict[str, Dict[str, Any]], ours: Dict[str, Dict[str, Any]], metrics: List[tuple]) -> List[str]:
    """Rows ``method | ours-row | (paper, ours, ranks) per metric``, then each metric's concordance."""
    head = "| paper's row | our row |" + "".join(f" {label}: paper | ours | rank paper / ours |" for _, _, label, _ in metrics)
    out = [head, "|---|---|" + "---|---|---|" * len(metrics)]
    ranks = {}
    for key, ours_key, label, higher in metrics:
        both = [m for m in paper if paper[m].get(key) is not None and ours.get(m, {}).get(ours_key) is not None]
        ranks[label] = (_ranks({m: paper[m][key] for m in both}, higher), _ranks({m: ours[m][ours_key] for m in both}, higher))
    for m in paper:
        cells = [m, ours.get(m, {}).get("_row") or "n/a"]
        for key, ours_key, label, _ in metrics:
            pv, ov = paper[m].get(key), ours.get(m, {}).get(ours_key)
            rp, ro = ranks[label][0].get(m), ranks[label][1].get(m)
            cells += [
                "-" if pv is None else f"{pv:.4g}",
                "-" if ov is None or ov != ov else f"{ov:.4g}",
                f"{rp} / {ro}" if rp and ro else "-",
            ]
        out.append("| " + " | ".join(cells) + " |")
    out += [""] + [f"- {label}: {_concordance(*ranks[label])} (rows with both numbers)." for _, _, label, _ in metrics]
    return out


def paper_table1(results: Path, set_name: str = "body-test") -> str:
    """The paper's Table 1 next to ours (``denoise.json``, ``set_name``'s re-centred table)."""
    paper = json.loads(PAPER.read_text())["table1"]["rows"]
    data = json.loads((results / "denoise.json").read_text())
    rows = {r["name"]: r for r in data["tables"][set_name]["recentred"]}
    ours = {}
    for m, name in TABLE1_ROWS.items():
        if name in rows:
            r = rows[name]
            ours[m] = {"_row": name, "steps": r["steps_mean"], "m2m_cm": r["position_cm"], "source_cm": r["source_position_cm"]}
    out = _side_by_side(paper, ours, [("steps", "steps", "steps", False), ("m2m_cm", "m2m_cm", "m2m (cm)", False)])
    out += [
        "",
        f"Ours: {set_name}'s re-centred table; m2m = joint error against the nearest training pose of each noisy input (cm), as in the "
        "paper. The paper's Delta q + m2m column has no counterpart here; the error to the source pose is in the full table.",
    ]
    return "\n".join(out)


def paper_table2(results: Path, body: str = "body") -> str:
    """The paper's Table 2 next to ours (``generate.json``, ``body``)."""
    paper = json.loads(PAPER.read_text())["table2"]["rows"]
    summary = json.loads((results / "generate.json").read_text())["results"][body]["summary"]
    ours = {}
    for m, name in TABLE2_ROWS.items():
        if name and name in summary:
            s = summary[name]
            ours[m] = {"_row": name, "fid": s["fid"]["mean"] if s["fid"] else None, "apd_cm": s["apd"]["mean"], "dnn": s["dnn"]["mean"]}
    out = _side_by_side(
        paper, ours, [("fid", "fid", "FID", False), ("apd_cm", "apd_cm", "APD (cm)", True), ("dnn", "dnn", "dNN (rad)", False)]
    )
    out += [
        "",
        f"Ours: `generate.json`, {body}; FID in m^2 against the held-out set (the paper's against AMASS). Ranks: FID and dNN lower is better, "
        "APD higher is more diverse (the paper reads a very high APD with a high FID as unrealistic, not as better).",
    ]
    return "\n".join(out)


def paper_table4(results: Path, set_name: str = "body-test") -> str:
    """The paper's Table 4 next to ours (``fit.json``, ``set_name``'s keypoint table; PA-MPJPE in mm)."""
    paper = json.loads(PAPER.read_text())["table4"]["rows"]
    rows = {r["name"]: r["summary"] for r in json.loads((results / "fit.json").read_text())["results"]["keypoints"][set_name]}
    ours = {}
    for m, name in TABLE4_ROWS.items():
        if name in rows:
            ours[m] = {"_row": name, "pa_mpjpe_mm": 10 * rows[name]["pa_mpjpe_cm"]["mean"], "pck50": 100 * rows[name]["pck"]["mean"]}
    out = _side_by_side(paper, ours, [("pa_mpjpe_mm", "pa_mpjpe_mm", "PA-MPJPE (mm)", False), ("pck50", "pck50", "PCK@50 mm (%)", True)])
    out += [
        "",
        f"Ours: `fit.json`, {set_name}: held-out Bandai Namco motion through random cameras with synthetic detector noise and a "
        "corrupted prediction (benchmarks/fit.py); the paper's: 3DPW with SMPLer-X predictions and real detections. Only the ranks compare.",
    ]
    return "\n".join(out)


#: The generated sections of the docs pages this module owns: name -> table from the results folder.
SECTIONS: Dict[str, Callable[[Path], str]] = {"paper-table1": paper_table1, "paper-table2": paper_table2, "paper-table4": paper_table4}
