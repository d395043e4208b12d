"""Ullmann-style partial subgraph matching with edge-weight tolerance (paper 6.2, Appendix A).

The source graph (a minimal graph, complete) is matched into the target's full graph, whose
missing edges (longer than l_max) are ``inf``. As in Ullmann's algorithm the search keeps, for
every source node, the set of target nodes it may still map to (the rows of M); M^0 comes from
the degree rule of Appendix A. A depth-first tree search assigns one source node at a time, and
after each assignment refines M (Ullmann's refinement, here forward checking): a target node b
stays possible for source node j only if the edge (i, j) and the edge (a, b) agree within the
tolerance. The next node assigned is the one with the fewest possibilities left (fail first).
Partial matching (Appendix A's weakened injection property): a source node may stay unmatched,
at most ``max_unmatched`` of them.

Each complete leaf is scored and the search is a branch-and-bound on

    score = sum over matched edges of (dw / tol)^2 / (n (n - 1) / 2)
            + sum over matched nodes of node_cost[i, b] / n
            + orientation_penalty * sum over matched nodes of the share of their oriented triples
              (with nodes matched before them) whose turning sense disagrees / n
            + unmatched_penalty * (unmatched nodes) / n

Every term only grows along a branch, so a branch stops as soon as its score plus a lower bound
of what its undecided nodes will add reaches the ``keep``-th best leaf: each undecided node adds
at least the cheaper of staying unmatched and its cheapest remaining target given the nodes
matched so far (node cost plus edges to them, kept up to date along the branch). Measured: the
dogs' searches (11 feature points) went from 20,000 expansions (the budget) to 8,000-11,000, and
they now end with the true best matchings. Both searches (:func:`match_graphs` and
:func:`count_matchings`) are compiled (numba): 0.22-0.26 s -> 0.012 s on those dogs, the same
matchings.
"""

from __future__ import annotations

import logging
from collections import namedtuple
from dataclasses import dataclass

