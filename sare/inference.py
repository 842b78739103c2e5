"""The one inference path, shared by the evaluator and ``sare assemble``: SARe-Gen's first pass
(best of N draws by a model-side score), the registrar on the structure heads, SARe-Refine's
second pass, and the poses that come out.

With a registrar, the fragments it places take its poses; SARe-Refine (when on) then verifies the
registered assembly's contacts, keeps the verified subassemblies known (s_i = 1) and guided, and
resamples the rest, the verifier choosing per fragment between the registrar's pose and the
resampled one. Without one, SARe-Refine verifies the first pass itself.
"""

from __future__ import annotations

import inspect
import pickle
from concurrent.futures import Executor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from sare.batch import QueryBatch
from sare.data.dataset import object_rng
from sare.data.sample import Sample
from sare.errors import SareError
from sare.fragments import FragmentSet
from sare.geometry.kabsch import apply_segments
from sare.interfaces import (
    Guide,
    ObjectVerification,
    Registrar,
    Registration,
    Sampler,
    SurfaceHead,
    SurfacePoints,
    Verifier,
    stable_mask,
)
from sare.model.sare_gen import Prediction, SAReGen
from sare.precision import autocast
from sare.registrar_inputs import (
    ORACLE_BAND,
    REGISTRATION_STREAM,
    PartnerField,
    ProbabilityField,
    blend,
    constant_probability,
    densify,
    facet_field,
    fracture_of,
    input_frame_surfaces,
    nearest_field,
    nearest_query,
    oracle_partner,
    oracle_probability,
    pooled_query,
    split_queries,
    with_fracture,
)
from sare.registry import Registry
from sare.settings import LABELS, FacetPrior, InferenceSettings, missing_structure

#: the labels under which a surface head, when there is one, says where the fracture surfaces are
SURFACE_LABELS = ("predicted", "predicted_fracture")
#: queries whose partner rows a sample pools when a surface head marks the fracture samples: a
#: strip sample's nearest query is often a wall query, whose rows are small and noisy
POOL = 4
#: RNG stream of the sampling noise
NOISE_STREAM = 5
#: draw offset of the second pass's noise
SECOND_PASS_DRAW = 1000
#: noise draws of the flow's check of the registrar's assembly (``Pipeline.flow_check``), and its flow times:
#: near the data end, where a right assembly is nearly a fixed point of the denoiser
CHECK_DRAW, CHECK_DRAWS, CHECK_TIMES = 2000, 4, (0.05, 0.15, 0.3)
#: the flow's check scales a fragment's confidence by exp(-max(0, error - FLOW_FLOOR) / FLOW_SCALE)
#: (squared distances, normalised units): right fragments of the quickstart's checkpoint have a median
#: error of 0.063, wrong ones 0.10 (chosen on its 36 held-out objects: docs/results/rotation/README.md)
FLOW_FLOOR, FLOW_SCALE = 0.06, 0.05


@dataclass
class Refiner:
    """SARe-Refine: verify the first pass, then resample guided by the stable subassemblies."""

    verifier: Verifier
    sampler: Sampler

    def __call__(self, model: SAReGen, batch: QueryBatch, first: Prediction, noise: torch.Tensor) -> tuple[Prediction, list[ObjectVerification]]:
        require_heads(first, "eval.refine")
        reports = self.verifier.verify(first.coords, first.structure["fracture"], first.structure["contact"], batch)
        stable = stable_mask(reports, batch)
        return self.resample(model, batch, stable, first.coords, noise), reports

    def resample(self, model: SAReGen, batch: QueryBatch, stable: torch.Tensor, reference: torch.Tensor, noise: torch.Tensor) -> Prediction:
        """Second pass: ``stable`` fragments known and pulled towards ``reference``."""
        second = replace(batch, known=batch.known | stable)
        guide = Guide(mask=batch.query_mask(stable & ~batch.hard), reference=reference)
        return model.predict(second, self.sampler, noise, guide)


HEADS_NEEDED = "needs a model trained with both the fracture and the contact heads (model.heads)"


def require_heads(pred: Prediction, key: str) -> None:
    if "contact" not in pred.structure or "fracture" not in pred.structure:
        raise SareError(f"{key} {HEADS_NEEDED}")


