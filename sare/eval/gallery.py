"""The evaluator's gallery: the views of the N worst objects of a split and a ``gallery.md`` linking them."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sare.atomic import atomic_write_text
from sare.data.sample import own_frame_poses
from sare.eval.tables import DISPLAY
from sare.viz.views import write_views


def worst(rows: Sequence[dict[str, Any]], n: int) -> list[int]:
    """Indices of the ``n`` rows of lowest PA (ties: larger CD first), worst first."""
    return sorted(range(len(rows)), key=lambda i: (float(rows[i]["PA"]), -float(rows[i]["CD"])))[:n]


def _folder(rank: int, name: str) -> str:
    return f"{rank:02d}_" + re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_")


def write_gallery(out_dir: Path, rows: Sequence[dict[str, Any]], dataset: Any, n: int) -> Path | None:
    """Write ``out_dir/gallery/<rank>_<object>/`` views (:func:`~sare.viz.write_views`: prediction
    and ground truth GLBs, preview, contact graph when the row has decisions) for the ``n`` worst
    objects, and ``out_dir/gallery.md``. ``rows[i]`` is the evaluator's row of ``dataset`` item i
    (``names``, ``pred_poses``, ``gt_poses``, ``anchor``, metrics, optional ``verification`` /
    ``registration`` / ``contact_probability``). Returns the page, or None for ``n <= 0``."""
    if n <= 0 or not rows:
        return None
    lines = ["# Gallery: the worst objects", "",
             "Sorted by PA (then CD). Open the `.glb` files in any glTF viewer (e.g. https://gltf-viewer.donmccurdy.com):"
             " one node per fragment.", "",
             "| rank | object | K | PA (%) | CD (×10⁻³) | preview | files |", "|---:|---|---:|---:|---:|---|---|"]
    for rank, i in enumerate(worst(rows, n), start=1):
        row = rows[i]
        sample = dataset.get(i)
        by_name = {f.name: f for f in dataset.reader.read(dataset.items[i]).fragments}
        names = list(row["names"])
        fragments = [by_name[name] for name in names]
        k = len(names)
        stay = own_frame_poses(sample, np.tile(np.eye(3), (k, 1, 1)), np.zeros((k, 3)))  # the pieces as the model saw them
        pred = dict(zip(names, np.asarray(row["pred_poses"]), strict=True))
        gt = dict(zip(names, np.asarray(row["gt_poses"]), strict=True))
        report = {"anchor": names[int(row.get("anchor", sample.anchor))], "fragment_order": names,
                  **{key: row.get(key) for key in ("verification", "registration", "contact_probability")}}
        folder = _folder(rank, str(row["name"]))
        title = f"{row['name']}: PA {100 * float(row['PA']):.1f} %, CD {float(row['CD']) * DISPLAY['CD'][1]:.2f}×10⁻³"
        written = write_views(out_dir / "gallery" / folder, fragments, pred, report, gt=gt, inputs=dict(zip(names, stay, strict=True)),
                              title=title)
        files = ", ".join(f"[{p.name}](gallery/{folder}/{p.name})" for p in written if p.name != "preview.png")
        lines.append(f"| {rank} | {row['name']} | {k} | {100 * float(row['PA']):.1f} | {float(row['CD']) * DISPLAY['CD'][1]:.2f} "
                     f"| ![preview](gallery/{folder}/preview.png) | {files} |")
    page = out_dir / "gallery.md"
    atomic_write_text(page, "\n".join(lines) + "\n")
    return page
