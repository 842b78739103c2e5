"""What every assembly shares: the settings it takes from its registrar (:class:`Context`), and
the steps after it: a joint refinement in which every placed fragment is re-fitted against all
its placed neighbours at once (so loops in the contact graph pull chained errors back), and each
placement's final evidence."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sare_registrars.pairwise import FINE_POINTS, PairSettings, PreparedFragment, contact, inside, mating_icp

#: ICP iterations per fragment and sweep of the joint refinement (it stops early once converged)
REFINE_ITERATIONS = 30


@dataclass(frozen=True)
class Context:
    """What an assembly takes from its registrar: the pairwise registration settings, the contact
    probability below which a pair is not expected to touch, the largest admissible
    interpenetration, the contact tolerance (absolute), per fragment (n, K) bool samples that
    touch each other fragment (from the partner head; None without it), and (D, K, 4, 4) poses of
    every fragment from D flow draws (None: no seeds)."""

    pair: PairSettings
    contact_threshold: float
    max_penetration: float
    tol: float
    touching: list[np.ndarray] | None = None
    initial: np.ndarray | None = None

    def seeds(self, fragment: int, frame: int) -> list[np.ndarray]:
        """The flow's poses of ``fragment`` in ``frame``'s input frame, one per draw."""
        if self.initial is None:
            return []
        return [np.linalg.solve(draw[frame], draw[fragment]) for draw in self.initial]



def moved(pose: np.ndarray, frag: PreparedFragment) -> tuple[np.ndarray, np.ndarray]:
    """``frag``'s samples and normals under ``pose``."""
    return frag.points @ pose[:3, :3].T + pose[:3, 3], frag.normals @ pose[:3, :3].T


def joint_refine(frags: list[PreparedFragment], poses: dict[int, np.ndarray], roots: list[int], tol: float, sweeps: int) -> dict[int, np.ndarray]:
    """Re-fit each placed free fragment's fracture samples onto the union of the other placed
    fragments' samples (opposed normals, within ``tol``), ``sweeps`` times."""
    poses = dict(poses)
    for _ in range(sweeps):
        for f in [i for i in poses if i not in roots]:
            others = [o for o in poses if o != f]
            placed = [moved(poses[o], frags[o]) for o in others]
            target = np.concatenate([m[0][frags[o].fracture] for m, o in zip(placed, others)])
            target_n = np.concatenate([m[1][frags[o].fracture] for m, o in zip(placed, others)])
            if len(target) < 6:
                continue
            src, src_n = frags[f].points[frags[f].fracture], frags[f].normals[frags[f].fracture]
            poses[f] = mating_icp(src, src_n, target, target_n, poses[f], tol, tol, REFINE_ITERATIONS, FINE_POINTS)
    return poses


def touching(frags: list[PreparedFragment], poses: dict[int, np.ndarray], f: int, samples: np.ndarray, tol: float) -> np.ndarray:
    """(len(samples),) bool: which of fragment f's ``samples`` (indices), at the final poses, touch
    another placed fragment's fracture samples (within ``tol``, opposed normals)."""
    pf, nf = moved(poses[f], frags[f])
    pf, nf = pf[samples], nf[samples]
    hit = np.zeros(len(samples), bool)
    for o in poses:
        if o != f:
            inv = np.linalg.inv(poses[o])
            hit |= contact(pf @ inv[:3, :3].T + inv[:3, 3], nf @ inv[:3, :3].T, frags[o], tol)[0]
    return hit


def placement_evidence(frags: list[PreparedFragment], poses: dict[int, np.ndarray], f: int, tol: float) -> tuple[float, float]:
    """(share of f's fracture samples touching another placed fragment, largest share of f's
    samples inside one other placed fragment) at the final poses."""
    region = np.flatnonzero(frags[f].fracture)
    share = float(touching(frags, poses, f, region, tol).mean()) if len(region) else 0.0
    pf, _ = moved(poses[f], frags[f])
    worst = 0.0
    for o in poses:
        if o != f:
            inv = np.linalg.inv(poses[o])
            worst = max(worst, float(inside(pf @ inv[:3, :3].T + inv[:3, 3], frags[o], tol).mean()))
    return share, worst
