"""The pairs' poses without given ones: chained by registration, then a pose-graph adjustment.

Each registered overlap gives a measured relative pose ``Z_ij = t_gi_gj`` (pair j's ground frame
into pair i's). The poses ``T_i = t_site_gi`` (the site frame is the first placed pair's ground
frame) minimise

    sum over edges of  e_ij^T W_ij e_ij,    e_ij = log(Z_ij^-1 T_i^-1 T_j)

(``log``: the rotation vector and the translation of the residual motion), by Gauss-Newton on
right perturbations ``T_i <- T_i exp(d_i)``, the first pose held. ``W_ij`` weighs a residual
translation by ``1 / rmse^2`` and a residual rotation by ``(L / rmse)^2``, ``L`` the overlap's
half-size (a rotation by ``a`` moves the overlap's points by about ``a * L``). On a chain the
optimum is the chain itself (zero residuals); loop-closing edges spread a chain's drift.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Dict, List, Sequence, Tuple

import numpy as np

from ..errors import RangefuseError


@dataclass(frozen=True)
class Edge:
    """A measured relative pose ``t_i_j`` (4x4) between pairs ``i`` and ``j`` and its weights
    (``w_rot``: per rad^2, ``w_trans``: per m^2)."""

    i: int
    j: int
    t_i_j: np.ndarray
    w_rot: float
    w_trans: float


def _hat(w: np.ndarray) -> np.ndarray:
    k = np.zeros(w.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return k


def exp6(d: np.ndarray) -> np.ndarray:
    """(K, 6) rotation vectors + translations -> (K, 4, 4) rigid transforms (Rodrigues)."""
    w, t = d[:, :3], d[:, 3:]
    th = np.linalg.norm(w, axis=1)[:, None, None]
    k = _hat(w)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(th > 1e-12, np.sin(th) / th, 1.0 - th**2 / 6)
        b = np.where(th > 1e-12, (1 - np.cos(th)) / th**2, 0.5 - th**2 / 24)
    out = np.zeros((len(d), 4, 4))
    out[:, :3, :3] = np.eye(3) + a * k + b * (k @ k)
    out[:, :3, 3] = t
    out[:, 3, 3] = 1.0
    return out


def log6(t: np.ndarray) -> np.ndarray:
    """(K, 4, 4) rigid transforms -> (K, 6): rotation vectors and translations."""
    r = t[:, :3, :3]
    cos = np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    th = np.arccos(cos)
    v = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(th > 1e-9, th / (2 * np.sin(th)), 0.5)
    return np.concatenate([v * s[:, None], t[:, :3, 3]], axis=1)


def _inv(t: np.ndarray) -> np.ndarray:
    out = np.zeros_like(t)
    rt = np.swapaxes(t[:, :3, :3], 1, 2)
    out[:, :3, :3] = rt
    out[:, :3, 3] = -np.einsum("kij,kj->ki", rt, t[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def _residuals(ti: np.ndarray, tj: np.ndarray, zinv: np.ndarray) -> np.ndarray:
    return log6(zinv @ _inv(ti) @ tj)


def initial_poses(nodes: Sequence[int], edges: Sequence[Edge]) -> Dict[int, np.ndarray]:
    """Poses of the nodes reachable from ``nodes[0]`` by composing edges breadth-first (edges
    in their given order first: the chain of consecutive pairs before any other)."""
    adj: Dict[int, List[Tuple[int, np.ndarray]]] = {n: [] for n in nodes}
    for e in edges:
        adj[e.i].append((e.j, e.t_i_j))
        adj[e.j].append((e.i, _inv(e.t_i_j[None])[0]))
    poses = {nodes[0]: np.eye(4)}
    todo = deque([nodes[0]])
    while todo:
        n = todo.popleft()
        for m, t in adj[n]:
            if m not in poses:
                poses[m] = poses[n] @ t
                todo.append(m)
    return poses


@dataclass
class Adjustment:
    """What :func:`adjust` did: the poses, the weighted squared error before and after, the
    iterations, and each edge's residual (translation in metres, rotation in degrees)."""

    poses: Dict[int, np.ndarray]
    cost_before: float
    cost_after: float
    iterations: int
    residual_m: List[float]
    residual_deg: List[float]


