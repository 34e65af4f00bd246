"""The closed-form parameter steps W, M, S of the alternation (docs/segmentation_model.rst), from
the sufficient statistics the core sums."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Tuple

import numpy as np

__all__ = ["Params", "bias_step", "class_terms", "floor_cov", "initial_params", "parameter_step"]


@dataclass
class Params:
    means: np.ndarray  # (K, C)
    covs: np.ndarray  # (K, C, C)
    weights: np.ndarray  # (K,)


def class_terms(p: Params, diagonal: bool) -> Dict[str, Any]:
    """The per-class terms the core reads: precisions, means, log normalisers."""
    k, c = p.means.shape
    prec = np.empty((k, c, c))
    logdet = np.empty(k)
    for i in range(k):
        if diagonal:
            var = np.diag(p.covs[i])
            prec[i] = np.diag(1.0 / var)
            logdet[i] = float(np.sum(np.log(2 * np.pi * var)))
        else:
            prec[i] = np.linalg.inv(p.covs[i])
            prec[i] = 0.5 * (prec[i] + prec[i].T)
            logdet[i] = float(np.linalg.slogdet(2 * np.pi * p.covs[i])[1])
    return {
        "diagonal": bool(diagonal),
        "precision": prec.ravel(),
        "means": p.means.ravel().astype(np.float64),
        "log_norm": 0.5 * logdet - np.log(p.weights),
    }


def parameter_step(
    stats: np.ndarray,
    p: Params,
    biased: np.ndarray,
    diagonal: bool,
    floors: np.ndarray,
    tied: bool,
) -> Params:
    """W, M, S from the sufficient statistics (the exact block minimisers; tied covariances
    and uniform weights when ``tied``)."""
    k, c = p.means.shape
    cc = c * c
    n = stats[:, 0]
    ngb, ngb2 = stats[:, 1], stats[:, 2]
    fa = stats[:, 3 : 3 + cc].reshape(k, c, c)  # [i, d, c] = sum v f_d a_c
    ff = stats[:, 3 + cc :].reshape(k, c, c)
    total = float(n.sum())
    alive = n > 1e-6 * max(total, 1.0)
    # W: weights (uniform while tied); a class without pixels keeps a vanishing weight.
    if tied:
        weights = np.full(k, 1.0 / k)
    else:
        weights = np.maximum(n / max(total, 1e-300), 1e-10)
        weights /= weights.sum()
    # S_w[i, c, d] = sum v W_cd, W = Gb2 (both biased), Gb (one), 1 (none).
    bb = biased[:, None] & biased[None, :]
    one = biased[:, None] ^ biased[None, :]
    sw = np.where(bb, ngb2[:, None, None], np.where(one, ngb[:, None, None], n[:, None, None]))
    means = p.means.copy()
    scatter = np.zeros((k, c, c))
    for i in range(k):
        if not alive[i]:
            continue
        if diagonal:
            means[i] = np.diagonal(fa[i]) / np.diagonal(sw[i])
        else:
            s = np.linalg.inv(p.covs[i])
            rhs = np.diagonal(s @ fa[i])
            means[i] = np.linalg.solve(s * sw[i], rhs)
        mu = means[i]
        m1 = fa[i] * mu[None, :]  # [d, c] = mu_c sum v f_d a_c
        scatter[i] = ff[i] - m1 - m1.T + np.outer(mu, mu) * sw[i]
    if diagonal:
        scatter = scatter * np.eye(c)[None]
    covs = p.covs.copy()
    if tied:
        shared = scatter[alive].sum(axis=0) / max(float(n[alive].sum()), 1e-300)
        shared = floor_cov(shared, floors)
        covs[:] = shared
    else:
        for i in range(k):
            if alive[i]:
                covs[i] = floor_cov(scatter[i] / n[i], floors)
    return Params(means, covs, weights)


def floor_cov(cov: np.ndarray, floors: np.ndarray) -> np.ndarray:
    """The covariance with its eigenvalues (its diagonal, if diagonal) floored: the exact
    minimiser of the Gaussian term over covariances whose eigenvalues are >= the floor."""
    cov = 0.5 * (cov + cov.T)
    if np.count_nonzero(cov - np.diag(np.diagonal(cov))) == 0:
        return np.diag(np.maximum(np.diagonal(cov), floors))
    # Floor in the whitened coordinates of the per-channel floors.
    sc = np.sqrt(floors)
    w, u = np.linalg.eigh(cov / np.outer(sc, sc))
    return (u * np.maximum(w, 1.0)) @ u.T * np.outer(sc, sc)


def initial_params(
    stats: np.ndarray,
    c: int,
    k: int,
    biased: np.ndarray,
    floors: np.ndarray,
    diagonal: bool,
    tied: bool = True,
) -> Params:
    """Theta from the statistics of the hard labels: the closed-form steps (tied covariances
    and uniform weights when ``tied``)."""
    # Means first with unit precision (diagonal form), then the covariances around them.
    start = Params(np.zeros((k, c)), np.repeat(np.diag(floors)[None], k, axis=0),
                    np.full(k, 1.0 / k))  # fmt: skip
    diag_first = parameter_step(stats, start, biased, True, floors, tied=tied)
    if diagonal:
        return diag_first
    return parameter_step(stats, diag_first, biased, False, floors, tied=tied)


def bias_step(
    num: np.ndarray, den: np.ndarray, blur: Any, block_count: np.ndarray, n_inc: int
) -> Tuple[np.ndarray, float]:
    """B: ``b = G*num / G*den`` on the window's block grid, clipped, and its gauge.

    ``num``, ``den`` are the bias step's terms averaged over the blocks (from the core);
    ``blur`` is the window's Gaussian on the block grid; ``block_count`` the included pixels
    per block. Returns the bias on the block grid, scaled to mean 1 over the included pixels,
    and the scale ``s`` it was divided by (``b mu`` is invariant under ``b -> b / s,
    mu -> s mu`` on the biased channels: the caller multiplies the means by ``s``)."""
    gn = blur(num)
    gd = blur(den)
    ok = gd > 1e-12 * max(float(gd.max()), 1e-30)
    bs = np.where(ok, gn / np.where(ok, gd, 1.0), 1.0).astype(np.float32)
    # The per-window objective is a convex quadratic in b: clipping is exact.
    np.clip(bs, 0.05, 20.0, out=bs)
    s = float(np.sum(bs.astype(np.float64) * block_count)) / n_inc
    bs /= np.float32(s)
    return bs, s
