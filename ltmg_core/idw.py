"""Geodesic coordinates corrected by inverse-distance weighting (paper 6.3, Eqs. 5 and 6a).

Given matched nodes g_i <-> g^_i, the target distances from g^_i are rescaled so that they agree
with the source at the other matched nodes:

    delta_I(v, g^_i) = delta(v, g^_i) * sum_j w_j(v) r_ij / sum_j w_j(v),
    w_j(v) = delta(v, g^_j) ** -p_i,   r_ij = delta(g_i, g_j) / delta(g^_i, g^_j),  r_ii = 1.

At v = g^_j the corrected distance equals the source's delta(g_i, g_j), which is the property the
paper states for Eq. (5); near g^_i itself the local metric is kept (r_ii = 1). The garbled print
of Eq. (5) weights the source distances directly; we weight their ratio to the target's so that
the interpolant is a distance field everywhere, not only at the nodes.

The power p_i of each node is fitted so that the distribution of the corrected distances matches
that of the source's distances from g_i (Eq. 6a). The paper compares sorted distance vectors
and so assumes both meshes have the same vertices; ours are meshed independently, so we compare
area-weighted quantile functions (the 1D Wasserstein-2 distance between the two distributions).
"""

from __future__ import annotations

import numpy as np


def quantile_function(values: np.ndarray, weights: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """Weighted quantiles of each row.

    Parameters
    ----------
    values : (k, n) float
    weights : (n,) float
        Non-negative (vertex areas).
    levels : (q,) float
        In (0, 1).

    Returns
    -------
    (k, q) float
    """
    values = np.atleast_2d(values)
    order = _sort_order(values)
    sorted_vals = np.take_along_axis(values, order, axis=1)
    w = weights[order]
    cw = np.cumsum(w, axis=1)
    cw = (cw - 0.5 * w) / cw[:, -1:]
    return np.stack([np.interp(levels, cw[r], sorted_vals[r]) for r in range(len(values))])


def _sort_order(values: np.ndarray) -> np.ndarray:
    """Each row's ascending order, (k, n) int.

    Non-negative floats sort as their bit patterns do as integers, and numpy sorts integers
    (values only) 2.5x faster than it argsorts floats; so the column index is packed into the low
    bits of each pattern and the packed keys are sorted. Values that agree in all but those low
    bits (to 2^-39 relative for 5k columns) keep their column order: the order is then not
    exactly ascending there, which moves a quantile by as much. (The power fits of
    :func:`fit_idw`, eight sorts per matching screened, spent a third of their time in argsort.)
    """
    n = values.shape[1]
    if n == 0 or not np.all(values >= 0):  # also refuses NaN
        return np.argsort(values, axis=1)
    low = np.int64((1 << int(n - 1).bit_length()) - 1)
    keys = np.ascontiguousarray(values, dtype=np.float64).view(np.int64) & ~low
    keys |= np.arange(n, dtype=np.int64)
    keys.sort(axis=1)
    return keys & low


def quantile_levels(n_quantiles: int) -> np.ndarray:
    """Evenly spaced levels in (0, 1), (n_quantiles,)."""
    return (np.arange(n_quantiles) + 0.5) / n_quantiles


def node_ratios(Ws: np.ndarray, Wt: np.ndarray) -> np.ndarray:
    """r_ij = delta(g_i, g_j) / delta(g^_i, g^_j) with r_ii = 1, (k, k)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        R = np.where(Wt > 0, Ws / Wt, 1.0)
    np.fill_diagonal(R, 1.0)
    return R


def idw_fields(fields_t: np.ndarray, R: np.ndarray, powers: np.ndarray, floor: float) -> np.ndarray:
    """Corrected distance fields (Eq. 5).

    Parameters
    ----------
    fields_t : (k, n) float
        Target distances from each matched node g^_i.
    R : (k, k) float
        From :func:`node_ratios`.
    powers : (k,) float
        p_i of each field.
    floor : float
        Distances below this are clamped when weighting (a node's own vertex).

    Returns
    -------
    (k, n) float
    """
    k = len(fields_t)
    out = np.empty_like(fields_t)
    logd = np.log(np.maximum(fields_t, floor))
    for p in np.unique(powers):
        rows = np.flatnonzero(powers == p)
        out[rows] = fields_t[rows] * _scale(logd, R[rows], p)
    if k == 1:
        out[:] = fields_t
    return out


def _scale(logd: np.ndarray, R_rows: np.ndarray, p: float) -> np.ndarray:
    """sum_j w_j r_ij / sum_j w_j for the given rows of R, (rows, n)."""
    # Weights d^-p computed in log space and shifted per vertex so large p does not overflow.
    a = -p * logd
    a = a - a.max(axis=0, keepdims=True)
    W = np.exp(a)
    return (R_rows @ W) / W.sum(axis=0, keepdims=True)


def fit_idw(
    fields_t: np.ndarray,
    area_t: np.ndarray,
    Ws: np.ndarray,
    Wt: np.ndarray,
    source_quantiles: np.ndarray,
    powers: tuple[float, ...],
    levels: np.ndarray,
    floor: float,
    fit_vertices: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Fit the power of each node and return the corrected fields (Eq. 6a).

    Parameters
    ----------
    fields_t : (k, n) float
        Target distances from the matched nodes.
    area_t : (n,) float
        Target vertex areas.
    Ws : (k, k) float
        Source distances between the matched nodes.
    Wt : (k, k) float
        Target distances between the matched nodes.
    source_quantiles : (k, q) float
        Quantile functions of the source distance fields of the same nodes.
    powers : tuple of float
        Candidate p values.
    levels : (q,) float
    floor : float
    fit_vertices : (s,) int, optional
        Vertices on which the quantile functions are compared (an even random subset estimates
        them as well as all vertices do, at a fraction of the cost); all by default.

    Returns
    -------
    corrected : (k, n) float
    best_powers : (k,) float
    """
    k = len(fields_t)
    if k < 2:
        return fields_t.copy(), np.zeros(k)
    R = node_ratios(Ws, Wt)
    if fit_vertices is not None:
        fields_fit, area_fit = fields_t[:, fit_vertices], area_t[fit_vertices]
    else:
        fields_fit, area_fit = fields_t, area_t
    logd = np.log(np.maximum(fields_fit, floor))
    best_err = np.full(k, np.inf)
    best_p = np.zeros(k)
    for p in powers:
        q = quantile_function(fields_fit * _scale(logd, R, p), area_fit, levels)
        err = np.sqrt(np.mean((q - source_quantiles) ** 2, axis=1))
        better = err < best_err
        best_err[better] = err[better]
        best_p[better] = p
    return idw_fields(fields_t, R, best_p, floor), best_p