@dataclass
class Pipeline:
    """How to turn a model into poses: sampler, draws, registrar, refine, precision."""

    sampler: Sampler
    samples: int = 1
    refiner: Refiner | None = None
    registrar: Registrar | None = None
    labels: str = "predicted"
    points: int = 2000  # registration samples per fragment (a surface head's own count), plus ``extra`` on likely fracture faces
    extra: int = 1500
    precision: str = "fp32"
    structure_time: float = 0.0  # flow time at which the structure heads are read (SAReGen.predict)
    workers: int = 1  # processes the evaluator runs the registrar in (eval.workers), through ``executor``
    executor: Executor | None = None  # the worker processes the registrar runs objects in; None = here
    surface_head: SurfaceHead | None = None  # fracture probabilities on the dense samples (the model's, eval.surface_head)
    flow_check: bool = False  # the flow checks the registrar's assembly and scales each fragment's confidence (eval.flow_check)
    facet_prior: FacetPrior | None = None  # fracture probability from the meshes' facet roughness (eval.facet_prior)
    flow_seeds: bool = False  # every draw's poses seed the registrar's hypotheses (eval.flow_seeds)
    fracture_fusion: float = 0.0  # weight of the query fracture head beside the surface head (eval.fracture_fusion)

    def __post_init__(self) -> None:
        if self.labels not in LABELS:
            raise SareError(f"eval.registrar_labels: '{self.labels}' is not one of {', '.join(LABELS)}")
        if not 0.0 <= self.structure_time <= 1.0:
            raise SareError(f"eval.structure_time: {self.structure_time} must lie in [0, 1]")
        if not 0.0 <= self.fracture_fusion <= 1.0:
            raise SareError(f"eval.fracture_fusion: {self.fracture_fusion} must lie in [0, 1]")
        if self.flow_seeds and self.registrar is not None and "initial" not in inspect.signature(self.registrar.register).parameters:
            raise SareError(f"eval.flow_seeds: the registrar {type(self.registrar).__name__} takes no initial poses "
                            "(Registrar.register's `initial`); set eval.flow_seeds=false")
        if self.surface_head is not None:  # its descriptors depend on the density it was fitted at
            self.points = self.surface_head.points
        if self.executor is not None and self.registrar is not None:
            try:  # what the worker processes will receive
                pickle.dumps(self.registrar)
            except (pickle.PicklingError, AttributeError, TypeError) as err:
                name = type(self.registrar).__name__
                raise SareError(f"eval.workers: the registrar {name} cannot be sent to worker processes ({err}); set eval.workers=1") from None

    @classmethod
    def from_settings(cls, settings: InferenceSettings, registry: Registry, model: SAReGen) -> Pipeline:
        """The pipeline ``settings`` describe, its components built from ``registry``; the registrar
        reads ``model``'s surface head when it has one and ``settings.surface_head`` is on. No
        ``executor`` yet: :func:`sare.eval.evaluator.evaluate` opens ``workers`` processes."""
        sampler = registry.build("sampler", settings.sampler, key="eval.sampler")
        refiner = None
        if settings.refine:
            refiner = Refiner(registry.build("verifier", settings.verifier, key="eval.verifier"),
                              registry.build("sampler", settings.refine_sampler, key="eval.refine_sampler"))
        registrar = registry.build("registrar", settings.registrar, key="eval.registrar") if settings.registrar is not None else None
        return cls(sampler, settings.samples, refiner, registrar, settings.registrar_labels, precision=settings.precision,
                   structure_time=settings.structure_time, surface_head=model.surface_head if settings.surface_head else None,
                   flow_check=settings.flow_check, workers=settings.workers, facet_prior=FacetPrior.from_node(settings.facet_prior),
                   flow_seeds=settings.flow_seeds, fracture_fusion=settings.fracture_fusion)


@dataclass
class Outcome:
    """One object's result: normalised input -> assembled poses and what produced them."""

    rotations: np.ndarray  # (K, 3, 3)
    translations: np.ndarray  # (K, 3)
    selection_score: float
    draw: int
    frac_prob: np.ndarray | None = None  # (M,) fracture probability per query
    contact_prob: np.ndarray | None = None  # (K, K)
    partner_prob: np.ndarray | None = None  # (M, K) probability that a query touches fragment j
    registration: Registration | None = None
    verification: ObjectVerification | None = None
    flow_error: np.ndarray | None = None  # (K,) how far the flow moves each fragment of the assembly (Pipeline.flow_check)
    flow_poses: np.ndarray | None = None  # (D, K, 4, 4) every draw's poses (Pipeline.flow_seeds)
    refined: tuple[int, ...] | None = None  # fragments whose pose SARe-Refine's second pass gave (after a registrar)

    def record(self) -> dict[str, Any]:
        """JSON-able summary for results rows and ``report.json``."""
        out: dict[str, Any] = {"selection_score": self.selection_score, "draw": self.draw}
        if self.verification is not None:
            out["verification"] = self.verification.to_dict()
        if self.registration is not None:
            out["registration"] = self.registration.to_dict()
        if self.refined is not None:
            out["refined"] = list(self.refined)
        if self.flow_error is not None:
            out["flow_error"] = [round(float(e), 6) for e in self.flow_error]
        return out


