"""Does a surface head fitted on generated fractures find real fracture surfaces? (issues 33, 34)

    python benchmarks/surface_transfer.py --train data/quickstart [--train DIR ...] \\
        [--heldout data/quickstart] [--real ../shared/data/real/rpf_demo] [--checkpoint MODEL] \\
        [--head '{name: descriptor_mlp}'] [--json FILE]

Fits the surface head (a registry node, ``--head``) on the training split of each ``--train``
dataset together (the quickstart's path: ``sare.train.surface.fit_surface_head``), then reports its
fracture AUROC and F1 at 0.5 per real case (the pieces as given, ground truth: a sample within
``ORACLE_BAND`` of another piece in the files' assembled frame) and per family of the ``--heldout``
dataset's validation split; with ``--checkpoint``, the checkpoint's own surface head beside it.
Choosing the training data and descriptors here is development on the real dev set, not a test.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from real_table import DEFAULT_DATA, case_name, find_cases

from sare.assemble import piece_paths
from sare.atomic import atomic_write_text
from sare.config import load_recipe, parse_value
from sare.data.dataset import object_rng
from sare.data.mesh_io import load_fragment
from sare.data.preprocess import fragment_area
from sare.eval.metrics import auroc, f1_score
from sare.fragments import FragmentSet
from sare.interfaces import SurfaceHead, SurfacePoints
from sare.model.checkpoint import load_checkpoint
from sare.plugins import load_plugins
from sare.registrar_inputs import ORACLE_BAND, own_frame_samples
from sare.stages import make_dataset
from sare.train.surface import SURFACE_STREAM, fit_surface_head

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "quickstart.yaml"


def real_surfaces(case: Path, points: int, seed: int = 0) -> tuple[list[SurfacePoints], list[np.ndarray]]:
    """Dense samples of each piece in the files' (assembled) frame, normalised as the model's
    inputs are (:func:`sare.data.preprocess.object_scale`: the radius of the sphere of the pieces'
    total area), with ground-truth labels."""
    paths = piece_paths([str(case)])
    fs = FragmentSet(case.name, [load_fragment(p, name=p.name) for p in paths], poses=None)
    rng = np.random.default_rng(seed)
    drawn = [own_frame_samples(f, points, rng) for f in fs.fragments]
    scale = float(np.sqrt(sum(fragment_area(f) for f in fs.fragments) / (4 * np.pi)))
    surfaces = [SurfacePoints(p / scale, n) for p, n in drawn]
    from scipy.spatial import cKDTree

    trees = [cKDTree(s.points) for s in surfaces]
    labels = []
    for i, s in enumerate(surfaces):
        near = np.full(len(s.points), np.inf)
        for j, tree in enumerate(trees):
            if j != i:
                near = np.minimum(near, tree.query(s.points)[0])
        labels.append(near <= ORACLE_BAND)
    return surfaces, labels


def heldout_surfaces(recipe: Any, registry: Any, root: Path, points: int, seed: int) -> dict[str, tuple[list[SurfacePoints], list[np.ndarray]]]:
    """Per family, the validation split's dense samples and labels (the surface head's fit rule)."""
    from sare.registrar_inputs import input_frame_surfaces, oracle_probability

    dataset = make_dataset(recipe, registry, "val", False, root=str(root))
    out: dict[str, tuple[list[SurfacePoints], list[np.ndarray]]] = {}
    for index in range(len(dataset)):
        sample = dataset.get(index)
        fs = dataset.reader.read(dataset.items[index])
        drawn = input_frame_surfaces(fs, sample, points, object_rng(seed, SURFACE_STREAM + 100, index))
        truth = oracle_probability(sample, drawn, ORACLE_BAND)
        family = Path(str(dataset.items[index])).parts[-3] if len(Path(str(dataset.items[index])).parts) >= 3 else "all"
        surf, lab = out.setdefault(family, ([], []))
        surf += drawn
        lab += [truth(i, s.points) > 0.5 for i, s in enumerate(drawn)]
    return out


def score(head: SurfaceHead, surfaces: list[SurfacePoints], labels: list[np.ndarray]) -> dict[str, float]:
    probs = np.concatenate([head.probability(s) for s in surfaces])
    truth = np.concatenate(labels).astype(float)
    return {"auroc": auroc(probs, truth), "f1": f1_score(probs, truth, 0.5), "share": float(truth.mean()),
            "predicted": float((probs >= 0.5).mean())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--train", type=Path, action="append", required=True)
    parser.add_argument("--heldout", type=Path, default=None)
    parser.add_argument("--real", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--head", default="{name: descriptor_mlp}")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    registry = load_plugins().registry
    recipe = load_recipe(RECIPE)
    head = registry.build("surface_head", parse_value(args.head), key="--head")
    start = time.time()
    from sare.data.dataset import FragmentDataset

    datasets = [make_dataset(recipe, registry, "train", True, root=str(root)) for root in args.train]
    merged = datasets[0]
    if len(datasets) > 1:
        merged = FragmentDataset.__new__(FragmentDataset)
        merged.__dict__.update(datasets[0].__dict__)
        merged._cache = {}
        merged.items = [it for d in datasets for it in d.items]
        readers = [d.reader for d in datasets for _ in d.items]

        class _Mixed:  # each item read by its own dataset's reader
            def read(self, item: Any) -> Any:
                return readers[merged.items.index(item)].read(item)

        merged.reader = _Mixed()
    fit = fit_surface_head(head, merged, args.seed)
    print(f"fitted on {len(merged.items)} fractures in {time.time() - start:.0f} s: {fit}", flush=True)
    heads = {"fitted": head}
    if args.checkpoint is not None:
        model, _ = load_checkpoint(args.checkpoint, registry)
        heads["checkpoint"] = model.surface_head
    rows: dict[str, dict[str, Any]] = {}
    root = args.real.resolve()
    for case in find_cases(root):
        surfaces, labels = real_surfaces(case, head.points, args.seed)
        if np.concatenate(labels).all() or not np.concatenate(labels).any():
            continue
        rows[f"real {case_name(root, case)}"] = {name: score(h, surfaces, labels) for name, h in heads.items()}
    if args.heldout is not None:
        for family, (surfaces, labels) in sorted(heldout_surfaces(recipe, registry, args.heldout, head.points, args.seed).items()):
            rows[f"generated {family}"] = {name: score(h, surfaces, labels) for name, h in heads.items()}
    for name, row in rows.items():
        cells = "  ".join(f"{h}: AUROC {r['auroc']:.3f} F1 {r['f1']:.3f} ({r['predicted']:.2f}/{r['share']:.2f})" for h, r in row.items())
        print(f"{name:40s} {cells}", flush=True)
    if args.json:
        atomic_write_text(args.json, json.dumps({"train": [str(t) for t in args.train], "head": args.head, "fit": fit, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
