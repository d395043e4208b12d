"""Minimal graph construction (paper section 5, Algorithms 1-3).

Nodes of the full graph are considered in order of geodesic distance from the landmark v; a node
is added only when it reduces the number of matchings of the minimal graph into the full graph
(the paper's modified rule, so a symmetric shape does not force G_M = G_F) without increasing the
localization error. Growth stops when the graph is a unique subgraph, localizes v within
2 epsilon and encloses it, or when every node has been considered.

Two readings where Algorithm 1's print is too strict to ever meet its own stopping rule: the
error may stay equal (once it is 0, no node could be added otherwise), and a node that makes an
otherwise satisfied graph enclose v (Algorithm 3) is accepted without reducing the matchings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .matching import count_matchings


@dataclass(frozen=True)
class MinimalGraph:
    """Result of :func:`minimal_graph`.

    Attributes
    ----------
    nodes : (k,) int
        Indices into the source feature points, in the order they were added.
    n_matchings : int
        Matchings of G_M into G_F (1 means unique; 2 is typically a mirror symmetry).
    localization_error : float
        Algorithm 2's err, absolute units.
    enclosed : bool
        Algorithm 3's answer.
    """

    nodes: np.ndarray
    n_matchings: int
    localization_error: float
    enclosed: bool


def localization_error(coords: np.ndarray, node_fields: np.ndarray, landmark_field: np.ndarray,
                       epsilon: float) -> float:
    """Algorithm 2: how far from v the points with the same coordinates (within epsilon) reach.

    Parameters
    ----------
    coords : (k,) float
        delta(v, g_i).
    node_fields : (k, n) float
        Source distances from each node.
    landmark_field : (n,) float
        Source distances from v.
    epsilon : float

    Returns
    -------
    float
        Largest delta(v, u) over U = {u : |delta(v, g_i) - delta(u, g_i)| < epsilon for all i}.
    """
    U = np.all(np.abs(node_fields - coords[:, None]) < epsilon, axis=0)
    if not np.any(U):
        return 0.0
    return float(landmark_field[U].max())


def is_enclosed(coords: np.ndarray, node_fields: np.ndarray, landmark_field: np.ndarray,
                radius: float) -> bool:
    """Algorithm 3: no point of v's neighbourhood is farther than v from every node.

    Parameters
    ----------
    coords : (k,) float
    node_fields : (k, n) float
    landmark_field : (n,) float
    radius : float
        Size of the neighbourhood N_V.

    Returns
    -------
    bool
    """
    near = landmark_field <= radius
    farther_from_all = np.all(node_fields[:, near] > coords[:, None], axis=0)
    return not bool(np.any(farther_from_all))


def minimal_graph(
    coords: np.ndarray,
    full_weights: np.ndarray,
    tolerance: np.ndarray,
    node_fields: np.ndarray,
    landmark_field: np.ndarray,
    epsilon: float,
    enclose_radius: float,
    count_limit: int = 64,
    budget: int = 200_000,
    orient: np.ndarray | None = None,
) -> MinimalGraph:
    """Algorithm 1 (MinimalGraphConstruction) with the modified uniqueness rule of section 5.

    Parameters
    ----------
    coords : (K,) float
        delta(v, f) for every feature point f of the source.
    full_weights : (K, K) float
        Edge weights of G_F.
    tolerance : (K, K) float
        Edge tolerance for counting matchings.
    node_fields : (K, n) float
        Source distance fields of the feature points.
    landmark_field : (n,) float
        Source distance field of the landmark.
    epsilon : float
    enclose_radius : float
    count_limit, budget : int
        Passed to :func:`count_matchings`.
    orient : (K, K, K) float, optional
        Orientation tensor; with it, mirror matchings are not counted.

    Returns
    -------
    MinimalGraph
    """
    order = np.argsort(coords, kind="stable")
    K = len(order)
    nodes = [int(order[0])]
    n_match = np.inf
    err = np.inf
    enclosed = is_enclosed(coords[nodes], node_fields[nodes], landmark_field, enclose_radius)
    for g in order[1:]:
        cand = [*nodes, int(g)]
        sub = np.ix_(cand, cand)
        o_s = orient[np.ix_(cand, cand, cand)] if orient is not None else None
        c = count_matchings(
            full_weights[sub], full_weights, tolerance[sub], limit=count_limit, budget=budget,
            orient_s=o_s, orient_t=orient,
        )
        e = localization_error(coords[cand], node_fields[cand], landmark_field, epsilon)
        encloses = None
        if c < n_match and e <= err:
            accept = True
        elif not enclosed and c <= n_match and e <= err:
            encloses = is_enclosed(coords[cand], node_fields[cand], landmark_field, enclose_radius)
            accept = encloses
        else:
            accept = False
        if accept:
            nodes, n_match, err = cand, c, e
            enclosed = encloses if encloses is not None else is_enclosed(
                coords[nodes], node_fields[nodes], landmark_field, enclose_radius)
        if n_match == 1 and err < 2 * epsilon and enclosed:
            break
    if K == 1:
        err = localization_error(coords[nodes], node_fields[nodes], landmark_field, epsilon)
        enclosed = is_enclosed(coords[nodes], node_fields[nodes], landmark_field, enclose_radius)
        n_match = 1
    return MinimalGraph(
        nodes=np.array(nodes, dtype=np.int64),
        n_matchings=int(n_match) if np.isfinite(n_match) else count_limit,
        localization_error=float(err),
        enclosed=bool(enclosed),
    )