def rigidity_residual(pred: Prediction, batch: QueryBatch) -> torch.Tensor:
    """(B,) mean distance between predicted queries and their best rigid fit: a model-side score."""
    fitted = apply_segments(pred.rotations, pred.translations, batch.coord_in, batch.offset_part)
    err = (fitted - pred.coords).norm(dim=-1)
    return err.new_zeros(batch.num_objects).index_add_(0, batch.query_obj(), err) / batch.obj_counts()


def object_noise(samples: list[Sample], indices: list[int], seed: int, draw: int, device: torch.device) -> torch.Tensor:
    parts = []
    for s, index in zip(samples, indices):
        g = torch.Generator().manual_seed(int(object_rng(seed, NOISE_STREAM, draw, index).integers(2**62)))
        parts.append(torch.randn(int(s.counts.sum()), 3, generator=g))
    return torch.cat(parts).to(device)


@dataclass
class ObjectPrediction:
    """One object's slice of a :class:`Prediction` (numpy)."""

    rotations: np.ndarray
    translations: np.ndarray
    frac_prob: np.ndarray | None
    contact_prob: np.ndarray | None
    partner_prob: np.ndarray | None


def _split(batch: QueryBatch, pred: Prediction) -> list[ObjectPrediction]:
    """Per object: poses and whatever the structure heads predicted."""
    out, start = [], 0
    ends = batch.offset_obj.tolist()
    frac, contact, partner = (pred.structure.get(key) for key in ("fracture", "contact", "partner"))
    for b, k in enumerate(batch.num_parts.tolist()):
        q0 = 0 if b == 0 else ends[b - 1]
        out.append(ObjectPrediction(
            pred.rotations[start : start + k].cpu().double().numpy(), pred.translations[start : start + k].cpu().double().numpy(),
            frac[q0 : ends[b]].float().cpu().numpy() if frac is not None else None,
            contact[b, :k, :k].float().cpu().numpy() if contact is not None else None,
            partner[q0 : ends[b], :k].float().cpu().numpy() if partner is not None else None))
        start += k
    return out


def model_surfaces(sample: Sample) -> list[SurfacePoints]:
    """The model's own dense samples, when the meshes are not at hand."""
    ends = np.cumsum(sample.dense_counts)
    return [SurfacePoints(sample.dense_coord[a:e].astype(np.float64), sample.dense_normal[a:e].astype(np.float64))
            for a, e in zip(ends - sample.dense_counts, ends)]


def register_object(pipeline: Pipeline, sample: Sample, fs: FragmentSet | None, outcome: Outcome, seed: int, index: int) -> Registration:
    """Run the registrar on one object with the labels ``pipeline.labels`` asks for, and with the
    facet prior as ``pipeline.facet_prior.use`` says (the fallback: :class:`sare.settings.FacetPrior`)."""
    assert pipeline.registrar is not None
    rng = object_rng(seed, REGISTRATION_STREAM, index)
    surfaces = input_frame_surfaces(fs, sample, pipeline.points, rng) if fs is not None else model_surfaces(sample)
    partner, field_, contact = _labels(pipeline.labels, sample, surfaces, outcome)
    surface_labels = fs is not None and pipeline.labels in SURFACE_LABELS
    if surface_labels and pipeline.surface_head is not None:
        surface = nearest_field([s.points for s in surfaces], [pipeline.surface_head.probability(s) for s in surfaces])
        field_ = blend(surface, field_, pipeline.fracture_fusion)
    pool = outcome.partner_prob if surface_labels and (pipeline.surface_head is not None or pipeline.facet_prior is not None) else None

    initial = outcome.flow_poses if pipeline.flow_seeds else None

    def run(field: ProbabilityField, mask: str) -> Registration:
        at_queries = np.concatenate([field(i, q) for i, q in enumerate(split_queries(sample, sample.coord_in))])
        return replace(_register_with(pipeline, sample, fs, surfaces, field, partner, pool, contact, rng, index, initial),
                       fracture_mask=mask, query_fracture=at_queries)

    prior = pipeline.facet_prior if surface_labels else None
    if prior is None or not any(f.is_mesh for f in fs.fragments):  # type: ignore[union-attr]  # fs is set with surface labels
        return run(field_, "heads")
    if prior.use == "always":
        return run(facet_field(fs, sample, prior, field_), "facet_prior")  # type: ignore[arg-type]
    first = run(field_, "heads")
    free = [i for i in range(len(surfaces)) if i != sample.anchor and not sample.hard[i]]
    if not free or first.confidence[free].min() >= prior.confident:
        return first  # the prior's roughness is not even computed
    second = run(facet_field(fs, sample, prior, field_), "facet_prior")  # type: ignore[arg-type]
    return second if second.confidence[free].mean() > first.confidence[free].mean() else first


