"""Geodesic distances (paper section 4.1).

The paper uses exact MMP geodesics; we use the heat method (Crane et al. 2013) in the robust form
of potpourri3d's ``MeshHeatMethodDistanceSolver`` (tufted cover, intrinsic mollification and
Delaunay flips): one factorization per mesh. Meshes of up to ``BATCH_VERTICES`` vertices use
:mod:`ltmg_core.heat`, the same fields (to rounding; around an edge of four or more faces, its
cover is glued in the order the faces stand around the edge) solved for a whole batch of sources
at once (5k vertices: 0.15 ms per source in a batch of 40, 0.6 ms alone,
against 1.6 ms with potpourri3d); the others potpourri3d, one source at a time, its batches
shared with the solve helper process. Never an n x n matrix: callers ask for the k fields they
need, (k, n).

Stages that only need a neighbourhood (the descriptor of 4.2) use a Dijkstra search limited to a
radius (:func:`truncated_distances`; the descriptor runs its own compiled copy fused with the
isocurve lengths) on the edge graph augmented with the "across-edge" diagonals of every pair of
adjacent triangles, which cuts the metric error of plain edge Dijkstra roughly in half at no real
cost.
"""

from __future__ import annotations

import itertools

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from .heat import batch_solver
from .mesh import face_areas, half_edges, undirected_keys
from .solve_helper import MIN_SHARED, heat_solver, shared_helper

_solver_keys = itertools.count()
# Meshes up to this size are factored by the solve helper as soon as they are made (the engine
# works on at most 15k vertices, a proxy above that); larger ones only when they are first asked
# for a batch of fields (a solver of a full 100k-vertex scan for a farthest-point sampling never is).
EAGER_HELPER_VERTICES = 50_000
# Meshes up to this size solve their batches of sources at once (ltmg_core/heat.py), in chunks
# of at most this many field values (16 MB each of the solve's arrays). Above it the LU factors
# grow faster than potpourri3d's Cholesky (80k vertices: 445 against 202 MB, factored in 2.1
# against 1.7 s, though 9 against 107 ms per source; 320k: 2.3 GB and 40 s).
BATCH_VERTICES = 50_000
BATCH_ENTRIES = 2_000_000


def _cleaned(d: np.ndarray, v: int) -> np.ndarray:
    """A raw heat-method field made exact at its source and non-negative (in place)."""
    d[v] = 0.0
    return np.maximum(d, 0.0, out=d)


