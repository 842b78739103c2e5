"""Do a checkpoint's structure heads transfer to real fractures? (issue 33: why real cases fail)

    python benchmarks/real_diagnosis.py --checkpoint runs/quickstart/default/model.safetensors \\
        [--data ../shared/data/real/rpf_demo] [--split FILE] [--only NAME] [--scrambles 5] [--work runs/real_table] [--json FILE]

On the scrambled instances of ``benchmarks/real_table.py`` (the same folders, the same model
inputs as ``sare assemble``), per case, averaged over scrambles:

- the surface head's fracture AUROC and F1 at the registrar's threshold (0.5) on the registrar's
  dense samples, against ground truth: a sample within ``ORACLE_BAND`` (normalised units) of
  another piece in the assembled frame; and the share of samples that are fracture;
- the per-query fracture head's AUROC against its training label (RPF's tau band);
- the contact head: mean predicted probability on the truly touching pairs and on the others,
  and the share of pairs on the right side of the registrar's contact threshold (0.3);
- the partner head: the share of fracture queries whose likeliest partner is the true one.

Beside ``real_table.py --labels oracle_fracture,oracle`` (the registrar told the truth) this
separates heads that do not transfer from a registrar whose search or acceptance fails.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from real_table import DEFAULT_DATA, case_name, checkpoint_pipeline, find_cases, instance_sample, scrambled

from sare.atomic import atomic_write_text
from sare.data.dataset import object_rng
from sare.data.sample import collate
from sare.eval.metrics import auroc, f1_score
from sare.inference import infer
from sare.model.checkpoint import load_checkpoint
from sare.plugins import load_plugins
from sare.registrar_inputs import ORACLE_BAND, REGISTRATION_STREAM, input_frame_surfaces, oracle_probability

#: the registrar's defaults the heads' outputs are thresholded at (fracture_match)
FRACTURE_THRESHOLD, CONTACT_THRESHOLD = 0.5, 0.3


def diagnose(instance: Path, model: Any, meta: dict[str, Any], registry: Any, seed: int = 0) -> dict[str, float]:
    sample, fs = instance_sample(instance, meta, registry, seed)
    pipeline = checkpoint_pipeline(model, None, registry, registrar=False)
    outcome = infer(model, collate([sample]), [sample], pipeline, seed=seed, indices=[0], fragment_sets=[fs])[0][0]
    out: dict[str, float] = {}
    if pipeline.surface_head is not None:
        surfaces = input_frame_surfaces(fs, sample, pipeline.points, object_rng(seed, REGISTRATION_STREAM, 0))
        truth = oracle_probability(sample, surfaces, ORACLE_BAND)
        labels = np.concatenate([truth(i, s.points) for i, s in enumerate(surfaces)])
        probs = np.concatenate([pipeline.surface_head.probability(s) for s in surfaces])
        out |= {"surface_auroc": auroc(probs, labels), "surface_f1": f1_score(probs, labels, FRACTURE_THRESHOLD),
                "fracture_share": float(labels.mean()), "predicted_share": float((probs >= FRACTURE_THRESHOLD).mean())}
    if outcome.frac_prob is not None:
        out["query_auroc"] = auroc(outcome.frac_prob, sample.frac_label)
    if outcome.contact_prob is not None:
        k = len(sample.counts)
        upper = np.triu_indices(k, 1)
        pred = 0.5 * (outcome.contact_prob + outcome.contact_prob.T)[upper]
        true = sample.contact[upper] > 0.5
        out |= {"contact_true": float(pred[true].mean()) if true.any() else float("nan"),
                "contact_false": float(pred[~true].mean()) if (~true).any() else float("nan"),
                "contact_right": float(np.mean((pred >= CONTACT_THRESHOLD) == true))}
    if outcome.partner_prob is not None:
        touching = sample.partner >= 0
        guess = outcome.partner_prob[:, : len(sample.counts)].argmax(1)
        out["partner_right"] = float(np.mean(guess[touching] == sample.partner[touching])) if touching.any() else float("nan")
    return out


COLUMNS = (("surface_auroc", "surface AUROC", 3), ("surface_f1", "surface F1@0.5", 3), ("fracture_share", "fracture share", 3),
           ("predicted_share", "predicted ≥ 0.5", 3), ("query_auroc", "query-head AUROC", 3), ("contact_true", "contact p (touching)", 2),
           ("contact_false", "contact p (not)", 2), ("contact_right", "pairs right @0.3", 2), ("partner_right", "partner right", 2))


def markdown(table: dict[str, dict[str, float]]) -> str:
    keys = [c for c in COLUMNS if any(c[0] in row for row in table.values())]
    lines = ["| case | " + " | ".join(label for _, label, _ in keys) + " |", "|---|" + "---:|" * len(keys)]
    for case, row in table.items():
        lines.append(f"| {case} | " + " | ".join(f"{row[key]:.{digits}f}" if key in row else "–" for key, _, digits in keys) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--split", type=Path, default=None, help="only the objects a data_split file lists")
    parser.add_argument("--only", default="", help="only the cases whose name contains this")
    parser.add_argument("--scrambles", type=int, default=5)
    parser.add_argument("--work", type=Path, default=Path("runs/real_table"))
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    registry = load_plugins().registry
    model, meta = load_checkpoint(args.checkpoint, registry)
    root = args.data.resolve()
    cases = [c for c in find_cases(root, args.split) if args.only in case_name(root, c)]
    if not cases:
        sys.exit(f"real_diagnosis.py: no piece files under --data {root}")
    table: dict[str, dict[str, float]] = {}
    pooled: list[dict[str, float]] = []
    for case in cases:
        name = case_name(root, case)
        rows = [diagnose(scrambled(case, args.work / name.replace("/", "__"), s), model, meta, registry) for s in range(args.scrambles)]
        table[name] = {key: float(np.nanmean([r[key] for r in rows])) for key in rows[0]}
        pooled += rows
        print(name, json.dumps({k: round(v, 3) for k, v in table[name].items()}), flush=True)
    table["**all cases**"] = {key: float(np.nanmean([r[key] for r in pooled])) for key in pooled[0]}
    if args.json:
        atomic_write_text(args.json, json.dumps(table, indent=1) + "\n")
    print(markdown(table), end="")


if __name__ == "__main__":
    main()