def _register_with(pipeline: Pipeline, sample: Sample, fs: FragmentSet | None, surfaces: list[SurfacePoints], field_: ProbabilityField,
                   partner: PartnerField | None, pool: np.ndarray | None, contact: np.ndarray, rng: np.random.Generator, index: int,
                   initial: np.ndarray | None) -> Registration:
    """One registration of ``surfaces`` with fracture field ``field_`` (the partner field, when
    there is one and ``pool`` holds the partner head's queries, keeps only its fracture samples),
    seeded by the flow's poses ``initial`` when given."""
    assert pipeline.registrar is not None
    if partner is not None and pool is not None:
        partner = with_fracture(pooled_query(sample, pool, POOL), field_)
    if fs is not None:
        surfaces, probs = densify(fs, sample, surfaces, field_, pipeline.extra, rng)
    else:
        probs = [field_(i, s.points) for i, s in enumerate(surfaces)]
    partners = None if partner is None else [partner(i, s.points) for i, s in enumerate(surfaces)]
    fixed = [i for i in range(len(surfaces)) if sample.hard[i] and i != sample.anchor]
    seeds = {} if initial is None else {"initial": initial}  # a registrar without `initial` runs unseeded (Pipeline checks)
    return pipeline.registrar.register(surfaces, probs, contact, sample.anchor, fixed, seed=index, partner_prob=partners, **seeds)


def _register_all(pipeline: Pipeline, samples: list[Sample], sets: list[FragmentSet | None], outcomes: list[Outcome],
                  seed: int, indices: list[int]) -> list[Registration]:
    """:func:`register_object` for every object, in ``pipeline.executor``'s processes when it has
    one. Each object's registration is seeded by its index, so the result does not depend on it.
    The workers take the objects with the most fragments first (the slowest to register), so
    that none is left alone with a long one at the end of the batch."""
    n = len(samples)
    if pipeline.executor is None or n < 2:
        return [register_object(pipeline, s, fs, o, seed, i) for s, fs, o, i in zip(samples, sets, outcomes, indices)]
    portable = replace(pipeline, refiner=None, executor=None)
    order = sorted(range(n), key=lambda b: -len(samples[b].counts))
    futures = {b: pipeline.executor.submit(register_object, portable, samples[b], sets[b], outcomes[b], seed, indices[b]) for b in order}
    return [futures[b].result() for b in range(n)]


def _labels(labels: str, sample: Sample, surfaces: list[SurfacePoints], outcome: Outcome) -> tuple[PartnerField | None, ProbabilityField, np.ndarray]:
    """(partner field or None, fracture field, contact matrix) for ``eval.registrar_labels``."""
    k = len(surfaces)
    everything = np.ones((k, k)) - np.eye(k)
    if labels == "oracle":
        partner = oracle_partner(sample, surfaces, ORACLE_BAND)
        return partner, fracture_of(partner), sample.contact
    if labels == "oracle_fracture":
        return None, oracle_probability(sample, surfaces, ORACLE_BAND), sample.contact
    if labels == "none":
        return None, constant_probability(), everything
    heads = {name for name, value in (("contact", outcome.contact_prob), ("fracture", outcome.frac_prob), ("partner", outcome.partner_prob))
             if value is not None}
    why = missing_structure(labels, heads)
    if why:
        raise SareError(f"{why}: use a checkpoint trained with it (model.heads), or registrar_labels: none")
    contact = everything if labels == "predicted_fracture" else outcome.contact_prob
    if labels == "predicted_contact":
        return None, constant_probability(), contact
    if outcome.partner_prob is not None:  # which neighbour each sample touches: per-pair patches
        partner = nearest_query(sample, outcome.partner_prob)
        return partner, fracture_of(partner), contact
    assert outcome.frac_prob is not None
    return None, nearest_query(sample, outcome.frac_prob), contact


