"""Where "which neighbour does this point touch" can come from: top-1 accuracy of every source on
the ground-truth fracture points of the first held-out objects.

    python benchmarks/partner_sources.py CHECKPOINT [--root data/quickstart] [--objects 16]

Sources: the partner head read at t = 1 (queries); the sampled assembly (nearest other fragment's
query, with and without rigid projection); the network's one-step clean estimate from noise;
ground-truth assembled coordinates (a check of the rule); the head on dense samples (nearest
query); the head's majority vote per smooth crease patch of the predicted and of the
ground-truth fracture region.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch
from sare_registrars.pairwise import PreparedFragment

from sare.batch import QueryBatch
from sare.data.dataset import object_rng
from sare.data.sample import collate
from sare.inference import ORACLE_BAND, model_surfaces
from sare.registrar_inputs import (
    REGISTRATION_STREAM,
    densify,
    fracture_of,
    input_frame_surfaces,
    nearest_query,
    oracle_partner,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from heads_by_time import held_out  # noqa: E402


def nearest_fragment(batch: QueryBatch, coords: torch.Tensor) -> float:
    """Top-1 of "the partner is the fragment with the nearest query" on touching queries."""
    qobj, local = batch.query_obj(), batch.part_local[batch.part]
    hits = total = 0
    for b in range(batch.num_objects):
        m = qobj == b
        c, own, truth = coords[m], local[m], batch.partner[m]
        d = torch.cdist(c, c)
        per = torch.stack([torch.where(own[None] == j, d, torch.full_like(d, torch.inf)).min(1).values for j in range(int(own.max()) + 1)], 1)
        per[torch.arange(len(own)), own] = torch.inf
        touching = truth >= 0
        hits += int((per.argmin(1)[touching] == truth[touching]).sum())
        total += int(touching.sum())
    return hits / max(total, 1)


def main() -> None:
    model, registry, dataset, samples = held_out(__doc__.splitlines()[0])
    batch = collate(samples)
    touching = batch.partner >= 0
    gen = torch.Generator().manual_seed(0)
    rows: dict[str, float] = {}
    with torch.no_grad():
        euler = registry.build("sampler", {"name": "euler", "steps": 20, "rigid_projection": True}, key="s")
        pred = model.predict(batch, euler, torch.randn(batch.num_queries, 3, generator=gen), structure_time=1.0)
        partner = pred.structure["partner"]
        rows["partner head, t = 1 (queries)"] = float((partner[touching, :-1].argmax(1) == batch.partner[touching]).float().mean())
        rows["sampled assembly, rigid projection"] = nearest_fragment(batch, pred.coords)
        loose = registry.build("sampler", {"name": "euler", "steps": 20, "rigid_projection": False}, key="s")
        rows["sampled assembly, no projection"] = nearest_fragment(batch, model.predict(batch, loose, torch.randn(batch.num_queries, 3, generator=gen)).coords)
        noise = torch.randn(batch.num_queries, 3, generator=gen)
        rows["one-step clean estimate from noise"] = nearest_fragment(batch, model.backbone(noise, torch.ones(batch.num_objects), model.condition(batch), batch).velocity)
    rows["ground-truth coordinates (rule check)"] = nearest_fragment(batch, batch.coord_gt)
    counts = {"dense samples": [0, 0], "vote per predicted fracture patch": [0, 0], "vote per ground-truth fracture patch": [0, 0]}
    ends = batch.offset_obj.tolist()
    for index, sample in enumerate(samples):
        start = 0 if index == 0 else ends[index - 1]
        field = nearest_query(sample, partner[start : ends[index], : len(sample.names)].numpy())
        rng = object_rng(0, REGISTRATION_STREAM, index)
        fs = dataset.reader.read(dataset.items[index])
        surfaces = input_frame_surfaces(fs, sample, 2000, rng) if fs is not None else model_surfaces(sample)
        truth_field = oracle_partner(sample, surfaces, ORACLE_BAND)
        surfaces, probs = densify(fs, sample, surfaces, fracture_of(field), 1500, rng)
        for i, surf in enumerate(surfaces):
            truth = truth_field(i, surf.points)
            label = np.where(truth.sum(1) > 0, truth.argmax(1), -1)
            guess = field(i, surf.points)
            on = label >= 0
            counts["dense samples"][0] += int((guess[on].argmax(1) == label[on]).sum())
            counts["dense samples"][1] += int(on.sum())
            for key, prob in (("vote per predicted fracture patch", probs[i]), ("vote per ground-truth fracture patch", truth.sum(1))):
                for patch in PreparedFragment.build(surf.points, surf.normals, prob, 0.5, 35.0, 0.03).patches:
                    vote, on_patch = guess[patch].mean(0).argmax(), label[patch] >= 0
                    counts[key][0] += int((label[patch][on_patch] == vote).sum())
                    counts[key][1] += int(on_patch.sum())
    rows.update({f"partner head, {k}": hit / max(n, 1) for k, (hit, n) in counts.items()})
    print(f"| source ({len(samples)} held-out objects) | top-1 |\n|---|---:|")
    for name, value in rows.items():
        print(f"| {name} | {value:.3f} |")


if __name__ == "__main__":
    main()
