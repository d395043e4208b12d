"""Ullmann-style partial graph matching (6.2, Appendix A) on graphs with known answers."""

import numpy as np
import pytest

from ltmg_core.matching import count_matchings, match_graphs


def complete(points):
    P = np.asarray(points, float)
    return np.linalg.norm(P[:, None] - P[None], axis=2)


# An irregular planar "shape": five points with distinct pairwise distances.
PTS = np.array([[0, 0], [4, 0], [1, 3], [5, 4], [2.5, 6.5]], float)


def test_a_permuted_copy_is_matched_exactly():
    Ws = complete(PTS)
    perm = np.array([3, 0, 4, 1, 2])          # target node perm[i] is source node i
    inv = np.argsort(perm)
    Wt = complete(PTS[inv])                    # target node j is source node inv[j]
    tol = 0.1 * Ws + 0.05
    best = match_graphs(Ws, Wt, tol)[0]
    np.testing.assert_array_equal(inv[best.assignment], np.arange(5))
    assert best.n_matched == 5 and best.score < 1e-9


def test_partial_matching_tolerates_a_missing_and_a_spurious_node():
    Ws = complete(PTS)
    # The target lacks source node 4 and has an extra point far from everything.
    tgt = np.vstack([PTS[[2, 0, 3, 1]], [[20.0, 20.0]]])
    Wt = complete(tgt) * 1.05                  # and is stretched by 5%
    tol = 0.15 * Ws + 0.05
    best = match_graphs(Ws, Wt, tol, max_unmatched=1)[0]
    np.testing.assert_array_equal(best.assignment, [1, 3, 0, 2, -1])
    assert match_graphs(Ws, Wt, tol, max_unmatched=0) == []


def test_edges_beyond_l_max_are_absent_and_the_degree_rule_prunes():
    Ws = complete(PTS[:3])
    Wt = complete(PTS)
    Wt[Wt > 4.5] = np.inf                      # 6.1: only edges up to l_max exist
    np.fill_diagonal(Wt, 0)
    tol = 0.05 * Ws + 0.01
    best = match_graphs(Ws, Wt, tol)[0]
    np.testing.assert_array_equal(best.assignment, [0, 1, 2])


def square_with_mirror():
    # An isosceles configuration: mirror-symmetric about the y axis, so distances alone admit two
    # matchings (identity and the reflection).
    P = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 3.0], [-0.4, 1.2], [0.4, 1.2]])
    return P, np.array([1, 0, 2, 4, 3])       # the reflection as a node permutation


def orientation_tensor(P):
    """Turning sense of every triple of planar points (the counterclockwise normal is +z)."""
    k = len(P)
    O = np.zeros((k, k, k))
    for a in range(k):
        for b in range(k):
            for c in range(k):
                if len({a, b, c}) == 3:
                    u, v = P[b] - P[a], P[c] - P[a]
                    O[a, b, c] = np.sign(u[0] * v[1] - u[1] * v[0])
    return O


def test_a_symmetric_graph_has_two_matchings_and_orientation_leaves_one():
    P, _mirror = square_with_mirror()
    W = complete(P)
    tol = 0.02 * W + 0.01
    assert count_matchings(W, W, tol) == 2
    O = orientation_tensor(P)
    assert count_matchings(W, W, tol, orient_s=O, orient_t=O) == 1


def test_orientation_picks_the_right_side_of_a_mirror_symmetric_target():
    P, mirror = square_with_mirror()
    W = complete(P)
    tol = 0.02 * W + 0.01
    O = orientation_tensor(P)
    plain = match_graphs(W, W, tol, keep=4)
    assert {tuple(m.assignment) for m in plain} == {tuple(range(5)), tuple(mirror)}
    oriented = match_graphs(W, W, tol, orient_s=O, orient_t=O, keep=4)
    np.testing.assert_array_equal(oriented[0].assignment, np.arange(5))
    mirrored_score = next(m.score for m in oriented if tuple(m.assignment) == tuple(mirror))
    assert mirrored_score > oriented[0].score + 0.5