def infer(
    model: SAReGen,
    batch: QueryBatch,
    samples: list[Sample],
    pipeline: Pipeline,
    *,
    seed: int,
    indices: list[int],
    fragment_sets: list[FragmentSet | None] | None = None,
) -> tuple[list[Outcome], Prediction]:
    """Poses for every object of ``batch``; also returns the last first-pass prediction (for the
    structure-head metrics)."""
    device = batch.device
    best: list[Outcome | None] = [None] * len(samples)
    drawn: list[list[np.ndarray]] = [[] for _ in samples]  # every draw's (K, 4, 4) poses per object
    with autocast(pipeline.precision, device):
        for draw in range(pipeline.samples):
            pred = model.predict(batch, pipeline.sampler, object_noise(samples, indices, seed, draw, device), structure_time=pipeline.structure_time)
            verification: list[ObjectVerification | None] = [None] * len(samples)
            if pipeline.refiner is not None and pipeline.registrar is None:
                pred, reports = pipeline.refiner(model, batch, pred, object_noise(samples, indices, seed, SECOND_PASS_DRAW + draw, device))
                verification = list(reports)
            scores = rigidity_residual(pred, batch).tolist()
            for b, (obj, sc) in enumerate(zip(_split(batch, pred), scores)):
                drawn[b].append(_homogeneous(obj.rotations, obj.translations))
                current = best[b]
                if current is None or sc < current.selection_score:
                    best[b] = Outcome(obj.rotations, obj.translations, sc, draw, obj.frac_prob, obj.contact_prob, obj.partner_prob,
                                      verification=verification[b])
        outcomes = [o for o in best if o is not None]
        for outcome, poses in zip(outcomes, drawn):
            outcome.flow_poses = np.stack(poses)
        if pipeline.registrar is not None:
            sets = fragment_sets or [None] * len(samples)
            for outcome, reg in zip(outcomes, _register_all(pipeline, samples, sets, outcomes, seed, indices)):
                outcome.registration = reg
                outcome.rotations = np.where(reg.placed[:, None, None], reg.rotations, outcome.rotations)
                outcome.translations = np.where(reg.placed[:, None], reg.translations, outcome.translations)
            if pipeline.flow_check:
                _check_by_flow(model, batch, samples, outcomes, seed, indices)
            if pipeline.refiner is not None:
                _second_pass(model, batch, samples, outcomes, pipeline.refiner, seed, indices)
    return outcomes, pred


