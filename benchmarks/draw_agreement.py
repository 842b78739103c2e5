"""Does agreement between independent flow draws tell a right pose from a wrong one?

    python benchmarks/draw_agreement.py CHECKPOINT [--root data/quickstart] [--split val]
        [--objects 40] [--draws 8] [--workers 2] [--json OUT]

Runs the quickstart's inference (flow + ``fracture_match`` on the predicted heads, draw 0) on the
held-out objects, then D more flow draws (other noise, same model). For every free fragment:
correct or not (GARF PA against ground truth), placed by the registrar or not, the registrar's
confidence, and its *agreement*: the share of the D draws whose placement of the fragment passes
the PA test against the final placement (part Chamfer < 0.01, the prediction aligned through the
anchor, exactly as ground truth is scored). Symmetric pieces agree whichever way a draw turns
them, as PA counts them right. Prints AUROCs of these signals and their combinations.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

from sare.data.sample import collate, own_frame_poses
from sare.eval.evaluator import score_sample
from sare.eval.metrics import auroc, score_object
from sare.inference import Pipeline, _split, infer, object_noise
from sare.workers import process_pool

sys.path.insert(0, str(Path(__file__).resolve().parent))
from heads_by_time import held_out_parser, load_held_out  # noqa: E402


def agreement(sample, final_T: np.ndarray, draws: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """(K,) share of draws whose placement of each fragment passes PA against ``final_T``."""
    hits = np.zeros(len(sample.counts))
    for rot, trans in draws:
        hits += np.asarray(score_object(sample.eval_points, own_frame_poses(sample, rot, trans), final_T, anchor=sample.anchor)["part_correct"], float)
    return hits / max(len(draws), 1)


def main() -> None:
    ap = held_out_parser(__doc__.splitlines()[0], objects=40)
    ap.add_argument("--draws", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_intermixed_args()
    model, registry, recipe, dataset = load_held_out(args)
    e = recipe.eval
    sampler = registry.build("sampler", e.sampler, key="eval.sampler")
    registrar = registry.build("registrar", e.registrar, key="eval.registrar")
    n = min(args.objects, len(dataset))
    rows: dict[str, list] = {"correct": [], "placed": [], "conf": [], "agree": [], "flow_correct": [], "flow_agree": [], "K": []}
    with process_pool(args.workers) as pool, torch.no_grad():
        pipeline = Pipeline(sampler, registrar=registrar, structure_time=float(e.structure_time), executor=pool)
        for start in range(0, n, int(e.batch_size)):
            indices = list(range(start, min(n, start + int(e.batch_size))))
            samples = [dataset.get(i) for i in indices]
            batch = collate(samples)
            sets = [dataset.reader.read(dataset.items[i]) for i in indices]
            outcomes, first = infer(model, batch, samples, pipeline, seed=0, indices=indices, fragment_sets=sets)
            flow0 = [(o.rotations, o.translations) for o in _split(batch, first)]
            draws = [[] for _ in samples]
            for d in range(1, args.draws + 1):
                pred = model.predict(batch, sampler, object_noise(samples, indices, 0, d, batch.device), structure_time=float(e.structure_time))
                for b, o in enumerate(_split(batch, pred)):
                    draws[b].append((o.rotations, o.translations))
            for b, (s, o) in enumerate(zip(samples, outcomes)):
                metrics, final_T, _ = score_sample(s, o.rotations, o.translations, "garf")
                flow_metrics, flow_T, _ = score_sample(s, *flow0[b], "garf")
                agree, flow_agree = agreement(s, final_T, draws[b]), agreement(s, flow_T, draws[b])
                for i in range(len(s.counts)):
                    if i == s.anchor:
                        continue
                    rows["correct"].append(float(metrics["part_correct"][i]))
                    rows["flow_correct"].append(float(flow_metrics["part_correct"][i]))
                    rows["placed"].append(bool(o.registration.placed[i]))
                    rows["conf"].append(float(o.registration.confidence[i]) if o.registration.placed[i] else 0.0)
                    rows["agree"].append(float(agree[i]))
                    rows["flow_agree"].append(float(flow_agree[i]))
                    rows["K"].append(len(s.counts))
            print(f"{indices[-1] + 1}/{n} objects", flush=True)
    x = {k: np.array(v) for k, v in rows.items()}
    y, pl = x["correct"], x["placed"]
    print(f"\nfree fragments {len(y)}, correct {y.mean():.3f}, placed {pl.mean():.3f}; draws {args.draws}")
    print(f"- AUROC registrar confidence (unplaced 0): {auroc(x['conf'], y):.3f}")
    print(f"- AUROC agreement of the final pose with the draws: {auroc(x['agree'], y):.3f}; "
          f"among placed {auroc(x['agree'][pl], y[pl]):.3f}, among unplaced {auroc(x['agree'][~pl], y[~pl]):.3f}")
    print(f"- flow alone: AUROC of its own agreement {auroc(x['flow_agree'], x['flow_correct']):.3f} (correct {x['flow_correct'].mean():.3f})")
    for w in (0.25, 0.5, 0.75):
        mix = np.where(pl, w * x["conf"] + (1 - w) * x["agree"], x["agree"])
        print(f"- AUROC placed ? {w} conf + {1 - w} agreement : agreement — {auroc(mix, y):.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps({k: v.tolist() for k, v in x.items()}))


if __name__ == "__main__":
    main()
