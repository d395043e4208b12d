"""Feature points: clusters of high convexity and one representative each (paper section 4.2).

1. X_gamma: the top ``alpha`` fraction of vertices by convexity gamma.
2. Clusters: take the most prominent unlabeled vertex x~, grow a cluster from it through mesh
   adjacency, accepting vertices of X_gamma with |gamma(x~) - gamma(x)| < gamma'; repeat until every
   vertex of X_gamma is labeled.
3. Representative: the paper prefers, in each cluster, the vertex "whose average geodesic distance
   ... is maximal, in preference to center points". Read literally (average distance to the other
   cluster vertices) that is a point of the cluster's rim, which moves with the threshold; we take
   the cluster vertex of largest average geodesic distance to the whole surface (the classic
   extremity measure), which is the tip of the limb the cluster sits on and is stable across poses.

gamma' is relative: ``gamma_tolerance * (max(gamma) - threshold)``, so it does not depend on how
sharp the shape's sharpest tip is. A cluster grown from the rim of an earlier, more convex one is
the shoulder of the same tip and joins it. Clusters smaller than ``min_cluster_area * area``, or
whose seed stands less than ``min_prominence`` above the median convexity, are noise and are
dropped.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class FeatureClusters:
    """Result of :func:`feature_clusters`.

    Attributes
    ----------
    labels : (n,) int
        Cluster of each vertex, -1 outside X_gamma or in a dropped cluster.
    seeds : (c,) int
        The most prominent vertex of each kept cluster.
    threshold : float
        Smallest gamma in X_gamma.
    """

    labels: np.ndarray
    seeds: np.ndarray
    threshold: float


def feature_clusters(
    gamma: np.ndarray,
    adjacency: sp.csr_matrix,
    vertex_area: np.ndarray,
    alpha: float = 0.3,
    gamma_tolerance: float = 0.5,
    min_cluster_area: float = 0.002,
    min_prominence: float = 0.0,
) -> FeatureClusters:
    """Group the most convex vertices into clusters (section 4.2).

    Parameters
    ----------
    gamma : (n,) float
        Convexity per vertex.
    adjacency : (n, n) sparse bool
    vertex_area : (n,) float
    alpha : float
        Fraction of vertices kept in X_gamma.
    gamma_tolerance : float
        gamma' as a fraction of the range of gamma in X_gamma.
    min_cluster_area : float
        Smallest cluster kept, as a fraction of the total area.
    min_prominence : float
        Smallest height of a cluster's seed above the median convexity of the mesh. gamma is 1/4
        on a plane whatever the units, so this is an absolute measure of sharpness: on a sphere
        every vertex is within noise of the median and no feature point survives (the paper's
        limitation of 7.5, reported instead of answered with noise).

    Returns
    -------
    FeatureClusters
    """
    n = len(gamma)
    k = max(1, round(alpha * n))
    order = np.argsort(-gamma, kind="stable")
    in_x = np.zeros(n, dtype=bool)
    in_x[order[:k]] = True
    threshold = float(gamma[order[k - 1]])
    tol = gamma_tolerance * max(float(gamma[order[0]]) - threshold, 1e-12)
    labels = np.full(n, -1, dtype=np.int64)
    indptr, indices = adjacency.indptr, adjacency.indices
    total_area = float(vertex_area.sum())
    seeds: list[int] = []
    cluster_area: list[float] = []
    for seed in order[:k]:
        if labels[seed] != -1:
            continue
        members = [int(seed)]
        labels[seed] = -3  # being grown
        queue = deque([int(seed)])
        g0 = gamma[seed]
        touching: set[int] = set()
        while queue:
            v = queue.popleft()
            for u in indices[indptr[v] : indptr[v + 1]]:
                lu = labels[u]
                if lu == -1 and in_x[u] and abs(g0 - gamma[u]) < tol:
                    labels[u] = -3
                    members.append(int(u))
                    queue.append(int(u))
                elif lu >= 0:
                    touching.add(int(lu))
        members_arr = np.array(members)
        a = float(vertex_area[members_arr].sum())
        if touching:
            # A cluster grown from the rim of an earlier, more convex cluster is the shoulder of
            # the same tip, not a tip of its own: it joins the earliest cluster it touches.
            target = min(touching)
            labels[members_arr] = target
            cluster_area[target] += a
            continue
        labels[members_arr] = len(seeds)
        seeds.append(int(seed))
        cluster_area.append(a)
    baseline = float(np.median(gamma))
    prominent = (gamma[np.array(seeds, dtype=np.int64)] - baseline >= min_prominence) if seeds else np.zeros(0, bool)
    big = np.array(cluster_area) >= min_cluster_area * total_area
    keep = prominent & big if seeds else np.zeros(0, bool)
    remap = np.full(len(seeds), -1, dtype=np.int64)
    remap[keep] = np.arange(int(keep.sum()))
    labels = np.where(labels >= 0, remap[np.maximum(labels, 0)], -1)
    return FeatureClusters(
        labels=labels, seeds=np.array(seeds, dtype=np.int64)[keep], threshold=threshold
    )


def representatives(labels: np.ndarray, n_clusters: int, extremity: np.ndarray) -> np.ndarray:
    """The vertex of largest ``extremity`` in each cluster.

    Parameters
    ----------
    labels : (n,) int
        From :class:`FeatureClusters`.
    n_clusters : int
    extremity : (n,) float
        Average geodesic distance to the surface (see :func:`average_geodesic_distance`).

    Returns
    -------
    (n_clusters,) int
    """
    reps = np.empty(n_clusters, dtype=np.int64)
    for c in range(n_clusters):
        members = np.flatnonzero(labels == c)
        reps[c] = members[np.argmax(extremity[members])]
    return reps


def farthest_point_sampling(solver, k: int, start: int = 0, return_fields: bool = False, prefix=None):
    """k vertices spread by geodesic farthest-point sampling.

    Parameters
    ----------
    solver : GeodesicSolver
    k : int
    start : int
        First vertex.
    return_fields : bool
        Also return the distance field of each chosen vertex (the sampling computes them anyway).
    prefix : tuple of ((j,) int, (j, n) float), optional
        The first j vertices of this same sampling and their fields (j <= k), made earlier: the
        sampling goes on from them instead of starting again (the first vertices of a longer
        sampling are those of a shorter one).

    Returns
    -------
    (k,) int
    fields : (k, n) float
        Only with ``return_fields``.
    """
    if prefix is not None and len(prefix[0]):
        chosen = [int(v) for v in prefix[0][:k]]
        fields = list(prefix[1][:k])
        dmin = np.min(prefix[1][:k], axis=0)
    else:
        chosen = [int(start)]
        fields = [solver.from_vertex(start)]
        dmin = fields[0]
    for _ in range(len(chosen), k):
        nxt = int(np.argmax(dmin))
        chosen.append(nxt)
        fields.append(solver.from_vertex(nxt))
        dmin = np.minimum(dmin, fields[-1])
    chosen = np.array(chosen, dtype=np.int64)
    return (chosen, np.array(fields)) if return_fields else chosen


def average_geodesic_distance(solver, vertex_area: np.ndarray, n_samples: int = 24) -> np.ndarray:
    """Area-weighted average geodesic distance to the surface, estimated from spread samples.

    Parameters
    ----------
    solver : GeodesicSolver
    vertex_area : (n,) float
    n_samples : int

    Returns
    -------
    (n,) float
    """
    # Start far from an arbitrary vertex so the result does not depend on vertex order.
    start = int(np.argmax(solver.from_vertex(0)))
    _, fields = farthest_point_sampling(solver, n_samples, start, return_fields=True)
    # Weight each sample by the area of its Voronoi cell so dense regions do not dominate.
    owner = np.argmin(fields, axis=0)
    w = np.bincount(owner, weights=vertex_area, minlength=n_samples)
    return (w @ fields) / w.sum()