class GeodesicSolver:
    """Heat-method distances on one mesh, prefactored once and reused.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    """

    def __init__(self, V: np.ndarray, F: np.ndarray):
        self.V = V
        self.F = F
        self.n_solves = 0
        self._batch = self._solver = None
        if len(V) <= BATCH_VERTICES:
            self._batch = batch_solver(V, F)
        if self._batch is None:  # potpourri3d, one source at a time (batches shared with the helper)
            # Names this mesh for the solve helper (a forked child starts a helper of its own).
            self._key = next(_solver_keys)
            helper = shared_helper() if len(V) <= EAGER_HELPER_VERTICES else None
            if helper is not None:
                helper.register(self._key, V, F)  # factored there while it is factored here
            self._solver = heat_solver(V, F)

    def __getstate__(self):
        # The factorization is not picklable; it is remade (tens of ms) where the solver lands,
        # so a prepared mesh can be sent to another process.
        return {"V": self.V, "F": self.F, "n_solves": self.n_solves}

    def __setstate__(self, state):
        self.__init__(state["V"], state["F"])
        self.n_solves = state["n_solves"]

    def from_vertex(self, v: int) -> np.ndarray:
        """Distance from one vertex to every vertex, (n,) float."""
        if not 0 <= int(v) < len(self.V):
            raise IndexError(f"vertex {v} does not exist (the mesh has {len(self.V)})")
        if self._batch is not None:
            return self.from_vertices([v])[0]
        self.n_solves += 1
        return _cleaned(np.asarray(self._solver.compute_distance(int(v)), dtype=float), int(v))

    def from_vertices(self, sources) -> np.ndarray:
        """One distance field per source vertex.

        Parameters
        ----------
        sources : (k,) int

        Returns
        -------
        (k, n) float
        """
        sources = np.asarray(sources, dtype=np.int64).reshape(-1)
        if np.any((sources < 0) | (sources >= len(self.V))):
            raise IndexError(f"a source vertex does not exist (the mesh has {len(self.V)})")
        if self._batch is not None:
            return self._batched(sources)
        helper = shared_helper() if len(sources) >= MIN_SHARED else None
        if helper is None:
            raw = [self._solver.compute_distance(int(v)) for v in sources]
        else:  # shared with the helper process (ltmg_core/solve_helper.py): the same fields
            raw = helper.share(self._key, self.V, self.F, sources,
                               lambda v: self._solver.compute_distance(v))
        out = np.empty((len(sources), len(self.V)))
        for i, (v, d) in enumerate(zip(sources, raw, strict=True)):
            out[i] = _cleaned(np.asarray(d, dtype=float), int(v))
        self.n_solves += len(sources)
        return out

    def _batched(self, sources: np.ndarray) -> np.ndarray:
        out = np.empty((len(sources), len(self.V)))
        step = max(1, BATCH_ENTRIES // max(len(self.V), 1))
        for start in range(0, len(sources), step):
            chunk = sources[start:start + step]
            out[start:start + len(chunk)] = self._batch.from_vertices(chunk)
        for i, v in enumerate(sources):
            _cleaned(out[i], int(v))
        self.n_solves += len(sources)
        return out

    def from_set(self, sources) -> np.ndarray:
        """Distance to the nearest of several source vertices, (n,) float."""
        self.n_solves += 1
        if self._batch is not None:
            d = self._batch.from_set(sources)
        else:
            d = np.asarray(self._solver.compute_distance_multisource(list(map(int, sources))), dtype=float)
        d[np.asarray(sources, dtype=np.int64)] = 0.0
        return np.maximum(d, 0.0)

    def from_point(self, face: int, bary) -> np.ndarray:
        """Distance from a surface point (face, barycentric coordinates), (n,) float.

        Blends the three corner fields barycentrically (error O(h^2 / d) away from the point) and
        uses straight-line distance on the point's own triangle corners, where the blend is worst.
        """
        corners = self.F[int(face)]
        fields = self.from_vertices(corners)
        bary = np.asarray(bary, dtype=float)
        d = bary @ fields
        p = bary @ self.V[corners]
        d[corners] = np.linalg.norm(self.V[corners] - p, axis=1)
        return d


def interpolate_at(fields: np.ndarray, F: np.ndarray, faces, bary) -> np.ndarray:
    """Evaluate per-vertex fields at surface points by barycentric interpolation.

    Parameters
    ----------
    fields : (k, n) float or (n,) float
    F : (m, 3) int
    faces : (p,) int
    bary : (p, 3) float

    Returns
    -------
    (k, p) float, or (p,) for a single field
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1)
    bary = np.asarray(bary, dtype=float).reshape(-1, 3)
    corners = F[faces]
    if fields.ndim == 1:
        return np.einsum("pc,pc->p", fields[corners], bary)
    return np.einsum("kpc,pc->kp", fields[:, corners], bary)


def augmented_edge_graph(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """Edge graph plus unfolded across-edge diagonals, as a symmetric weighted CSR matrix.

    For two triangles (i, j, k) and (j, i, l) sharing the edge (i, j), the segment k-l of the
    unfolded quad is added with its planar length when it crosses the edge (convex quad).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    (n, n) sparse float
    """
    n = len(V)
    he = half_edges(F)
    opp = np.concatenate([F[:, 2], F[:, 0], F[:, 1]])
    key, _ = undirected_keys(he)
    order = np.argsort(key, kind="stable")  # 1-D: several times faster than a lexsort of the pairs
    key_s = key[order]
    pair = np.flatnonzero(key_s[1:] == key_s[:-1])
    a, b = order[pair], order[pair + 1]
    i, j = he[a, 0], he[a, 1]
    k, l = opp[a], opp[b]
    rows = [he[:, 0]]
    cols = [he[:, 1]]
    w = [np.linalg.norm(V[he[:, 0]] - V[he[:, 1]], axis=1)]
    # Unfold: edge i->j on the x axis, k above, l below.
    e = V[j] - V[i]
    le = np.linalg.norm(e, axis=1)
    ok = le > 0
    ex = e / np.maximum(le, 1e-300)[:, None]

    def planar(p):
        rel = V[p] - V[i]
        x = np.einsum("ij,ij->i", rel, ex)
        y = np.linalg.norm(rel - x[:, None] * ex, axis=1)
        return x, y

    xk, yk = planar(k)
    xl, yl = planar(l)
    # The segment k-l crosses the line y=0 at x = xk + (xl - xk) * yk / (yk + yl).
    denom = yk + yl
    xc = xk + (xl - xk) * yk / np.maximum(denom, 1e-300)
    convex = ok & (denom > 0) & (xc > 0) & (xc < le) & (k != l)
    dkl = np.hypot(xk - xl, yk + yl)
    rows.append(k[convex])
    cols.append(l[convex])
    w.append(dkl[convex])
    r = np.concatenate(rows + cols)
    c = np.concatenate(cols + rows)
    ww = np.concatenate(w + w)
    # A pair can appear twice (each half-edge, or an edge that is also a diagonal): keep the
    # shortest. Sorted by (row, column), the unique pairs are the CSR entries in order.
    keys = r.astype(np.int64) * n + c
    if len(keys) == 0:
        return sp.csr_matrix((n, n))
    order = np.argsort(keys, kind="stable")
    keys_s = keys[order]
    starts = np.flatnonzero(np.r_[True, keys_s[1:] != keys_s[:-1]])
    weights = np.minimum.reduceat(ww[order], starts)
    rows_u, cols_u = keys_s[starts] // n, keys_s[starts] % n
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows_u, minlength=n))])
    return sp.csr_matrix((weights, cols_u, indptr), shape=(n, n))


def truncated_distances(graph: sp.csr_matrix, sources, radius: float) -> np.ndarray:
    """Graph distances from each source, ``inf`` beyond ``radius``.

    Parameters
    ----------
    graph : (n, n) sparse float
        From :func:`augmented_edge_graph`.
    sources : (k,) int
    radius : float

    Returns
    -------
    (k, n) float
        Callers keep k small (chunks) so that memory stays O(k n).
    """
    # The graph is stored symmetric, so the (faster) directed search gives the same distances.
    return csgraph.dijkstra(graph, directed=True, indices=np.asarray(sources), limit=radius)


def sqrt_area(V: np.ndarray, F: np.ndarray) -> float:
    """Square root of the total surface area: the unit of every length parameter."""
    return float(np.sqrt(face_areas(V, F).sum()))
