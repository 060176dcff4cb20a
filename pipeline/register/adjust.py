"""The ICP engine: one robust Gauss-Newton (or SVD) run of any motion model over any pairs.

A *model* holds the poses being refined and says how its parameters move them:
``poses()`` (N, 4, 4), ``basis()`` (6N, P) the object-frame twist of every view per unit
of each parameter, and ``step(delta)`` (P,). :class:`FreeModel` has six parameters per
solved view; :class:`pipeline.register.turntable.TurntableModel` one angle per view (and
four for the axis). Each step matches every pair both ways, weighs the matches robustly,
solves the normal equations of all pairs at once, reduced to the model's parameters
(``Bᵀ H B δ = -Bᵀ g``), and moves the poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.register.icp import Matches, Sample, accumulate, kabsch, linearised, match, residuals, robust_weights
from pipeline.register.params import RegisterParams
from pipeline.register.rigid import apply_twist

#: A view's motion in one step is measured at this distance (mm) from the object-frame origin.
LEVER_MM = 100.0


@dataclass
class FreeModel:
    """Six unknowns per solved view: poses (N, 4, 4) moved by twists on the left."""

    current: np.ndarray
    solve: list[int]

    def poses(self) -> np.ndarray:
        return self.current

    def basis(self) -> np.ndarray:
        n = len(self.current)
        B = np.zeros((6 * n, 6 * len(self.solve)))
        for k, i in enumerate(self.solve):
            B[6 * i : 6 * i + 6, 6 * k : 6 * k + 6] = np.eye(6)
        return B

    def step(self, delta: np.ndarray) -> None:
        for k, i in enumerate(self.solve):
            self.current[i] = apply_twist(delta[6 * k : 6 * k + 6], self.current[i])


def _placed(samples: list[Sample], poses: np.ndarray, views: set[int]):
    """Sampled points and normals of ``views`` in the object frame: {view: (P, Pn)}."""
    out = {}
    for v in views:
        R, t = poses[v][:3, :3], poses[v][:3, 3]
        out[v] = (samples[v].points @ R.T + t, samples[v].normals @ R.T)
    return out


def _all_matches(scans, samples, poses, pairs, distance, min_cos) -> list[tuple[int, int, Matches]]:
    """Matches both ways for every pair: [(source, target, Matches)]."""
    placed = _placed(samples, poses, {v for p in pairs for v in p})
    out = []
    for i, j in pairs:
        for s, t in ((i, j), (j, i)):
            P, Pn = placed[s]
            out.append((s, t, match(P, Pn, scans[t].for_distance(distance), poses[t], distance, min_cos)))
    return out


def _weights(found: list[tuple[int, int, Matches]], params: RegisterParams) -> list[np.ndarray]:
    """Robust weights per match list, the spread taken over all of them together."""
    r = [residuals(m, params.method) for _, _, m in found]
    if not r:
        return []
    w = robust_weights(np.concatenate(r), params.robust, params.robust_k)
    return np.split(w, np.cumsum([len(x) for x in r])[:-1])


def _gauss_newton_step(model, found, weights, n_views: int, method: str) -> np.ndarray:
    """Solve the normal equations reduced to the model's parameters; returns the twist (6N,) applied."""
    H = np.zeros((6 * n_views, 6 * n_views))
    g = np.zeros(6 * n_views)
    for (s, t, m), w in zip(found, weights):
        if len(m) == 0:
            continue
        Ji, Jj, r = linearised(m, method)
        accumulate(H, g, s, t, Ji, Jj, r, np.repeat(w, len(r) // len(m)))
    B = model.basis()
    if B.shape[1] == 0:
        return np.zeros(6 * n_views)
    Hp, gp = B.T @ H @ B, B.T @ g
    # A whisper of Levenberg damping keeps a direction that no match constrains from exploding.
    Hp[np.diag_indices_from(Hp)] += 1e-9 * np.maximum(np.diag(Hp), 1e-12) + 1e-12
    delta = np.linalg.solve(Hp, -gp)
    model.step(delta)
    return B @ delta


def _svd_step(model: FreeModel, found, weights) -> np.ndarray:
    """Point-to-point pairwise step in closed form: move the one solved view by SVD (Kabsch)."""
    (j,) = model.solve
    A, B, W = [], [], []
    for (s, _, m), w in zip(found, weights):
        if len(m) == 0:
            continue
        moving, fixed = (m.P, m.Q) if s == j else (m.Q, m.P)
        A.append(moving)
        B.append(fixed)
        W.append(w)
    xi = np.zeros(6 * len(model.current))
    if not A:
        return xi
    D = kabsch(np.concatenate(A), np.concatenate(B), np.concatenate(W))
    model.current[j] = D @ model.current[j]
    R = D[:3, :3]
    xi[6 * j : 6 * j + 3] = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    xi[6 * j + 3 : 6 * j + 6] = D[:3, 3]
    return xi


def run_icp(scans, samples, model, pairs, distances, params: RegisterParams, closed_form: bool = False) -> int:
    """ICP of ``model``'s poses over the schedule ``distances``; returns the number of steps.

    At each level, matches are found anew before every step; the level ends when no view
    moves more than ``tolerance_mm`` (at 100 mm) or after ``iterations`` steps.
    ``closed_form`` uses SVD steps (point-to-point, one solved view) instead of Gauss-Newton.
    """
    min_cos = float(np.cos(np.deg2rad(params.max_normal_angle_deg)))
    n = len(scans)
    steps = 0
    for distance in distances:
        for _ in range(params.iterations):
            found = _all_matches(scans, samples, model.poses(), pairs, distance, min_cos)
            weights = _weights(found, params)
            xi = (
                _svd_step(model, found, weights)
                if closed_form
                else _gauss_newton_step(model, found, weights, n, params.method)
            )
            steps += 1
            moved = xi.reshape(n, 6)
            if (
                np.max(np.linalg.norm(moved[:, :3], axis=1) * LEVER_MM + np.linalg.norm(moved[:, 3:], axis=1))
                < params.tolerance_mm
            ):
                break
    return steps


def match_stats(scans, samples, poses, pairs, distance, params: RegisterParams):
    """Per pair and per view: matched share and RMS residual at ``distance``.

    Returns ({pair: (overlap, rms)}, {view: (overlap, rms)}); a view's overlap is the share
    of its samples matched in at least one of its pairs.
    """
    min_cos = float(np.cos(np.deg2rad(params.max_normal_angle_deg)))
    found = _all_matches(scans, samples, poses, pairs, distance, min_cos)
    per_pair: dict[tuple[int, int], list] = {p: [0, 0, 0.0] for p in pairs}
    hit: dict[int, np.ndarray] = {}
    sq: dict[int, list] = {}
    for k, (s, _, m) in enumerate(found):
        r = residuals(m, params.method)
        acc = per_pair[pairs[k // 2]]
        acc[0] += len(m)
        acc[1] += len(samples[s])
        acc[2] += float(np.sum(r * r))
        h = hit.setdefault(s, np.zeros(len(samples[s]), bool))
        h[m.source] = True
        sq.setdefault(s, []).append(r)
    pair_out = {
        p: (a[0] / max(a[1], 1), float(np.sqrt(a[2] / a[0])) if a[0] else float("nan")) for p, a in per_pair.items()
    }
    view_out = {}
    for v, h in hit.items():
        r = np.concatenate(sq[v])
        view_out[v] = (float(h.mean()) if len(h) else 0.0, float(np.sqrt(np.mean(r * r))) if len(r) else float("nan"))
    return pair_out, view_out
