"""Every view of one assembly, written next to its ``poses.json``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sare.fragments import Fragment
from sare.viz.contacts import write_contacts
from sare.viz.fracture import write_fracture_ply
from sare.viz.preview import write_preview
from sare.viz.scene import write_glb

Poses = Mapping[str, np.ndarray]


def write_views(
    out: Path,
    fragments: Sequence[Fragment],
    poses: Poses,
    report: Mapping[str, Any],
    *,
    queries: Mapping[str, np.ndarray] | None = None,
    fracture: Mapping[str, np.ndarray] | None = None,
    gt: Poses | None = None,
    inputs: Poses | None = None,
    title: str | None = None,
) -> list[Path]:
    """Write into ``out``:

    - ``assembled.glb`` (and ``gt.glb`` with ``gt``): one named node per fragment under its pose;
      ``gt`` is first moved into the assembly's frame through ``report["anchor"]`` (as ``sare score``
      aligns predictions), so the two can be overlaid;
    - ``preview.png``: the pieces as given (``inputs``, default: their own frames), the assembly and
      the ground truth, two viewpoints each; the legend marks ``report["anchor"]`` and gives each
      other fragment's ``report["confidence"]`` (and, with ``report["gt"]``, whether it is correct);
    - ``fracture.ply`` with ``queries`` and ``fracture`` (own-frame query points and their fracture
      probabilities, per fragment name), the queries placed by ``poses``;
    - ``contacts.png`` from ``report``'s ``contact_probability`` (K, K), ``registration`` and
      ``verification`` entries (local indices in ``report["fragment_order"]``), when any is present.
    """
    out.mkdir(parents=True, exist_ok=True)
    written = [write_glb(out / "assembled.glb", fragments, poses)]
    if gt is not None and report.get("anchor") in gt:
        gt = align_through(gt, poses, str(report["anchor"]))
    if gt is not None:
        written.append(write_glb(out / "gt.glb", fragments, gt))
    own = {f.name: np.eye(4) for f in fragments}
    views = {"input pieces": inputs or own, "assembly": poses, **({"ground truth": gt} if gt is not None else {})}
    written.append(write_preview(out / "preview.png", fragments, views, title=title, notes=fragment_notes(report),
                                 anchor=report.get("anchor")))
    if queries and fracture:
        placed = [np.asarray(q, dtype=np.float64) @ np.asarray(poses[n])[:3, :3].T + np.asarray(poses[n])[:3, 3] for n, q in queries.items()]
        written.append(write_fracture_ply(out / "fracture.ply", np.concatenate(placed), np.concatenate([fracture[n] for n in queries])))
    names = list(report.get("fragment_order") or [f.name for f in fragments])
    contacts = write_contacts(out / "contacts.png", names, report.get("contact_probability"), report.get("registration"),
                              report.get("verification"))
    if contacts is not None:
        written.append(contacts)
    return written


def align_through(poses: Poses, target: Poses, anchor: str) -> dict[str, np.ndarray]:
    """``poses`` moved rigidly so that ``anchor`` lands on ``target[anchor]``."""
    move = np.asarray(target[anchor]) @ np.linalg.inv(np.asarray(poses[anchor]))
    return {n: move @ np.asarray(T) for n, T in poses.items()}


def query_views(sample: Any, fracture_prob: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Own-frame (file units) query points and their fracture probabilities, per fragment name,
    from a posed :class:`~sare.data.sample.Sample` and the (N,) probabilities of its queries."""
    ends = np.cumsum(sample.counts)
    prob = np.asarray(fracture_prob, dtype=np.float64).reshape(-1)
    queries, fracture = {}, {}
    for i, (a, e) in enumerate(zip(ends - sample.counts, ends, strict=True)):
        q = sample.coord_in[a:e].astype(np.float64)
        queries[sample.names[i]] = q @ sample.input_rot[i] * sample.scale + sample.input_center[i]
        fracture[sample.names[i]] = prob[a:e]
    return queries, fracture


def fragment_notes(report: Mapping[str, Any]) -> dict[str, str]:
    """Per fragment, what the legend says after its name: ``confidence 0.25`` (``report["confidence"]``),
    and with a ground truth (``report["gt"]["fragments"]``) ``, right`` or ``, wrong``."""
    truth = (report.get("gt") or {}).get("fragments") or {}
    notes = {}
    for name, conf in (report.get("confidence") or {}).items():
        verdict = truth.get(name, {}).get("correct")
        notes[name] = f"confidence {conf:.2f}" + ("" if verdict is None else ", right" if verdict else ", wrong")
    return notes