def _homogeneous(rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """(K, 4, 4) from (K, 3, 3) and (K, 3)."""
    out = np.tile(np.eye(4), (len(rotations), 1, 1))
    out[:, :3, :3], out[:, :3, 3] = rotations, translations
    return out


def flow_factor(error: np.ndarray) -> np.ndarray:
    """What the flow's check multiplies a fragment's confidence by, given its error."""
    return np.exp(-np.maximum(0.0, error - FLOW_FLOOR) / FLOW_SCALE)


def _check_by_flow(model: SAReGen, batch: QueryBatch, samples: list[Sample], outcomes: list[Outcome], seed: int, indices: list[int]) -> None:
    """The flow checks the registered assemblies (:meth:`SAReGen.assembly_error` on the outcomes'
    poses: the registrar's, the flow's where it placed nothing): every placed free fragment's
    confidence is scaled by :func:`flow_factor` of its own queries' mean error. A wrong fragment is
    pulled away even where its subassembly mates well, which the registrar's confidence (shared by
    a subassembly) cannot see. Sets each outcome's ``flow_error``."""
    device, dtype = batch.device, batch.coord_in.dtype
    rot = torch.as_tensor(np.concatenate([o.rotations for o in outcomes]), dtype=dtype, device=device)
    trans = torch.as_tensor(np.concatenate([o.translations for o in outcomes]), dtype=dtype, device=device)
    coords = apply_segments(rot, trans, batch.coord_in, batch.offset_part)
    noises = [object_noise(samples, indices, seed, CHECK_DRAW + d, device) for d in range(CHECK_DRAWS)]
    error = model.assembly_error(batch, coords, noises, CHECK_TIMES)
    per_part = (error.new_zeros(len(batch.part_counts())).index_add_(0, batch.part, error) / batch.part_counts()).cpu().double().numpy()
    start = 0
    for outcome, sample in zip(outcomes, samples):
        reg, k = outcome.registration, len(sample.counts)
        assert reg is not None
        outcome.flow_error = per_part[start : start + k]
        start += k
        free = reg.placed & ~np.asarray(sample.hard, bool)
        outcome.registration = replace(reg, confidence=np.where(free, reg.confidence * flow_factor(outcome.flow_error), reg.confidence))


def _second_pass(model: SAReGen, batch: QueryBatch, samples: list[Sample], outcomes: list[Outcome], refiner: Refiner, seed: int, indices: list[int]) -> None:
    """SARe-Refine after registration. The verifier checks the predicted contacts on the registered
    assembly, reading the fracture probability the registrar read; the anchor, pinned fragments
    and registered fragments in a verified subassembly keep their poses (known and guided in the
    second pass) and the rest are resampled. A resampled
    fragment the registrar had placed takes its new pose only where the verifier, run again on the
    new assembly, joins it to a kept fragment: geometric evidence, never the registrar's score,
    decides between the two poses. Sets each outcome's ``verification`` (of the registered
    assembly) and ``refined`` (the fragments whose pose came from the second pass)."""
    dev = batch.device
    registrations = []
    for outcome in outcomes:
        if outcome.frac_prob is None or outcome.contact_prob is None:
            raise SareError(f"eval.refine {HEADS_NEEDED}")
        assert outcome.registration is not None and outcome.registration.query_fracture is not None  # set by register_object
        registrations.append(outcome.registration)
    frac = torch.from_numpy(np.concatenate([r.query_fracture for r in registrations])).float().to(dev)  # type: ignore[misc]
    kmax = max(len(o.rotations) for o in outcomes)
    contact = torch.zeros(len(outcomes), kmax, kmax, device=dev)
    for b, o in enumerate(outcomes):
        contact[b, : len(o.rotations), : len(o.rotations)] = torch.from_numpy(o.contact_prob).float()  # type: ignore[arg-type]
    reference = _assembly(batch, [(o.rotations, o.translations) for o in outcomes])
    first = refiner.verifier.verify(reference, frac, contact, batch)
    placed = [r.placed for r in registrations]
    pinned = [np.asarray(s.hard, bool) | (np.arange(len(s.counts)) == s.anchor) for s in samples]
    keep = [pin | (reg & np.isin(np.arange(len(reg)), v.stable)) for pin, reg, v in zip(pinned, placed, first)]
    second = refiner.resample(model, batch, torch.from_numpy(np.concatenate(keep)).to(dev), reference,
                              object_noise(samples, indices, seed, SECOND_PASS_DRAW, dev))
    resampled = [(obj.rotations, obj.translations) for obj in _split(batch, second)]
    trial = [(np.where(k[:, None, None], o.rotations, r), np.where(k[:, None], o.translations, t))
             for o, k, (r, t) in zip(outcomes, keep, resampled)]
    joined = [_joined_to(v, k) for v, k in zip(refiner.verifier.verify(_assembly(batch, trial), frac, contact, batch), keep)]
    for outcome, k, reg, join, (rot, trans), verification in zip(outcomes, keep, placed, joined, resampled, first):
        refined = ~k & (~reg | join)
        outcome.rotations = np.where(refined[:, None, None], rot, outcome.rotations)
        outcome.translations = np.where(refined[:, None], trans, outcome.translations)
        outcome.verification, outcome.refined = verification, tuple(int(i) for i in np.flatnonzero(refined))


def _assembly(batch: QueryBatch, pairs: list[tuple[np.ndarray, np.ndarray]]) -> torch.Tensor:
    """(N, 3) queries moved by every object's (rotations (K, 3, 3), translations (K, 3))."""
    rot = torch.from_numpy(np.concatenate([r for r, _ in pairs])).float().to(batch.device)
    trans = torch.from_numpy(np.concatenate([t for _, t in pairs])).float().to(batch.device)
    return apply_segments(rot, trans, batch.coord_in, batch.offset_part)


def _joined_to(verification: ObjectVerification, kept: np.ndarray) -> np.ndarray:
    """(K,) bool: fragments the verifier's kept edges connect to a fragment of ``kept``."""
    k = len(kept)
    edges = [(e.first, e.second) for e in verification.edges if e.kept]
    graph = coo_matrix((np.ones(len(edges)), ([i for i, _ in edges], [j for _, j in edges])), shape=(k, k))
    _, label = connected_components(graph, directed=False)
    return np.isin(label, label[kept]) & ~kept
