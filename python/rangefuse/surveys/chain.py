"""Each fused pair's place in the site frame: from the given poses, or chained by registration
and closed by a pose-graph adjustment (:mod:`~rangefuse.surveys.posegraph`).

Without poses: consecutive fused pairs (in the pairs file's order, skipping pairs left out) are
registered on their fused clouds in their ground frames
(:func:`~rangefuse.surveys.tasks.register_edge`); the chain places every pair relative to the
first one, whose ground frame is the site frame. Where a link of the chain fails, the pairs
either side of it are registered across it (``k`` with ``k + 2``, ``k - 1`` with ``k + 1``).
Pairs that no registration reaches are reported and left out. Then every other two
placed pairs whose footprints overlap (by ``min_overlap`` of the smaller, as the chain places
them) are registered too, and the pose graph of all edges is
adjusted. While an edge's residual after the adjustment exceeds ``max_loop_disagreement_m``
(or :data:`MAX_RESIDUAL_DEG`), the registrations contradict each other, and the worst edge, a
registration onto the wrong place (a chain's drift over a few pairs is millimetres; a wrong
match on repetitive terrain is a feature's size or more), is reported, dropped, and the graph
adjusted again. Each used edge is reported as ``checked`` when it lies on a loop: an edge on no
loop places its pairs without any other registration to confirm it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..geometry import apply_transform, invert_transform
from .pairs import PairSpec
from .posegraph import Adjustment, Edge, adjust, initial_poses
from .tasks import TRUSTED, EdgeOutcome, PairOutcome, register_edge


@dataclass
class Placement:
    """The pairs' poses and how they were found.

    Attributes
    ----------
    t_site_ground : dict of int -> (4, 4) float64
        Each placed pair's ground frame into the site frame.
    method : str
        ``"given"`` or ``"registration"``.
    edges : list of dict
        Each registration: pairs, kind (chain / bridge / loop), fitness, rmse, used, error.
    adjustment : dict
        The pose graph's cost before and after, iterations.
    unplaced : list of int
        Fused pairs that no registration placed.
    """

    t_site_ground: Dict[int, np.ndarray]
    method: str
    edges: List[Dict[str, Any]] = field(default_factory=list)
    adjustment: Dict[str, Any] = field(default_factory=dict)
    unplaced: List[int] = field(default_factory=list)


def footprint(bounds: Sequence[float], t_site_ground: np.ndarray) -> Tuple[float, ...]:
    """The site-frame x-y bounds of a pair whose ground-frame bounds are ``bounds``."""
    x0, y0, x1, y1 = bounds
    corners = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=np.float64)
    c = apply_transform(t_site_ground, corners)[:, :2]
    lo, hi = c.min(axis=0), c.max(axis=0)
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def _overlap(a: Sequence[float], b: Sequence[float]) -> float:
    """Overlap area of two boxes over the smaller's area."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    area = min((a[2] - a[0]) * (a[3] - a[1]), (b[2] - b[0]) * (b[3] - b[1]))
    return float(w * h / area) if area > 0 else 0.0


def _edge(e: EdgeOutcome, size_i: float, size_j: float) -> Edge:
    rmse = max(e.rmse_m, 1e-4)
    half = 0.25 * (size_i + size_j)
    return Edge(e.i, e.j, np.asarray(e.t_i_j), (half / rmse) ** 2, 1.0 / rmse**2)


def _size(o: PairOutcome) -> float:
    x0, y0, x1, y1 = o.bounds or (0, 0, 0, 0)
    return float(np.hypot(x1 - x0, y1 - y0))


def _record(e: EdgeOutcome, kind: str, used: bool, why: str = "") -> Dict[str, Any]:
    return {
        "pairs": [e.i, e.j], "kind": kind, "registered": e.ok, "used": used,
        "fitness": e.fitness, "rmse_m": e.rmse_m, "seconds": e.seconds,
        "error": e.error or why,
    }  # fmt: skip


