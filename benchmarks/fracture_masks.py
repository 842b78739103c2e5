"""How well the predicted fracture masks the registrar works with match the true fracture surfaces.

    python benchmarks/fracture_masks.py CHECKPOINT [--root data/quickstart] [--split val] [--objects 12]

For the first held-out objects: the registrar's dense samples of every fragment (input frame, as
the quickstart's inference draws them), the ground-truth fracture samples (within the oracle band
of another fragment), and two predicted masks: the fracture head's probability (nearest query, at
the quickstart's ``eval.structure_time``) ≥ 0.5, and ``fracture_match``'s crisp mask (the smooth
crease patches lying mostly inside that band); with a surface head (``model.surface_head``) also
its probability ≥ 0.5 and the crisp mask made from it. Prints pooled precision and recall per family and
the predicted area as a multiple of the true one.
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from sare_registrars.pairwise import PreparedFragment

from sare.data.dataset import object_rng
from sare.data.sample import collate
from sare.inference import ORACLE_BAND, Pipeline, infer, nearest_query
from sare.registrar_inputs import REGISTRATION_STREAM, fracture_of, input_frame_surfaces, oracle_probability

sys.path.insert(0, str(Path(__file__).resolve().parent))
from heads_by_time import held_out_parser, load_held_out  # noqa: E402


def main() -> None:
    args = held_out_parser(__doc__.splitlines()[0], objects=12).parse_intermixed_args()
    model, registry, recipe, dataset = load_held_out(args)
    registrar = registry.build("registrar", recipe.eval.registrar, key="eval.registrar")
    pipeline = Pipeline(registry.build("sampler", recipe.eval.sampler, key="eval.sampler"), structure_time=float(recipe.eval.structure_time))
    counts: dict[str, dict[str, np.ndarray]] = defaultdict(lambda: defaultdict(lambda: np.zeros(3)))  # family -> mask -> (tp, predicted, true)
    with torch.no_grad():
        for index in range(min(args.objects, len(dataset))):
            sample, fs = dataset.get(index), dataset.reader.read(dataset.items[index])
            outcome = infer(model, collate([sample]), [sample], pipeline, seed=0, indices=[index])[0][0]
            surfaces = input_frame_surfaces(fs, sample, pipeline.points, object_rng(0, REGISTRATION_STREAM, index))
            predicted = (fracture_of(nearest_query(sample, outcome.partner_prob)) if outcome.partner_prob is not None
                         else nearest_query(sample, outcome.frac_prob))
            truth = oracle_probability(sample, surfaces, ORACLE_BAND)
            family = sample.name.split("/")[1] if "/" in sample.name else "all"
            for f, surf in enumerate(surfaces):
                prob, true = predicted(f, surf.points), truth(f, surf.points) > 0.5
                crisp = PreparedFragment.build(surf.points, surf.normals, prob, registrar.fracture_threshold, registrar.crease_angle,
                                               registrar.min_patch_share, band_fallback=registrar.band_fallback).fracture
                masks = [("head >= 0.5", prob >= 0.5), ("crisp (fracture_match)", crisp)]
                if model.surface_head is not None:
                    dense = model.surface_head.probability(surf)
                    masks += [("surface head >= 0.5", dense >= 0.5),
                              ("crisp on the surface head", PreparedFragment.build(surf.points, surf.normals, dense, registrar.fracture_threshold,
                                                                                    registrar.crease_angle, registrar.min_patch_share,
                                                                                    band_fallback=registrar.band_fallback).fracture)]
                for name, mask in masks:
                    for key in (family, "all"):
                        counts[key][name] += ((mask & true).sum(), mask.sum(), true.sum())
    print("| family | mask | precision | recall | predicted / true area |\n|---|---|---:|---:|---:|")
    for family in sorted(counts, key=lambda k: (k == "all", k)):
        for name, (tp, pred, true) in counts[family].items():
            print(f"| {family} | {name} | {tp / max(pred, 1):.3f} | {tp / max(true, 1):.3f} | {pred / max(true, 1):.2f} |")


if __name__ == "__main__":
    main()