def test_budget_returns_the_best_found_so_far():
    rng = np.random.default_rng(0)
    P = rng.random((12, 2)) * 10
    W = complete(P)
    res = match_graphs(W, W, 0.3 * W + 1.0, max_unmatched=4, budget=50)
    assert res and res[0].n_matched >= 1


def test_candidates_include_another_hypothesis_when_the_best_ones_agree():
    # Target feature points 0..3 on a line, 0.1 apart. The 16 best matchings all send source point 2
    # to target point 3 (near-duplicates, as the kept matchings often are); the 17th sends it to
    # target point 1, 0.2 away: it must be tried although it is neither best-scored nor
    # best-screened.
    from ltmg_core.map_session import candidate_matchings, hypothesis_gap
    from ltmg_core.matching import Matching
    from ltmg_core.params import Params

    x = np.arange(4.0)
    W = np.abs(x[:, None] - x[None, :]) * 0.1  # relative to sqrt(area): 0.1 per step
    same = [Matching(np.array([0, -1, 3, 2]), 1.0 + 0.01 * i, 3) for i in range(16)]
    other = Matching(np.array([0, -1, 1, 2]), 2.0, 3)
    assert hypothesis_gap(same[0], other, W) == pytest.approx(0.2)
    assert hypothesis_gap(same[0], same[1], W) == 0.0
    assert hypothesis_gap(same[0], Matching(np.array([-1, 0, -1, -1]), 1.0, 1), W) == 0.0  # nothing shared
    params = Params(max_candidate_maps=4, screened_maps=2, distinct_separation=0.15, distinct_screen_factor=1.5)
    # Screening distortions: 0.05 for the variations, 0.07 for the other hypothesis.
    def screen(m):
        return 0.07 if m is other else 0.05

    chosen = candidate_matchings([*same, other], screen, W, params)
    assert len(chosen) == 5 and chosen[-1] is other
    without = candidate_matchings([*same, other], screen, W, params.replace(distinct_maps=0))
    assert len(without) == 4 and all(c is not other for c in without)
    # A gap below the separation is the same hypothesis.
    near = candidate_matchings([*same, other], screen, W, params.replace(distinct_separation=0.25))
    assert all(c is not other for c in near)
    # A hypothesis that screens much worse than the best (0.07 > 1.2 * 0.05) is not worth a map.
    poor = candidate_matchings([*same, other], screen, W, params.replace(distinct_screen_factor=1.2))
    assert all(c is not other for c in poor)
    # Beyond the kept matchings ("further"), only other hypotheses are screened, and taken.
    asked = []

    def counting(m):
        asked.append(m)
        return screen(m)

    extra_same = Matching(np.array([0, -1, 3, 2]), 2.5, 3)
    prefetched = []
    chosen = candidate_matchings(same, counting, W, params, further=[extra_same, other], prefetch=prefetched.append)
    assert chosen[-1] is other and len(chosen) == 5
    assert sum(m is other for m in asked) == 1 and all(m is not extra_same for m in asked)
    # The matchings screened in any case are handed over once, before their screens, so that
    # their probe images are solved in one batch: all but the two best-scored.
    assert len(prefetched) == 1 and [id(m) for m in prefetched[0]] == [id(m) for m in same[2:]]
    assert asked[: len(same) - 2] == same[2:]