def place_pairs(
    specs: Sequence[PairSpec],
    outcomes: Sequence[PairOutcome],
    runner: Any,
    *,
    voxel_m: float,
    min_overlap: float,
    max_loop_disagreement_m: float,
) -> Placement:
    """Place every trusted pair (see the module docstring)."""
    fused = [o for o in outcomes if o.status == TRUSTED]
    if not fused:
        return Placement({}, "none")
    if all(s.pose is not None for s in specs):
        poses = {
            o.index: specs[o.index].pose @ invert_transform(np.asarray(o.t_ground_kinect))
            for o in fused
        }
        return Placement(poses, "given")
    by = {o.index: o for o in fused}
    calls = [(a.index, a.path, b.index, b.path, voxel_m) for a, b in zip(fused, fused[1:])]
    chain = runner.map(register_edge, calls, "register-chain")
    records = [_record(e, "chain", e.ok) for e in chain]
    good = [_edge(e, _size(by[e.i]), _size(by[e.j])) for e in chain if e.ok]
    bridges = _bridge_calls(fused, chain, voxel_m)
    for e in runner.map(register_edge, bridges, "register-bridges") if bridges else []:
        records.append(_record(e, "bridge", e.ok))
        if e.ok:
            good.append(_edge(e, _size(by[e.i]), _size(by[e.j])))
    nodes = [o.index for o in fused]
    poses = initial_poses(nodes, good)
    done = {(r["pairs"][0], r["pairs"][1]) for r in records}
    loops = [c for c in _loop_calls(fused, poses, min_overlap, voxel_m) if (c[0], c[2]) not in done]
    for e in runner.map(register_edge, loops, "register-loops") if loops else []:
        records.append(_record(e, "loop", e.ok))
        if e.ok:
            good.append(_edge(e, _size(by[e.i]), _size(by[e.j])))
    adj, good = _consistent(nodes, good, records, max_loop_disagreement_m)
    summary = {} if adj is None else {
        "cost_before": adj.cost_before, "cost_after": adj.cost_after,
        "iterations": adj.iterations, "edge_residual_mm_max": 1000 * max(adj.residual_m or [0]),
        "edge_residual_deg_max": max(adj.residual_deg or [0]),
    }  # fmt: skip
    placed = adj.poses if adj is not None else initial_poses(nodes, good)
    _mark_checked(records, good)
    unplaced = [n for n in nodes if n not in placed]
    return Placement(placed, "registration", records, summary, unplaced)


#: A residual rotation above this after the adjustment is an inconsistent edge, degrees (a
#: chain's drift over a few pairs is hundredths of a degree).
MAX_RESIDUAL_DEG = 2.0


def _consistent(nodes, good, records, limit_m) -> Tuple[Optional[Adjustment], List[Edge]]:
    """Adjust the pose graph; while an edge's residual exceeds ``limit_m`` (or
    :data:`MAX_RESIDUAL_DEG`), the registrations contradict each other: the worst edge is
    dropped (reported, not used) and the graph placed and adjusted again."""
    good = list(good)
    while True:
        poses = initial_poses(nodes, good)
        if len(poses) < 2:
            return None, good
        adj = adjust(poses, good, nodes[0])
        used = [e for e in good if e.i in poses and e.j in poses]
        bad = [
            (m / limit_m + d / MAX_RESIDUAL_DEG, k)
            for k, (m, d) in enumerate(zip(adj.residual_m, adj.residual_deg))
            if m > limit_m or d > MAX_RESIDUAL_DEG
        ]
        if not bad:
            return adj, good
        _, k = max(bad)
        worst = used[k]
        good.remove(worst)
        for r in records:
            if r["pairs"] == [worst.i, worst.j] and r["used"]:
                r["used"] = False
                r["error"] = (
                    f"contradicts the other registrations (residual {1000 * adj.residual_m[k]:.0f}"
                    f" mm, {adj.residual_deg[k]:.1f} deg after the adjustment): not used"
                )


def _mark_checked(records, good) -> None:
    """``checked``: whether a used edge lies on a loop (its pairs stay connected without it),
    so that other registrations confirm it; an unchecked edge places its pairs unverified."""
    pairs = [(e.i, e.j) for e in good]
    for r in records:
        ij = tuple(r["pairs"])
        if not r["used"]:
            r["checked"] = False
            continue
        rest = [p for p in pairs if p != ij]
        reach, todo = {ij[0]}, [ij[0]]
        while todo:
            n = todo.pop()
            for a, b in rest:
                for x, y in ((a, b), (b, a)):
                    if x == n and y not in reach:
                        reach.add(y)
                        todo.append(y)
        r["checked"] = ij[1] in reach


def _bridge_calls(fused, chain, voxel_m) -> List[Tuple]:
    """Registrations across each failed link ``k -> k + 1``: ``k -> k + 2``, ``k - 1 -> k + 1``."""
    calls = []
    for k, e in enumerate(chain):
        if e.ok:
            continue
        for a, b in ((k, k + 2), (k - 1, k + 1)):
            if 0 <= a and b < len(fused):
                call = (fused[a].index, fused[a].path, fused[b].index, fused[b].path, voxel_m)
                if call not in calls:
                    calls.append(call)
    return calls


def _loop_calls(fused, poses, min_overlap, voxel_m) -> List[Tuple]:
    """Registrations of the placed, non-consecutive pairs whose footprints overlap."""
    placed = [o for o in fused if o.index in poses]
    feet = {o.index: footprint(o.bounds, poses[o.index]) for o in placed}
    order = {o.index: k for k, o in enumerate(fused)}
    calls = []
    for a_k, a in enumerate(placed):
        for b in placed[a_k + 1 :]:
            if order[b.index] - order[a.index] <= 1:
                continue
            if _overlap(feet[a.index], feet[b.index]) >= min_overlap:
                calls.append((a.index, a.path, b.index, b.path, voxel_m))
    return calls


__all__ = ["Placement", "footprint", "place_pairs"]
