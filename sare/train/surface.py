"""Fitting a model's surface head on the training split, once, before the flow trains.

Each training fracture's fragments are sampled as the registrar samples them (``head.points``
area-uniform samples per fragment, in the input frame) and labelled with the ground-truth rule the
registrar's oracle uses (a sample within :data:`sare.registrar_inputs.ORACLE_BAND` of another
fragment in the assembled frame is fracture surface). Seeded per object, so the fit does not depend on how
the run is split across processes or resumed.
"""

from __future__ import annotations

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