def test_screens_solve_their_probe_images_in_one_batch_and_score_as_one_by_one():
    # MapSession._prefetch_screens: the probe images of every screened matching solved at once
    # must give each matching the screen it gets alone (the fields of a batch are each source's).
    from shapes import creature

    from ltmg_core import Params, clean_mesh, prepare_mesh
    from ltmg_core.map_samples import source_anchors
    from ltmg_core.map_session import MapSession

    V, F = creature(3)
    V, F, _ = clean_mesh(V, F)
    params = Params(n_anchors=32)
    source = prepare_mesh(V, F, params, "source")
    target = prepare_mesh(V * 1.3, F, params, "target")
    found = MapSession(source, target, params).matchings(np.arange(source.n_features), 8)
    assert len(found) >= 3
    src = source_anchors(source, params)
    alone = [MapSession(source, target, params)._screen(src, m) for m in found]
    batched = MapSession(source, target, params)
    solves = target.solver.n_solves
    batched._prefetch_screens(src, found)
    solved_once = target.solver.n_solves - solves
    assert [batched._screen(src, m) for m in found] == alone
    assert target.solver.n_solves - solves == solved_once  # the screens themselves solved nothing more
    assert 0 < solved_once <= params.n_screen_probes * len(found)


def _brute_force_scores(Ws, Wt, tol, node_cost, max_unmatched, unmatched_penalty):
    """Every partial injective assignment within tolerance, scored as match_graphs scores them."""
    import itertools

    n, m = len(Ws), len(Wt)
    norm_e = n * (n - 1) / 2.0
    out = {}
    for choice in itertools.product(range(-1, m), repeat=n):
        a = np.array(choice)
        used = a[a >= 0]
        if len(set(used.tolist())) < len(used) or np.sum(a < 0) > max_unmatched:
            continue
        score, ok = np.sum(a < 0) * unmatched_penalty / n, True
        for i in range(n):
            if a[i] < 0:
                continue
            score += node_cost[i, a[i]] / n
            for j in range(i + 1, n):
                if a[j] >= 0:
                    rel = abs(Ws[i, j] - Wt[a[i], a[j]]) / tol[i, j]
                    ok &= rel <= 1.0
                    score += rel**2 / norm_e
        if ok and np.any(a >= 0):
            out[choice] = score
    return out


@pytest.mark.parametrize("seed", range(6))
def test_branch_and_bound_finds_the_best_matchings_of_a_brute_force_search(seed):
    # Random small graphs (a noisy, partly permuted copy plus spurious nodes): the pruned search
    # must return exactly the best-scored assignments that enumerating all of them gives.
    rng = np.random.default_rng(seed)
    P = rng.uniform(0, 10, (5, 2))
    Q = np.vstack([P[rng.permutation(5)[:4]] + rng.normal(0, 0.3, (4, 2)), rng.uniform(0, 10, (2, 2))])
    Ws, Wt = complete(P), complete(Q)
    tol = 0.25 * Ws + 0.5
    node_cost = rng.uniform(0, 0.5, (5, 6))
    found = match_graphs(Ws, Wt, tol, max_unmatched=2, node_cost=node_cost, unmatched_penalty=1.2, keep=5)
    truth = sorted(_brute_force_scores(Ws, Wt, tol, node_cost, 2, 1.2).items(), key=lambda kv: kv[1])[:5]
    assert [m.score for m in found] == pytest.approx([s for _, s in truth], abs=1e-12)
    assert tuple(found[0].assignment) == truth[0][0]


def test_a_dog_with_many_feature_points_is_matched_on_the_right_side(shared_dir):
    """TOSCA dog7 (14 feature points) into dog8 (15): the search needs 85,000 expansions; stopped
    at 20,000 (the old budget) its best matching put 29% of the landmarks on the mirror side."""
    from conftest import shared_tosca_pair
    from test_pipeline import _errors

    from ltmg_core import Params
    from ltmg_core.transfer import TargetSession

    params = Params()
    source, target, plans, truth = shared_tosca_pair(shared_dir, "dog7", "dog8", 40, params)
    assert (source.n_features, target.n_features) == (14, 15)
    session = TargetSession(source, target, params)
    errors = _errors(target, [session.transfer(plan) for plan in plans], truth)
    # Measured on 100 landmarks: 99% within 0.05 (70% with the old budget), max 0.05.
    assert np.mean(errors <= 0.05) >= 0.9 and errors.max() < 0.15
