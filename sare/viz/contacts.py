"""``contacts.png``: the contact graph. Fragments are nodes; an edge's width grows with its
predicted contact probability; edges a stage used are solid green, rejected ones dashed with their
reason, predicted pairs no stage decided on grey.

One panel per decision source present: the registrar (``report["registration"]["edges"]``) and
SARe-Refine's verifier (``report["verification"]``). The registrar's panel draws the whole
predicted graph (every pair whose probability reaches ``min_prob``) and marks the pairs it used
to place a fragment; "used" says what the registrar did, not that the contact is right. Without
either source, one panel shows the predicted graph alone.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sare.viz.colors import PALETTE
from sare.viz.files import save_figure

KEPT_COLOR, REJECTED_COLOR, UNDECIDED_COLOR = "#1b7837", "#b2182b", "#4d4d4d"


@dataclass
class Edge:
    first: int
    second: int
    kept: bool | None  # None: no stage decided on it (predicted contacts only)
    reason: str
    prob: float | None


def _prob(contact: np.ndarray | None, i: int, j: int, fallback: float | None) -> float | None:
    if contact is not None and i < len(contact) and j < len(contact):
        return float(max(contact[i][j], contact[j][i]))
    return fallback


def registrar_edges(registration: Mapping[str, Any], contact: np.ndarray | None) -> list[Edge]:
    """Edges of ``Registration.to_dict()``: ``{"edges": [{"edge": [i, j], "kept", "reason", "contact_prob"}]}``."""
    return [Edge(int(e["edge"][0]), int(e["edge"][1]), bool(e["kept"]), str(e.get("reason", "")),
                 _prob(contact, int(e["edge"][0]), int(e["edge"][1]), e.get("contact_prob")))
            for e in registration.get("edges", [])]


def verifier_edges(verification: Mapping[str, Any], contact: np.ndarray | None) -> list[Edge]:
    """Edges of ``ObjectVerification.to_dict()``: ``{"candidates": [[i, j, score]], "kept": [[i, j]],
    "rejected": [{"edge": [i, j], "reason"}]}``."""
    score = {(int(c[0]), int(c[1])): float(c[2]) for c in verification.get("candidates", [])}
    edges = [Edge(int(i), int(j), True, "kept", _prob(contact, int(i), int(j), score.get((int(i), int(j)))))
             for i, j in verification.get("kept", [])]
    for r in verification.get("rejected", []):
        i, j = (int(v) for v in r["edge"])
        edges.append(Edge(i, j, False, str(r.get("reason", "")), _prob(contact, i, j, score.get((i, j)))))
    return edges


def predicted_edges(contact: np.ndarray, min_prob: float) -> list[Edge]:
    k = len(contact)
    return [Edge(i, j, None, "", _prob(contact, i, j, None)) for i in range(k) for j in range(i + 1, k)
            if _prob(contact, i, j, None) >= min_prob]


def _draw(ax: Any, names: Sequence[str], edges: list[Edge], title: str, stable: set[int], unplaced: set[int]) -> None:
    k = len(names)
    angle = np.pi / 2 - 2 * np.pi * np.arange(k) / k
    xy = np.stack([np.cos(angle), np.sin(angle)], 1)
    for e in edges:
        (x0, y0), (x1, y1) = xy[e.first], xy[e.second]
        width = 0.8 + 5.0 * (e.prob if e.prob is not None else 0.3)
        color = UNDECIDED_COLOR if e.kept is None else KEPT_COLOR if e.kept else REJECTED_COLOR
        ax.plot([x0, x1], [y0, y1], color=color, linestyle=(0, (4, 3)) if e.kept is False else "-",
                linewidth=width, alpha=0.85, zorder=1, solid_capstyle="round")
        text = "" if e.prob is None else f"p={e.prob:.2f}"
        if e.kept is False and e.reason:
            text = "\n".join([*textwrap.wrap(e.reason, 26), text]).strip()
        if text:
            # 40 % along the edge, not at its middle: the labels of crossing diagonals stay apart
            ax.text(x0 + 0.4 * (x1 - x0), y0 + 0.4 * (y1 - y0), text, fontsize=7, ha="center", va="center", zorder=3,
                    color=color,
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.85})
    for n, (x, y) in enumerate(xy):
        ax.scatter([x], [y], s=300, color=PALETTE[n % len(PALETTE)] / 255.0, zorder=2,
                   edgecolors="black", linewidths=2.5 if n in stable else 0.6, alpha=0.35 if n in unplaced else 1.0)
        ax.text(x * 1.3, y * 1.3, names[n], fontsize=8, ha="center", va="center")
    ax.set_xlim(-1.55, 1.55), ax.set_ylim(-1.45, 1.45)
    ax.set_aspect("equal")
    ax.axis("off")
    kept, rejected = sum(e.kept is True for e in edges), sum(e.kept is False for e in edges)
    undecided = len(edges) - kept - rejected
    word = "used" if title == "registrar" else "kept"  # the registrar places through a contact; the verifier keeps a checked one
    ax.set_title(title if title == "predicted contacts" else f"{title}: {kept} {word}, {rejected} rejected"
                 + (f", {undecided} more predicted" if undecided else ""), fontsize=10)


def contact_figure(
    names: Sequence[str],
    contact: np.ndarray | None = None,
    registration: Mapping[str, Any] | None = None,
    verification: Mapping[str, Any] | None = None,
    min_prob: float = 0.1,
) -> Any:
    """The contact graph of fragments ``names`` (local index order) as a matplotlib figure; None
    when there is nothing to draw (no contact head and no decisions)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    contact = None if contact is None else np.asarray(contact, dtype=np.float64)
    panels: list[tuple[str, list[Edge], set[int], set[int]]] = []
    if registration:
        placed = set(registration.get("placed", range(len(names))))
        decided = registrar_edges(registration, contact)
        seen = {frozenset((e.first, e.second)) for e in decided}
        others = [e for e in predicted_edges(contact, min_prob) if frozenset((e.first, e.second)) not in seen] if contact is not None else []
        panels.append(("registrar", decided + others, set(), set(range(len(names))) - placed))
    if verification:
        panels.append(("SARe-Refine verifier", verifier_edges(verification, contact), set(verification.get("stable", [])), set()))
    if not panels and contact is not None:
        panels.append(("predicted contacts", predicted_edges(contact, min_prob), set(), set()))
    if not panels:
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 5.6), squeeze=False)
    for ax, (title, edges, stable, unplaced) in zip(axes[0], panels, strict=True):
        _draw(ax, names, edges, title, stable, unplaced)
    decided = any(e.kept is not None for _, edges, _, _ in panels for e in edges)
    legend = [Line2D([], [], color=KEPT_COLOR, lw=3, label="used to place a fragment (not checked against the truth)"),
              Line2D([], [], color=REJECTED_COLOR, lw=3, linestyle=(0, (4, 3)), label="rejected (reason)")] if decided else []
    legend.append(Line2D([], [], color=UNDECIDED_COLOR, lw=1, label=f"predicted contact (p >= {min_prob:g}); width: probability"))
    if any(p[2] for p in panels):
        legend.append(Line2D([], [], marker="o", color="white", markeredgecolor="black", markeredgewidth=2.5, markersize=12,
                             label="verified subassembly"))
    if any(p[3] for p in panels):
        legend.append(Line2D([], [], marker="o", color="white", markerfacecolor="lightgrey", markersize=12, label="not placed"))
    columns = min(len(legend), 3 if len(panels) > 1 else 2)
    fig.legend(handles=legend, loc="lower center", ncol=columns, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.04 * -(-len(legend) // columns) + 0.02, 1, 1))
    return fig


def write_contacts(
    path: Path,
    names: Sequence[str],
    contact: np.ndarray | None = None,
    registration: Mapping[str, Any] | None = None,
    verification: Mapping[str, Any] | None = None,
    min_prob: float = 0.1,
) -> Path | None:
    """Save :func:`contact_figure` as ``path`` (PNG); None when there is nothing to draw."""
    fig = contact_figure(names, contact, registration, verification, min_prob)
    return None if fig is None else save_figure(fig, path)


