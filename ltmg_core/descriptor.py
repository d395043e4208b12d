"""The intrinsic wave descriptor and the convexity it yields (paper section 4.2).

For a vertex x, 16 geodesic isocurves at radii r_i = i * dr; the length l_i of each, measured as the
perimeter of the polygon where the isocurve crosses the triangle edges (distances interpolated
linearly on each triangle), normalized by 2 pi r_i: D_x = (l_1 / 2 pi r_1, ..., l_16 / 2 pi r_16).
Convexity gamma(x) = 1 / ||D_x|| (Eq. 1): 1/4 on a plane, larger on tips.

The radius is relative to sqrt(area), so the descriptor does not depend on units. Meshes larger
than ``Params.descriptor_max_samples`` are described at an even subset of vertices (one per voxel
of a grid) and every other vertex takes the value of its nearest sample, so the cost stays flat
as the resolution grows while the descriptor's support stays the same.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from .geodesics import augmented_edge_graph, truncated_distances


def isocurve_lengths(P: np.ndarray, d: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Length of the level sets {d = r} of a piecewise-linear field on triangles.

    Parameters
    ----------
    P : (t, 3, 3) float
        Corner positions of t triangles.
    d : (t, 3) float
        Field value at each corner.
    radii : (k,) float
        Evenly spaced, ``radii[i] = (i + 1) * radii[0]``.

    Returns
    -------
    (k,) float
        Total length of each level set.
    """
    E2 = _opposite_edge_sq(P)
    return _binned_isocurve_lengths(d, E2, np.zeros(len(d), dtype=np.int64), 1, radii)[0]


def _opposite_edge_sq(P: np.ndarray) -> np.ndarray:
    """Squared length of the edge opposite each corner, (t, 3)."""
    return np.stack(
        [
            np.sum((P[:, 1] - P[:, 2]) ** 2, axis=1),
            np.sum((P[:, 2] - P[:, 0]) ** 2, axis=1),
            np.sum((P[:, 0] - P[:, 1]) ** 2, axis=1),
        ],
        axis=1,
    )


def _binned_isocurve_lengths(d, E2, group, n_groups, radii):
    """Level-set lengths of several fields at once; triangle t belongs to field ``group[t]``.

    ``E2[t, c]`` is the squared length of the edge opposite corner c. The segment of a level set
    in a triangle is alpha * a - beta * b with a, b the edges leaving the lowest corner, so its
    length needs only the three edge lengths. Only the (triangle, radius) pairs where the radius
    falls inside the triangle's value range are evaluated, about three per triangle.
    """
    k = len(radii)
    dr = radii[0]
    # Sort each triangle's three values with a compare-swap network, carrying along the length of
    # the edge opposite each corner. Then edge lo-hi is opposite mid, lo-mid opposite hi, and
    # mid-hi opposite lo.
    d0, d1, d2 = d[:, 0], d[:, 1], d[:, 2]
    e0, e1, e2 = E2[:, 0], E2[:, 1], E2[:, 2]
    swap = d0 > d1
    d0, d1, e0, e1 = np.where(swap, d1, d0), np.where(swap, d0, d1), np.where(swap, e1, e0), np.where(swap, e0, e1)
    swap = d1 > d2
    d1, d2, e1, e2 = np.where(swap, d2, d1), np.where(swap, d1, d2), np.where(swap, e2, e1), np.where(swap, e1, e2)
    swap = d0 > d1
    d0, d1, e0, e1 = np.where(swap, d1, d0), np.where(swap, d0, d1), np.where(swap, e1, e0), np.where(swap, e0, e1)
    e_lh, e_lm, e_mh = e1, e2, e0
    dot = 0.5 * (e_lh + e_lm - e_mh)
    # radius index i (0-based) has value (i + 1) dr; keep lo <= (i + 1) dr < hi.
    first = np.maximum(np.ceil(d0 / dr).astype(np.int64) - 1, 0)
    last = np.minimum(np.ceil(d2 / dr).astype(np.int64) - 2, k - 1)
    count = np.maximum(last - first + 1, 0)
    tri = np.repeat(np.arange(len(d)), count)
    offset = np.arange(len(tri)) - np.repeat(np.cumsum(count) - count, count)
    ri = first[tri] + offset
    r = (ri + 1) * dr
    lo, mid, hi = d0[tri], d1[tri], d2[tri]
    t_long = (r - lo) / np.maximum(hi - lo, 1e-300)
    lower = r < mid
    t_a = (r - lo) / np.maximum(mid - lo, 1e-300)
    t_b = (r - mid) / np.maximum(hi - mid, 1e-300)
    alpha = np.where(lower, t_long, t_long - t_b)
    beta = np.where(lower, t_a, 1.0 - t_b)
    seg2 = alpha**2 * e_lh[tri] + beta**2 * e_lm[tri] - 2.0 * alpha * beta * dot[tri]
    seg = np.sqrt(np.maximum(seg2, 0.0))
    valid = (r >= lo) & (r < hi)
    flat = group[tri] * k + ri
    return np.bincount(flat[valid], weights=seg[valid], minlength=n_groups * k).reshape(n_groups, k)


