"""The intrinsic wave descriptor and the convexity it yields (paper section 4.2).

For a vertex x, 16 geodesic isocurves at radii r_i = i * dr; the length l_i of each, measured as the
perimeter of the polygon where the isocurve crosses the triangle edges (distances interpolated
linearly on each triangle), normalized by 2 pi r_i: D_x = (l_1 / 2 pi r_1, ..., l_16 / 2 pi r_16).
Convexity gamma(x) = 1 / ||D_x|| (Eq. 1): 1/4 on a plane, larger on tips.

The radius is relative to sqrt(area), so the descriptor does not depend on units. Meshes larger
than ``Params.descriptor_max_samples`` are described at an even subset of vertices (one per voxel
of a grid) and every other vertex takes the value of its nearest sample, so the cost stays flat
as the resolution grows while the descriptor's support stays the same.

The work per sample (a Dijkstra search bounded by the radius, then the level sets of every
triangle in the ball) is one numba-compiled loop: the vectorized form, a dense (64, n) distance
block per chunk and a dozen temporaries per (triangle, radius) pair, took twice as long. It is
compiled on first use and cached on disk.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numba import get_num_threads, njit, prange
from scipy.sparse import csgraph

from .geodesics import augmented_edge_graph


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
    out = np.zeros(len(radii))
    _add_isocurves(np.ascontiguousarray(d, dtype=float), _opposite_edge_sq(P), float(radii[0]), out)
    return out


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


@njit(cache=True, inline="always")
def _add_face_isocurves(d0, d1, d2, e0, e1, e2, dr, out):
    """Add one triangle's segments of the level sets r_i = (i + 1) dr to ``out``.

    ``e_c`` is the squared length of the edge opposite corner c. The segment of a level set in a
    triangle is alpha * a - beta * b with a, b the edges leaving the lowest corner, so its length
    needs only the three edge lengths.
    """
    # Sort the three values, carrying along the edge opposite each corner. Then edge lo-hi is
    # opposite mid, lo-mid opposite hi, and mid-hi opposite lo.
    if d0 > d1:
        d0, d1, e0, e1 = d1, d0, e1, e0
    if d1 > d2:
        d1, d2, e1, e2 = d2, d1, e2, e1
    if d0 > d1:
        d0, d1, e0, e1 = d1, d0, e1, e0
    e_lh, e_lm, e_mh = e1, e2, e0
    dot = 0.5 * (e_lh + e_lm - e_mh)
    k = out.shape[0]
    # radius index i (0-based) has value (i + 1) dr; keep lo <= (i + 1) dr < hi.
    first = max(int(np.ceil(d0 / dr)) - 1, 0)
    last = min(int(np.ceil(d2 / dr)) - 2, k - 1)
    for i in range(first, last + 1):
        r = (i + 1) * dr
        if r < d0 or r >= d2:
            continue
        t_long = (r - d0) / max(d2 - d0, 1e-300)
        if r < d1:
            alpha = t_long
            beta = (r - d0) / max(d1 - d0, 1e-300)
        else:
            t_b = (r - d1) / max(d2 - d1, 1e-300)
            alpha = t_long - t_b
            beta = 1.0 - t_b
        seg2 = alpha * alpha * e_lh + beta * beta * e_lm - 2.0 * alpha * beta * dot
        out[i] += np.sqrt(max(seg2, 0.0))


@njit(cache=True)
def _add_isocurves(d, E2, dr, out):
    for t in range(len(d)):
        _add_face_isocurves(d[t, 0], d[t, 1], d[t, 2], E2[t, 0], E2[t, 1], E2[t, 2], dr, out)


# A 4-ary heap: half as deep as a binary one, and its four children share a cache line; the
# Dijkstra searches of the descriptor take 28% less time (TOSCA cat1, 1000 samples). It is
# indexed (each vertex's place kept, its key lowered in place), so a vertex is in it at most
# once; with the search's early stop (below), the descriptor takes 3-14% less time again on six
# TOSCA and Sumner meshes (1000 samples, the best of three), the same lengths to the bit.
HEAP_ARITY = 4


@njit(cache=True, parallel=True)
def _wave_lengths(indptr, indices, weights, face_ptr, face_of, F, E2, reach, samples, radius, limit, dr, k,
                  n_chunks):
    """Isocurve lengths around each sample, (s, k).

    Per sample: a Dijkstra search on the (augmented edge) graph up to ``limit``, then every
    triangle with a corner within ``radius`` adds its level-set segments; corners beyond the
    search count as ``2 limit``. The search stops early once every corner of those triangles
    is settled: a corner is at most ``reach`` (its longest edge) beyond one within the radius.
    The samples are shared out in ``n_chunks`` (one per thread), each with its own work arrays;
    every sample's lengths are computed alone, so the result does not depend on how many
    threads there are.
    """
    n = len(indptr) - 1
    out = np.zeros((len(samples), k))
    for chunk in prange(n_chunks):
        dist = np.full(n, np.inf)
        reached = np.empty(n, dtype=np.int64)
        face_seen = np.full(len(F), -1, dtype=np.int64)
        heap_d = np.empty(n)
        heap_v = np.empty(n, dtype=np.int64)
        where = np.empty(n, dtype=np.int64)
        for si in range(chunk * len(samples) // n_chunks, (chunk + 1) * len(samples) // n_chunks):
            _sample_lengths(indptr, indices, weights, face_ptr, face_of, F, E2, reach, samples[si], si, radius,
                            limit, dr, dist, reached, face_seen, heap_d, heap_v, where, out[si])
    return out


@njit(cache=True)
def _sample_lengths(indptr, indices, weights, face_ptr, face_of, F, E2, reach, s, si, radius, limit, dr,
                    dist, reached, face_seen, heap_d, heap_v, where, row):
    """One sample of :func:`_wave_lengths` (``dist`` all inf on entry and on return; ``where``
    the index in the heap of each vertex there)."""
    n_reached = 0
    dist[s] = 0.0
    reached[n_reached] = s
    n_reached += 1
    heap_d[0] = 0.0
    heap_v[0] = s
    where[s] = 0
    size = 1
    # Every corner of a triangle with a corner u within the radius is within dist[u] + reach[u]:
    # once the search passes the largest of those, the rest of it changes no corner used below.
    settle_to = min(radius, limit)
    while size > 0:
        du = heap_d[0]
        if du > settle_to:
            break
        u = heap_v[0]
        if du <= radius:
            settle_to = min(max(settle_to, du + reach[u]), limit)
        size -= 1
        if size > 0:  # pop: move the last item down from the root
            hd, hv = heap_d[size], heap_v[size]
            i = 0
            while True:
                c = HEAP_ARITY * i + 1
                if c >= size:
                    break
                cd = heap_d[c]
                for cc in range(c + 1, min(c + HEAP_ARITY, size)):
                    if heap_d[cc] < cd:
                        c, cd = cc, heap_d[cc]
                if cd >= hd:
                    break
                heap_d[i], heap_v[i] = cd, heap_v[c]
                where[heap_v[c]] = i
                i = c
            heap_d[i], heap_v[i] = hd, hv
            where[hv] = i
        for e in range(indptr[u], indptr[u + 1]):
            v = indices[e]
            dv = du + weights[e]
            if dv <= limit and dv < dist[v]:  # never true of a settled vertex (weights >= 0)
                if dist[v] == np.inf:  # a new vertex at the end of the heap, else its key lowered
                    reached[n_reached] = v
                    n_reached += 1
                    i = size
                    size += 1
                else:
                    i = where[v]
                dist[v] = dv
                while i > 0:  # sift up
                    parent = (i - 1) // HEAP_ARITY
                    if heap_d[parent] <= dv:
                        break
                    heap_d[i], heap_v[i] = heap_d[parent], heap_v[parent]
                    where[heap_v[i]] = i
                    i = parent
                heap_d[i], heap_v[i] = dv, v
                where[v] = i
    for j in range(n_reached):
        u = reached[j]
        if dist[u] > radius:
            continue
        for q in range(face_ptr[u], face_ptr[u + 1]):
            f = face_of[q]
            if face_seen[f] == si:
                continue
            face_seen[f] = si
            a, b, c = F[f, 0], F[f, 1], F[f, 2]
            da = dist[a] if dist[a] < np.inf else 2.0 * limit
            db = dist[b] if dist[b] < np.inf else 2.0 * limit
            dc = dist[c] if dist[c] < np.inf else 2.0 * limit
            _add_face_isocurves(da, db, dc, E2[f, 0], E2[f, 1], E2[f, 2], dr, row)
    for j in range(n_reached):
        dist[reached[j]] = np.inf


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
        cells = np.floor((V - lo) / cell).astype(np.int64)
        # One integer per voxel (a 1-D unique is ~10x faster than np.unique(axis=0)).
        dims = cells.max(axis=0) + 1
        keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
        _, first = np.unique(keys, return_index=True)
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
    graph: sp.csr_matrix | None = None,
    threads: int | None = None,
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
    graph : sparse, optional
        A precomputed :func:`augmented_edge_graph`.
    threads : int, optional
        Threads sharing the samples (default: numba's thread count). The result is the same
        with any number.

    Returns
    -------
    (s, n_isocurves) float
    """
    if samples is None:
        samples = np.arange(len(V))
    if graph is None:
        graph = augmented_edge_graph(V, F)
    graph = graph.tocsr()
    radii = radius * np.arange(1, n_isocurves + 1) / n_isocurves
    F = np.ascontiguousarray(F, dtype=np.int64)
    order = np.argsort(F.ravel(), kind="stable")
    face_of = order // 3
    face_ptr = np.concatenate([[0], np.cumsum(np.bincount(F.ravel(), minlength=len(V)))])
    # Corners just outside the ball are needed for the outermost isocurve; a few long slivers
    # beyond this margin only shorten that last curve slightly.
    edge_typical = float(np.median(graph.data)) if graph.nnz else 0.0
    limit = radius + 3.0 * edge_typical
    E2 = _opposite_edge_sq(V[F])
    out = _wave_lengths(
        graph.indptr.astype(np.int64), graph.indices.astype(np.int64), graph.data.astype(float), face_ptr,
        face_of.astype(np.int64), F, E2, _longest_edge(np.sqrt(E2), F, len(V)), np.asarray(samples, dtype=np.int64),
        float(radius), limit,
        float(radii[0]), n_isocurves, max(1, min(threads or get_num_threads(), len(samples))),
    )
    return out / (2.0 * np.pi * radii)[None, :]


def _longest_edge(lengths: np.ndarray, F: np.ndarray, n: int) -> np.ndarray:
    """Length of the longest triangle edge at each vertex, (n,); ``lengths`` (m, 3) is the
    length of the edge opposite each corner."""
    out = np.zeros(n)
    for c in range(3):
        np.maximum.at(out, F[:, c], np.maximum(lengths[:, (c + 1) % 3], lengths[:, (c + 2) % 3]))
    return out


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
    V: np.ndarray, F: np.ndarray, radius: float, n_isocurves: int = 16, max_samples: int = 6000,
    threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Convexity and descriptor at every vertex (sampled on large meshes, see module docstring).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    radius : float
    n_isocurves : int
    max_samples : int
    threads : int, optional
        As :func:`wave_descriptor`.

    Returns
    -------
    gamma : (n,) float
    D : (n, n_isocurves) float
    """
    graph = augmented_edge_graph(V, F)
    samples = grid_samples(V, max_samples)
    D = wave_descriptor(V, F, radius, n_isocurves, samples=samples, graph=graph, threads=threads)
    D = spread_to_vertices(graph, samples, D)
    return convexity(D), D
