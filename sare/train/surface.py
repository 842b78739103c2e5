"""Fitting a model's surface head on the training split, once, before the flow trains.

Each training fracture's fragments are sampled as the registrar samples them (``head.points``
area-uniform samples per fragment, in the input frame) and labelled with the ground-truth rule the
registrar's oracle uses (a sample within :data:`sare.registrar_inputs.ORACLE_BAND` of another
fragment in the assembled frame is fracture surface). Seeded per object, so the fit does not depend on how
the run is split across processes or resumed.

Trainings that differ only in what the flow model learns (its layers, heads, steps) fit the same
head on the same samples: a sweep stores each fit by its inputs (:func:`sare.stages.surface_cache`)
and the next training with those inputs loads it (:func:`load_fit`, :func:`store_fit`).
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path

from safetensors import safe_open
from safetensors.torch import load_file, save_file

from sare.atomic import TMP_SUFFIX
from sare.data.dataset import FragmentDataset, object_rng
from sare.interfaces import SurfaceHead, SurfacePoints
from sare.registrar_inputs import ORACLE_BAND, input_frame_surfaces, oracle_probability

#: ``object_rng`` stream of the surface head's training samples
SURFACE_STREAM = 8


def fit_surface_head(head: SurfaceHead, dataset: FragmentDataset, seed: int) -> dict[str, float]:
    """Fit ``head`` on every object of ``dataset`` (its first pose); returns the fit's summary."""
    surfaces: list[SurfacePoints] = []
    labels = []
    for index in range(len(dataset)):
        sample = dataset.get(index)
        fs = dataset.reader.read(dataset.items[index])
        drawn = input_frame_surfaces(fs, sample, head.points, object_rng(seed, SURFACE_STREAM, index))
        truth = oracle_probability(sample, drawn, ORACLE_BAND)
        surfaces += drawn
        labels += [truth(i, s.points) > 0.5 for i, s in enumerate(drawn)]
    return head.fit(surfaces, labels, seed)


def store_fit(head: SurfaceHead, path: Path, summary: dict[str, float]) -> None:
    """Write a fitted head's state and its fit's summary to ``path`` (atomically: concurrent
    trainings storing the same fit leave one whole file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}{TMP_SUFFIX}")
    try:
        save_file({k: v.detach().contiguous().cpu() for k, v in head.state_dict().items()}, str(tmp), metadata={"fit": json.dumps(summary)})
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_fit(head: SurfaceHead, path: Path) -> dict[str, float] | None:
    """Load a stored fit into ``head``; its summary, or None when there is none."""
    if not path.is_file():
        return None
    head.load_state_dict(load_file(str(path)))
    with safe_open(str(path), "pt") as fh:
        return json.loads((fh.metadata() or {}).get("fit", "{}"))
