"""Which fracture opinion should the registrar read? The surface head (``descriptor_mlp``), the
transformer's query fracture head, or their blend (``eval.fracture_fusion``), scored by fracture
AUROC on the registrar's own dense samples (issue 34).

    python benchmarks/head_fusion.py --run runs/quickstart/default [--heldout data/quickstart] \\
        [--real ../shared/data/real/rpf_demo] [--scrambles 2] [--fusion 0.1 0.25 0.5] [--json FILE]

Per family of the ``--heldout`` dataset's validation split (the eval stage's inputs: every free
fragment turned) and per real case (``real_table.py``'s scrambled instances, as ``sare assemble``
builds them), the samples of all objects pooled. Ground truth: a sample within ``ORACLE_BAND``
(normalised units) of another piece in the assembled frame. The query head's value at a sample is
that of its nearest query (partner rows summed to "touches some neighbour"), as the registrar
reads it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from real_table import DEFAULT_DATA, case_name, checkpoint_pipeline, find_cases, instance_sample, scrambled

from sare.atomic import atomic_write_text
from sare.config import load_recipe
from sare.data.dataset import object_rng
from sare.data.sample import Sample, collate
from sare.eval.metrics import auroc
from sare.fragments import FragmentSet
from sare.inference import Pipeline, infer
from sare.model.checkpoint import load_checkpoint
from sare.plugins import load_plugins
from sare.registrar_inputs import (
    ORACLE_BAND,
    REGISTRATION_STREAM,
    blend,
    fracture_of,
    input_frame_surfaces,
    nearest_query,
    oracle_probability,
)
from sare.stages import make_dataset


def opinions(model: Any, pipeline: Pipeline, sample: Sample, fs: FragmentSet, fusion: list[float], seed: int = 0) -> dict[str, np.ndarray]:
    """Labels and each opinion's fracture probability on one object's registration samples."""
    outcome = infer(model, collate([sample]), [sample], pipeline, seed=seed, indices=[0], fragment_sets=[fs])[0][0]
    surfaces = input_frame_surfaces(fs, sample, pipeline.points, object_rng(seed, REGISTRATION_STREAM, 0))
    truth = oracle_probability(sample, surfaces, ORACLE_BAND)
    query = fracture_of(nearest_query(sample, outcome.partner_prob)) if outcome.partner_prob is not None else nearest_query(sample, outcome.frac_prob)
    assert pipeline.surface_head is not None
    heads = {i: pipeline.surface_head.probability(s) for i, s in enumerate(surfaces)}

    def surface(i: int, points: np.ndarray) -> np.ndarray:
        return heads[i]

    fields = {"surface head": surface, "query head": query} | {f"blend {w:g}": blend(surface, query, w) for w in fusion}
    out = {"label": np.concatenate([truth(i, s.points) > 0.5 for i, s in enumerate(surfaces)])}
    out |= {name: np.concatenate([f(i, s.points) for i, s in enumerate(surfaces)]) for name, f in fields.items()}
    return out


def pooled_auroc(parts: list[dict[str, np.ndarray]]) -> dict[str, float]:
    label = np.concatenate([p["label"] for p in parts]).astype(float)
    return {name: auroc(np.concatenate([p[name] for p in parts]), label) for name in parts[0] if name != "label"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="a point folder (its model.safetensors and resolved.yaml)")
    parser.add_argument("--recipe", type=Path, default=Path(__file__).resolve().parents[1] / "recipes" / "quickstart.yaml",
                        help="the recipe whose data settings build the --heldout inputs")
    parser.add_argument("--heldout", type=Path, default=None)
    parser.add_argument("--real", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--scrambles", type=int, default=2)
    parser.add_argument("--fusion", type=float, nargs="+", default=[0.1, 0.25, 0.5], help="the blends' weights of the query head")
    parser.add_argument("--work", type=Path, default=Path("runs/real_table"))
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    registry = load_plugins().registry
    model, meta = load_checkpoint(args.run / "model.safetensors", registry)
    if model.surface_head is None:
        raise SystemExit(f"{args.run}: its model has no surface head (model.surface_head)")
    pipeline = checkpoint_pipeline(model, args.run, registry, registrar=False)
    rows: dict[str, dict[str, float]] = {}
    if args.heldout is not None:
        recipe = load_recipe(args.recipe)
        dataset = make_dataset(recipe, registry, "val", False, root=str(args.heldout))
        families: dict[str, list[dict[str, np.ndarray]]] = {}
        for index in range(len(dataset)):
            family = Path(str(dataset.items[index])).parts[-3]
            families.setdefault(family, []).append(opinions(model, pipeline, dataset.get(index), dataset.reader.read(dataset.items[index]), args.fusion))
        for family, parts in sorted(families.items()):
            rows[f"generated {family}"] = pooled_auroc(parts)
            print(f"generated {family}", json.dumps({k: round(v, 3) for k, v in rows[f'generated {family}'].items()}), flush=True)
    root = args.real.resolve()
    for case in find_cases(root):
        name = case_name(root, case)
        parts = []
        for s in range(args.scrambles):
            sample, fs = instance_sample(scrambled(case, args.work / name.replace("/", "__"), s), meta, registry, s)
            parts.append(opinions(model, pipeline, sample, fs, args.fusion, seed=s))
        if np.concatenate([p["label"] for p in parts]).all() or not np.concatenate([p["label"] for p in parts]).any():
            continue
        rows[f"real {name}"] = pooled_auroc(parts)
        print(f"real {name}", json.dumps({k: round(v, 3) for k, v in rows[f'real {name}'].items()}), flush=True)
    if args.json:
        atomic_write_text(args.json, json.dumps({"run": str(args.run), "fusion": args.fusion, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