def grid_samples(V: np.ndarray, n_max: int) -> np.ndarray:
    """About ``n_max`` vertices spread evenly in space (one per occupied voxel).

    Parameters
    ----------
    V : (n, 3) float
    n_max : int

    Returns
    -------
    (s,) int
        Sorted vertex indices; all vertices when n <= n_max.
    """
    n = len(V)
    if n <= n_max:
        return np.arange(n)
    lo, hi = V.min(axis=0), V.max(axis=0)
    extent = np.maximum(hi - lo, 1e-12)
    # Occupied voxels scale like (extent / cell)^2 for a surface; bisect on the cell size.
    cell_lo, cell_hi = 1e-6 * extent.max(), extent.max()
    best = None
    for _ in range(40):
        cell = np.sqrt(cell_lo * cell_hi)
        keys = np.floor((V - lo) / cell).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        if len(first) > n_max:
            cell_lo = cell
        else:
            cell_hi = cell
            best = first
        if best is not None and len(best) >= 0.9 * n_max:
            break
    if best is None:
        best = first
    return np.sort(best)


def wave_descriptor(
    V: np.ndarray,
    F: np.ndarray,
    radius: float,
    n_isocurves: int = 16,
    samples: np.ndarray | None = None,
    chunk: int = 64,
    graph: sp.csr_matrix | None = None,
) -> np.ndarray:
    """Intrinsic wave descriptor at the given vertices (section 4.2).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    radius : float
        Radius of the outermost isocurve (absolute units).
    n_isocurves : int
    samples : (s,) int, optional
        Vertices to describe; all by default.
    chunk : int
        Sources per truncated Dijkstra call (memory O(chunk * n)).
    graph : sparse, optional
        A precomputed :func:`augmented_edge_graph`.

    Returns
    -------
    (s, n_isocurves) float
    """
    if samples is None:
        samples = np.arange(len(V))
    if graph is None:
        graph = augmented_edge_graph(V, F)
    radii = radius * np.arange(1, n_isocurves + 1) / n_isocurves
    m = len(F)
    inc = sp.csr_matrix(
        (np.ones(3 * m, dtype=bool), (F.ravel(), np.repeat(np.arange(m), 3))), shape=(len(V), m)
    )
    # Corners just outside the ball are needed for the outermost isocurve; a few long slivers
    # beyond this margin only shorten that last curve slightly.
    edge_typical = float(np.median(graph.data)) if graph.nnz else 0.0
    limit = radius + 3.0 * edge_typical
    E2 = _opposite_edge_sq(V[F])
    out = np.empty((len(samples), n_isocurves))
    for start in range(0, len(samples), chunk):
        src = samples[start : start + chunk]
        D = truncated_distances(graph, src, limit)
        near = sp.csr_matrix(radius >= D)
        touched = (near.astype(np.int32) @ inc.astype(np.int32)).tocoo()
        row, face = touched.row, touched.col
        corners = F[face]
        dc = D[row[:, None], corners]
        dc = np.where(np.isfinite(dc), dc, 2.0 * limit)
        out[start : start + len(src)] = _binned_isocurve_lengths(dc, E2[face], row, len(src), radii)
    return out / (2.0 * np.pi * radii)[None, :]


def convexity(D: np.ndarray) -> np.ndarray:
    """gamma = 1 / ||D|| (Eq. 1).

    Parameters
    ----------
    D : (s, k) float

    Returns
    -------
    (s,) float
    """
    return 1.0 / np.maximum(np.linalg.norm(D, axis=1), 1e-12)


def spread_to_vertices(graph: sp.csr_matrix, samples: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Give every vertex the value of its nearest sample (graph distance).

    Parameters
    ----------
    graph : (n, n) sparse float
    samples : (s,) int
    values : (s, ...) float

    Returns
    -------
    (n, ...) float
    """
    n = graph.shape[0]
    if len(samples) == n:
        return values
    _, _, nearest = csgraph.dijkstra(
        graph, directed=False, indices=samples, min_only=True, return_predecessors=True
    )
    index = np.full(n, -1, dtype=np.int64)
    index[samples] = np.arange(len(samples))
    owner = index[np.where(nearest >= 0, nearest, samples[0])]
    return values[owner]


def vertex_convexity(
    V: np.ndarray, F: np.ndarray, radius: float, n_isocurves: int = 16, max_samples: int = 6000
) -> tuple[np.ndarray, np.ndarray]:
    """Convexity and descriptor at every vertex (sampled on large meshes, see module docstring).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    radius : float
    n_isocurves : int
    max_samples : int

    Returns
    -------
    gamma : (n,) float
    D : (n, n_isocurves) float
    """
    graph = augmented_edge_graph(V, F)
    samples = grid_samples(V, max_samples)
    D = wave_descriptor(V, F, radius, n_isocurves, samples=samples, graph=graph)
    D = spread_to_vertices(graph, samples, D)
    return convexity(D), D
