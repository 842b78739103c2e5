"""Structure heads read at different flow times: partner top-1 accuracy on ground-truth fracture
queries and fracture AUROC of "not none", on the first 16 held-out objects, 4 noise draws each.

    python benchmarks/heads_by_time.py CHECKPOINT [--root data/quickstart] [--objects 16]

At flow time t the heads see ``(1 - t) * q_in + t * noise`` (the fragments where they were
supplied, no assembly); t = 1 is what ``eval.structure_time: 1.0`` reads (shape only).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from omegaconf import DictConfig

from sare import stages
from sare.config import load_recipe
from sare.data.dataset import FragmentDataset
from sare.data.sample import Sample, collate
from sare.eval.metrics import auroc
from sare.model.checkpoint import load_checkpoint
from sare.model.sare_gen import SAReGen
from sare.plugins import load_plugins
from sare.registry import Registry


def held_out_parser(description: str, objects: int = 16) -> argparse.ArgumentParser:
    """``CHECKPOINT [--root] [--split] [--objects] [KEY=VALUE ...]``: the options of the held-out probes."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("checkpoint")
    ap.add_argument("--root", default="data/quickstart")
    ap.add_argument("--split", default="val")
    ap.add_argument("--objects", type=int, default=objects)
    ap.add_argument("overrides", nargs="*", help="recipe overrides the checkpoint was trained with, e.g. data.queries=256")
    return ap


def load_held_out(args: argparse.Namespace) -> tuple[SAReGen, Registry, DictConfig, FragmentDataset]:
    """The model (eval mode), the plugin registry, the quickstart recipe on ``--root`` and the
    ``--split`` of its data (every object)."""
    recipe = load_recipe(Path("recipes/quickstart.yaml"), [f"data.root={args.root}", "data.max_eval_objects=null", *args.overrides])
    registry = load_plugins().registry
    model, _ = load_checkpoint(Path(args.checkpoint), registry)
    return model.eval(), registry, recipe, stages.make_dataset(recipe, registry, args.split, train=False)


def held_out(description: str) -> tuple[SAReGen, Registry, FragmentDataset, list[Sample]]:
    """From ``CHECKPOINT [--root] [--split] [--objects]`` on the command line: the model, the
    plugin registry, the held-out split of the quickstart data and its first ``--objects`` samples."""
    args = held_out_parser(description).parse_intermixed_args()
    model, registry, _, dataset = load_held_out(args)
    return model, registry, dataset, [dataset.get(i) for i in range(min(args.objects, len(dataset)))]


def main() -> None:
    model, _, _, samples = held_out(__doc__.splitlines()[0])
    batch = collate(samples)
    touching = batch.partner >= 0
    head = model.heads["partner"]
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        cond = model.condition(batch)
        for t in (0.0, 0.3, 0.6, 0.9, 1.0):
            probs = 0.0
            for _ in range(4):
                x = (1 - t) * batch.coord_in + t * torch.randn(batch.num_queries, 3, generator=generator)
                out = model.backbone(x, torch.full((batch.num_objects,), t), cond, batch, (model.head_layer,))
                probs = probs + head.probabilities(head(out.hidden[model.head_layer], batch)) / 4
            top1 = (probs[touching, :-1].argmax(1) == batch.partner[touching]).float().mean()
            print(f"t = {t}: partner top-1 {top1:.3f}, fracture AUROC {auroc((1 - probs[:, -1]).numpy(), touching.numpy()):.3f}")


if __name__ == "__main__":
    main()