def _cost(poses, edges, idx, zinv, w) -> Tuple[float, np.ndarray]:
    ti = np.stack([poses[e.i] for e in edges])
    tj = np.stack([poses[e.j] for e in edges])
    r = _residuals(ti, tj, zinv)
    return float((r**2 * w).sum()), r


def adjust(
    poses: Dict[int, np.ndarray], edges: Sequence[Edge], root: int, *, max_iterations: int = 30
) -> Adjustment:
    """Gauss-Newton over the poses (see the module docstring); ``root`` is held.

    Raises
    ------
    RangefuseError
        The normal equations are singular (a pose no edge constrains).
    """
    edges = [e for e in edges if e.i in poses and e.j in poses]
    free = sorted(n for n in poses if n != root)
    col = {n: k for k, n in enumerate(free)}
    poses = {n: t.copy() for n, t in poses.items()}
    if not edges or not free:
        return Adjustment(poses, 0.0, 0.0, 0, [], [])
    zinv = _inv(np.stack([e.t_i_j for e in edges]))
    w = np.array([[e.w_rot] * 3 + [e.w_trans] * 3 for e in edges])
    before, r = _cost(poses, edges, col, zinv, w)
    cost = before
    it = 0
    for it in range(1, max_iterations + 1):
        delta = _step(poses, edges, col, zinv, w, r)
        trial = dict(poses)
        for n, k in col.items():
            trial[n] = poses[n] @ exp6(delta[6 * k : 6 * k + 6][None])[0]
        new, r_new = _cost(trial, edges, col, zinv, w)
        if new > cost * (1 + 1e-12) + 1e-300:
            break
        poses, cost, r = trial, new, r_new
        if np.abs(delta).max() < 1e-12:
            break
    return Adjustment(
        poses, before, cost, it, [float(np.linalg.norm(v[3:])) for v in r],
        [float(np.degrees(np.linalg.norm(v[:3]))) for v in r],
    )  # fmt: skip


def _step(poses, edges, col, zinv, w, r) -> np.ndarray:
    """One Gauss-Newton step: Jacobians by central differences of each edge's residual."""
    ti = np.stack([poses[e.i] for e in edges])
    tj = np.stack([poses[e.j] for e in edges])
    eps = 1e-7
    n = 6 * len(col)
    rows, cols, vals = [], [], []
    for side, base in (("i", ti), ("j", tj)):
        for a in range(6):
            d = np.zeros((len(edges), 6))
            d[:, a] = eps
            plus = base @ exp6(d)
            minus = base @ exp6(-d)
            if side == "i":
                jac = (_residuals(plus, tj, zinv) - _residuals(minus, tj, zinv)) / (2 * eps)
            else:
                jac = (_residuals(ti, plus, zinv) - _residuals(ti, minus, zinv)) / (2 * eps)
            for k, e in enumerate(edges):
                node = e.i if side == "i" else e.j
                if node in col:
                    for b in range(6):
                        rows.append(6 * k + b)
                        cols.append(6 * col[node] + a)
                        vals.append(jac[k, b])
    m = 6 * len(edges)
    return _solve(np.array(rows), np.array(cols), np.array(vals), m, n, w.ravel(), r.ravel())


def _solve(rows, cols, vals, m, n, w, r) -> np.ndarray:
    """Solve ``J^T W J d = -J^T W r`` for J given as coordinates; sparse for large graphs."""
    if n <= 3000:
        jac = np.zeros((m, n))
        np.add.at(jac, (rows, cols), vals)
        h = jac.T @ (jac * w[:, None])
        g = jac.T @ (w * r)
        try:
            return np.linalg.solve(h, -g)
        except np.linalg.LinAlgError:
            raise RangefuseError(
                "the pose graph is singular: a pose no overlap constrains"
            ) from None
    from scipy.sparse import coo_matrix, diags
    from scipy.sparse.linalg import spsolve

    jac = coo_matrix((vals, (rows, cols)), shape=(m, n)).tocsr()
    h = (jac.T @ diags(w) @ jac).tocsc()
    return np.asarray(spsolve(h, -(jac.T @ (w * r))))


__all__ = ["Adjustment", "Edge", "adjust", "exp6", "initial_poses", "log6"]
