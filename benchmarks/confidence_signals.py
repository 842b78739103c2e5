"""Which per-fragment signal tells a right registrar pose from a wrong one: the registrar's own
confidence, or where the flow alone put the fragment (same seed, so the same flow sample).

    python benchmarks/confidence_signals.py REG_DIR FLOW_DIR DATA_ROOT [REG_DIR FLOW_DIR DATA_ROOT ...]

REG_DIR / FLOW_DIR: evaluator folders (``results.jsonl``) of one checkpoint on the same held-out
fractures with the registrar and with ``eval.registrar=null``. For every free fragment: correct
or not (GARF PA), placed by the registrar or not, its registrar confidence, and ``d``, the
distance between the fragment's centroid under the registrar's pose and under the flow's.
Prints AUROCs over all free fragments (unplaced ones scored 0, as ``registration_summary``
does), among placed fragments, and of ``placed ? exp(-d / sigma) : c`` for a small grid.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import trimesh

from sare.eval.metrics import auroc


def fragments(reg_dir: Path, flow_dir: Path, root: Path) -> dict[str, np.ndarray]:
    rows = {"correct": [], "placed": [], "conf": [], "d": []}
    reg_rows = [json.loads(line) for line in (reg_dir / "results.jsonl").read_text().splitlines()]
    flow_rows = [json.loads(line) for line in (flow_dir / "results.jsonl").read_text().splitlines()]
    for r, f in zip(reg_rows, flow_rows, strict=True):
        assert r["name"] == f["name"], f"{reg_dir} and {flow_dir} hold other objects"
        placed = set(r["registration"]["placed"])
        reg_pose, flow_pose = np.array(r["pred_poses"]), np.array(f["pred_poses"])
        for i, piece in enumerate(r["names"]):
            if i == r["anchor"]:
                continue
            c = trimesh.load(root / r["name"] / f"{piece}.obj", force="mesh", process=False).centroid
            d = np.linalg.norm(reg_pose[i, :3, :3] @ c + reg_pose[i, :3, 3] - flow_pose[i, :3, :3] @ c - flow_pose[i, :3, 3])
            rows["correct"].append(float(r["part_correct"][i]))
            rows["placed"].append(i in placed)
            rows["conf"].append(r["registration"]["confidence"][i] if i in placed else 0.0)
            rows["d"].append(d)
    return {k: np.array(v) for k, v in rows.items()}


def report(label: str, x: dict[str, np.ndarray]) -> None:
    y, pl, d = x["correct"], x["placed"], x["d"]
    print(f"## {label}\n\nfree fragments {len(y)}, correct {y.mean():.3f}, placed {pl.mean():.3f}, "
          f"correct among placed {y[pl].mean():.3f}, among unplaced {y[~pl].mean():.3f}\n")
    print(f"- AUROC, registrar confidence (unplaced 0): {auroc(x['conf'], y):.3f}")
    print(f"- AUROC among placed: confidence {auroc(x['conf'][pl], y[pl]):.3f}, -d {auroc(-d[pl], y[pl]):.3f}")
    for sigma in (0.05, 0.1, 0.2):
        cells = ", ".join(f"c = {c}: {auroc(np.where(pl, np.exp(-d / sigma), c), y):.3f}" for c in (0.0, 0.05, 0.1, 0.2, 0.3))
        print(f"- AUROC, placed ? exp(-d / {sigma}) : c — {cells}")
    print()


def main(args: list[str]) -> None:
    if not args or len(args) % 3:
        sys.exit("confidence_signals.py: give REG_DIR FLOW_DIR DATA_ROOT triples")
    for reg, flow, root in zip(args[::3], args[1::3], args[2::3]):
        report(reg, fragments(Path(reg), Path(flow), Path(root)))


if __name__ == "__main__":
    main(sys.argv[1:])