import numpy as np
from numba import njit

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Matching:
    """One (partial) matching of source nodes to target nodes.

    Attributes
    ----------
    assignment : (n,) int
        Target node of each source node, -1 when unmatched.
    score : float
        Lower is better (see module docstring).
    n_matched : int
    """

    assignment: np.ndarray
    score: float
    n_matched: int

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(source nodes, target nodes) of the matched pairs."""
        s = np.flatnonzero(self.assignment >= 0)
        return s, self.assignment[s]


class _Search:
    """The arrays of one search: pair compatibility and costs, the initial domains M^0."""

    def __init__(self, Ws, Wt, tol, max_unmatched, node_cost, orient_s, orient_t, unmatched_penalty):
        Ws = np.asarray(Ws, float)
        Wt = np.asarray(Wt, float)
        tol = np.asarray(tol, float)
        self.n, self.m = n, m = len(Ws), len(Wt)
        self.max_unmatched = int(max_unmatched)
        # rel[i, a, j, b] = |Ws[i, j] - Wt[a, b]| / tol[i, j]; compatible when <= 1.
        with np.errstate(invalid="ignore"):
            rel = np.abs(Ws[:, None, :, None] - Wt[None, :, None, :]) / np.maximum(tol, 1e-300)[:, None, :, None]
        rel = np.where(np.isfinite(rel), rel, np.inf)
        self.compat = rel <= 1.0
        for i in range(n):
            self.compat[i, :, i, :] = False  # one target per source node
        for a in range(m):
            self.compat[:, a, :, a] = False  # injective
        norm_e = n * (n - 1) / 2.0 if n > 1 else 1.0
        self.edge_cost = np.where(self.compat, rel**2, 0.0) / norm_e
        self.node_cost = (np.asarray(node_cost, float) / n) if node_cost is not None else np.zeros((n, m))
        # Appendix A's M^0: a target node needs as many edges as the source node, less the ones
        # partial matching may leave out.
        deg_t = np.isfinite(Wt).sum(axis=1) - 1
        domain = np.broadcast_to(deg_t >= (n - 1) - self.max_unmatched, (n, m)).copy()
        domain &= np.isfinite(self.node_cost)
        self.domain0 = domain
        self.orient_s, self.orient_t = orient_s, orient_t
        self.unmatched_cost = unmatched_penalty / n if n else 0.0


def match_graphs(
    Ws: np.ndarray,
    Wt: np.ndarray,
    tol: np.ndarray,
    *,
    max_unmatched: int = 0,
    node_cost: np.ndarray | None = None,
    orient_s: np.ndarray | None = None,
    orient_t: np.ndarray | None = None,
    orientation_penalty: float = 2.0,
    unmatched_penalty: float = 1.2,
    keep: int = 8,
    budget: int = 20_000,
) -> list[Matching]:
    """Best matchings of a complete weighted source graph into a weighted target graph.

    Parameters
    ----------
    Ws : (n, n) float
        Source edge weights (geodesic distances).
    Wt : (m, m) float
        Target edge weights, ``inf`` where there is no edge.
    tol : (n, n) float
        Allowed |Ws - Wt| per source edge.
    max_unmatched : int
        Partial matching: how many source nodes may stay unmatched.
    node_cost : (n, m) float, optional
        Added per matched pair (node-label dissimilarity); ``inf`` forbids the pair.
    orient_s, orient_t : (n, n, n) and (m, m, m) float, optional
        Signed turning sense of triples (apex first), 0 where unreliable.
    orientation_penalty : float
        ``inf`` makes orientation a hard constraint.
    unmatched_penalty : float
        Cost of leaving a node unmatched (a matched node costs about 0.4 in edge terms).
    keep : int
        How many of the best distinct matchings to return.
    budget : int
        Tree nodes expanded before the search stops with what it has.

    Returns
    -------
    list of Matching
        Lowest score first; empty when nothing fits.
    """
    s = _Search(Ws, Wt, tol, max_unmatched, node_cost, orient_s, orient_t, unmatched_penalty)
    if s.n == 0 or s.m == 0 or keep <= 0:
        return []
    oriented = s.orient_s is not None
    state = _SearchState(
        compat=np.ascontiguousarray(s.compat), edge_cost=np.ascontiguousarray(s.edge_cost),
        orient_s=np.ascontiguousarray(s.orient_s if oriented else np.zeros((0, 0, 0)), dtype=float),
        orient_t=np.ascontiguousarray(s.orient_t if oriented else np.zeros((0, 0, 0)), dtype=float),
        oriented=oriented, orientation_penalty=float(orientation_penalty), unmatched_cost=float(s.unmatched_cost),
        max_unmatched=s.max_unmatched, budget=int(budget), expansions=np.zeros(1, dtype=np.int64),
        best_score=np.full(keep, np.inf), best_assign=np.full((keep, s.n), -1, dtype=np.int64),
        best_matched=np.zeros(keep, dtype=np.int64), n_best=np.zeros(1, dtype=np.int64),
    )
    _descend(state, np.full(s.n, -1, dtype=np.int64), np.zeros(s.n, dtype=np.bool_), s.domain0.copy(), 0.0, 0, 0,
             s.node_cost.copy())
    log.debug("matching %d into %d nodes: %d expansions (budget %d)%s", s.n, s.m, state.expansions[0], budget,
              ", stopped by the budget" if state.expansions[0] >= budget else "")
    return [Matching(assignment=state.best_assign[j].copy(), score=float(state.best_score[j]),
                     n_matched=int(state.best_matched[j]))
            for j in range(int(state.n_best[0])) if state.best_matched[j] > 0]


def count_matchings(
    Ws: np.ndarray,
    Wt: np.ndarray,
    tol: np.ndarray,
    limit: int = 64,
    budget: int = 20_000,
    orient_s: np.ndarray | None = None,
    orient_t: np.ndarray | None = None,
) -> int:
    """Number of complete matchings within tolerance (countMatching of Algorithm 1), capped.

    With orientation tensors, matchings that reverse the turning sense of most reliable triples
    are not counted (a mirror image is then not an ambiguity).

    Returns
    -------
    int
    """
    s = _Search(Ws, Wt, tol, 0, None, orient_s, orient_t, 0.0)
    if s.n == 0:
        return 0
    oriented = s.orient_s is not None
    state = _CountState(
        compat=np.ascontiguousarray(s.compat),
        orient_s=np.ascontiguousarray(s.orient_s if oriented else np.zeros((0, 0, 0)), dtype=float),
        orient_t=np.ascontiguousarray(s.orient_t if oriented else np.zeros((0, 0, 0)), dtype=float),
        oriented=oriented, budget=int(budget), count_limit=int(limit), expansions=np.zeros(1, dtype=np.int64),
        count=np.zeros(1, dtype=np.int64),
    )
    _count(state, np.full(s.n, -1, dtype=np.int64), np.zeros(s.n, dtype=np.bool_), s.domain0.copy())
    return int(min(state.count[0], limit))


_SearchState = namedtuple("_SearchState", [
    "compat", "edge_cost", "orient_s", "orient_t", "oriented", "orientation_penalty", "unmatched_cost",
    "max_unmatched", "budget", "expansions", "best_score", "best_assign", "best_matched", "n_best"])
_CountState = namedtuple("_CountState", [
    "compat", "orient_s", "orient_t", "oriented", "budget", "count_limit", "expansions", "count"])


@njit(cache=True)
def _offer(st, n_matched, score, assign):
    """Keep the ``keep`` best distinct leaves, lowest score first (ties: the earlier found)."""
    n_best = st.n_best[0]
    for j in range(n_best):
        if np.array_equal(st.best_assign[j], assign):
            return
    keep = len(st.best_score)
    pos = n_best
    while pos > 0 and st.best_score[pos - 1] > score:
        pos -= 1
    if pos >= keep:
        return
    last = min(n_best, keep - 1)
    for j in range(last, pos, -1):
        st.best_score[j] = st.best_score[j - 1]
        st.best_assign[j] = st.best_assign[j - 1]
        st.best_matched[j] = st.best_matched[j - 1]
    st.best_score[pos] = score
    st.best_assign[pos] = assign
    st.best_matched[pos] = n_matched
    st.n_best[0] = min(n_best + 1, keep)


@njit(cache=True)
def _disagreement(st, i, assign, cand):
    """Share of the reliable oriented triples (i, j, k), j < k matched, whose turning sense a
    pair (i, a) reverses, for each candidate a; None-like (-1 everywhere) when there are none."""
    out = np.full(len(cand), -1.0)
    if not st.oriented:
        return out
    matched = np.flatnonzero(assign >= 0)
    if len(matched) < 2:
        return out
    count = np.zeros(len(cand))
    reliable = 0
    for p in range(len(matched)):
        for q in range(p + 1, len(matched)):
            o_s = st.orient_s[i, matched[p], matched[q]]
            if o_s == 0:
                continue
            reliable += 1
            tp, tq = assign[matched[p]], assign[matched[q]]
            for c in range(len(cand)):
                if np.sign(st.orient_t[cand[c], tp, tq]) * np.sign(o_s) < 0:
                    count[c] += 1.0
    if reliable == 0:
        return out
    return count / reliable


@njit(cache=True)
def _descend(st, assign, decided, domain, score, n_matched, n_unmatched, cost_to_matched):
    """Depth-first branch and bound. ``cost_to_matched[i, a]``: what matching source node i to
    target node a would add (its node cost and its edges to the nodes matched so far)."""
    if st.expansions[0] >= st.budget:
        return
    st.expansions[0] += 1
    n, m = domain.shape
    undecided = np.flatnonzero(~decided)
    if len(undecided) == 0:
        _offer(st, n_matched, score, assign)
        return
    # Nodes with no possibility left must stay unmatched. Bound: each undecided node adds at
    # least the cheaper of staying unmatched and its cheapest pair given the nodes matched so
    # far (edges to nodes matched later and orientation only add).
    forced_unmatched = 0
    bound = 0.0
    for u in undecided:
        cheapest = np.inf
        for a in range(m):
            if domain[u, a] and cost_to_matched[u, a] < cheapest:
                cheapest = cost_to_matched[u, a]
        if not np.any(domain[u]):
            forced_unmatched += 1
        bound += min(cheapest, st.unmatched_cost)
    if n_unmatched + forced_unmatched > st.max_unmatched:
        return
    worst = st.best_score[-1] if st.n_best[0] >= len(st.best_score) else np.inf
    if score + bound >= worst:
        return
    # Fail first: the undecided node with the fewest possibilities.
    i = -1
    fewest = m + 1
    for u in undecided:
        size = np.count_nonzero(domain[u])
        if size < fewest:
            fewest, i = size, u
    cand = np.flatnonzero(domain[i])
    incr = cost_to_matched[i, cand].copy()
    frac = _disagreement(st, i, assign, cand)
    if len(frac) and frac[0] >= 0:
        if np.isinf(st.orientation_penalty):
            keep = frac <= 0.5
            cand, incr = cand[keep], incr[keep]
        else:
            incr += st.orientation_penalty * frac / n
    order = np.argsort(incr, kind="mergesort")
    decided[i] = True
    for o in order:
        a = cand[o]
        assign[i] = a
        refined = domain & st.compat[i, a]
        refined[i] = False
        refined[i, a] = True
        _descend(st, assign, decided, refined, score + incr[o], n_matched + 1, n_unmatched,
                 cost_to_matched + st.edge_cost[:, :, i, a])
        assign[i] = -1
        if st.expansions[0] >= st.budget:
            break
    if n_unmatched < st.max_unmatched and st.expansions[0] < st.budget:
        d = domain.copy()
        d[i] = False
        _descend(st, assign, decided, d, score + st.unmatched_cost, n_matched, n_unmatched + 1, cost_to_matched)
    decided[i] = False


@njit(cache=True)
def _count(st, assign, decided, domain):
    """Depth-first count of complete matchings (countMatching of Algorithm 1), mirror ones left out."""
    if st.expansions[0] >= st.budget or st.count[0] >= st.count_limit:
        return
    st.expansions[0] += 1
    undecided = np.flatnonzero(~decided)
    if len(undecided) == 0:
        st.count[0] += 1
        return
    i = -1
    fewest = domain.shape[1] + 1
    for u in undecided:
        size = np.count_nonzero(domain[u])
        if size == 0:
            return
        if size < fewest:
            fewest, i = size, u
    cand = np.flatnonzero(domain[i])
    frac = _disagreement(st, i, assign, cand)
    if len(frac) and frac[0] >= 0:
        cand = cand[frac <= 0.5]
    decided[i] = True
    for a in cand:
        assign[i] = a
        refined = domain & st.compat[i, a]
        refined[i] = False
        refined[i, a] = True
        _count(st, assign, decided, refined)
        assign[i] = -1
        if st.count[0] >= st.count_limit or st.expansions[0] >= st.budget:
            break
    decided[i] = False
