"""IDW-corrected coordinates (6.3, Eqs. 5-6a), localization (6.3 (1)-(3)), minimal graph (5)."""

import numpy as np
import pytest
from shapes import grid, mirror_ambiguous_plane

import ltmg_core.localize as localize_module
from ltmg_core.geodesics import GeodesicSolver
from ltmg_core.idw import _sort_order, fit_idw, idw_fields, node_ratios, quantile_function, quantile_levels
from ltmg_core.localize import (
    candidate_faces,
    compile_kernels,
    direction_signature,
    fit_on_faces,
    localize,
    locate_many,
    turning_disagreement,
)
from ltmg_core.mesh import face_normals
from ltmg_core.minimal_graph import is_enclosed, localization_error, minimal_graph
from ltmg_core.orientation import face_gradient_basis
from ltmg_core.surface import SurfacePoint
from ltmg_core.transfer import Landmark, TargetSession, plan_landmark


def test_weighted_quantiles_of_a_known_distribution():
    values = np.array([[0.0, 1.0, 2.0, 3.0]])
    q = quantile_function(values, np.ones(4), np.array([0.125, 0.375, 0.625, 0.875]))
    np.testing.assert_allclose(q[0], [0, 1, 2, 3])
    heavy = quantile_function(values, np.array([1.0, 1, 1, 97]), np.array([0.5]))
    assert heavy[0, 0] == pytest.approx(3.0, abs=0.05)  # midpoint CDF, linearly interpolated


def test_sort_order_is_ascending_with_ties_and_zeros_and_falls_back_on_negative_values():
    rng = np.random.default_rng(3)
    values = rng.random((5, 3000)) * 4.0
    values[:, ::7] = 1.5  # ties
    values[:, ::11] = 0.0
    values[2, 5] = -0.0
    order = _sort_order(values)
    sorted_vals = np.take_along_axis(values, order, axis=1)
    np.testing.assert_array_equal(sorted_vals, np.sort(values, axis=1))
    np.testing.assert_array_equal(np.sort(order, axis=1), np.tile(np.arange(3000), (5, 1)))  # a permutation
    # With 4096 columns, values equal in all but their lowest 12 bits keep their column order.
    near = np.full((1, 4096), 2.0)
    near[0, :2] = 1.0 + 2.0**-45, 1.0
    np.testing.assert_array_equal(_sort_order(near)[0, :2], [0, 1])
    signed = np.array([[0.5, -1.0, 2.0, np.nan, 0.0]])
    np.testing.assert_array_equal(_sort_order(signed), np.argsort(signed, axis=1))


def test_idw_makes_node_to_node_distances_equal_to_the_source():
    # Three nodes; the target distances are the source ones stretched differently per pair.
    n = 50
    rng = np.random.default_rng(0)
    fields = rng.random((3, n)) * 10 + 1
    nodes = np.array([0, 1, 2])
    for i in range(3):
        fields[i, nodes[i]] = 0.0
    Wt = fields[:, nodes]
    Wt = 0.5 * (Wt + Wt.T)
    fields[:, nodes] = Wt
    Ws = Wt * np.array([[1, 1.1, 0.9], [1.1, 1, 1.2], [0.9, 1.2, 1]])
    R = node_ratios(Ws, Wt)
    corrected = idw_fields(fields, R, np.full(3, 2.0), floor=1e-9)
    # Eq. (5): at node j the corrected distance from node i is the source's delta(g_i, g_j).
    np.testing.assert_allclose(corrected[:, nodes], Ws, atol=1e-6)


def test_fit_idw_picks_for_each_node_the_power_whose_distribution_fits_best():
    V, F = grid(31, size=1.0)
    area = np.full(len(V), 1.0 / len(V))
    solver = GeodesicSolver(V, F)
    nodes = np.array([0, 30, 31 * 30, 31 * 31 - 1])
    src = solver.from_vertices(nodes)
    # A target whose distances from each node are bent differently far from it.
    tgt = src * (1.0 + 0.15 * np.sin(3.0 * V[:, 0])[None, :])
    Ws, Wt = src[:, nodes], tgt[:, nodes]
    levels = quantile_levels(32)
    q_src = quantile_function(src, area, levels)
    powers = (0.0, 1.0, 2.0, 4.0)
    _, best = fit_idw(tgt, area, Ws, Wt, q_src, powers, levels, floor=1e-6)
    R = node_ratios(Ws, Wt)
    errs = []
    for p in powers:
        cand = idw_fields(tgt, R, np.full(4, p), floor=1e-6)
        errs.append(np.sqrt(np.mean((quantile_function(cand, area, levels) - q_src) ** 2, axis=1)))
    errs = np.array(errs)
    np.testing.assert_array_equal(best, np.array(powers)[np.argmin(errs, axis=0)])
    raw = np.sqrt(np.mean((quantile_function(tgt, area, levels) - q_src) ** 2, axis=1))
    assert np.all(errs.min(axis=0) <= raw + 1e-12)
    # Fitted on a random third of the vertices: the same powers, the fields still on all of them.
    subset = np.sort(np.random.default_rng(0).choice(len(V), len(V) // 3, replace=False))
    fields_sub, best_sub = fit_idw(tgt, area, Ws, Wt, q_src, powers, levels, floor=1e-6, fit_vertices=subset)
    np.testing.assert_array_equal(best_sub, best)
    np.testing.assert_allclose(fields_sub, idw_fields(tgt, R, best, floor=1e-6))


def test_localization_finds_a_known_point_from_three_distances():
    V, F = grid(41, size=2.0)
    nodes = np.array([0, 40, 41 * 40])               # three corners
    p = np.array([0.63, 1.27, 0.0])
    fields = np.linalg.norm(V[None, :, :] - V[nodes][:, None, :], axis=2)   # exact, linear-ish
    coords = np.linalg.norm(V[nodes] - p, axis=1)
    loc = localize(fields, F, coords)
    q = loc.bary @ V[F[loc.face]]
    assert np.linalg.norm(q - p) < 0.01
    assert loc.n_candidates > 0


def test_locate_many_finds_the_point_from_every_subset_of_exact_distances():
    V, F = grid(41, size=2.0)
    nodes = np.array([0, 40, 41 * 40, 41 * 41 - 1, 20])
    p = np.array([0.63, 1.27, 0.0])
    fields = np.linalg.norm(V[None, :, :] - V[nodes][:, None, :], axis=2)
    coords = np.linalg.norm(V[nodes] - p, axis=1)
    weights = np.array([[1, 1, 1, 0, 0], [0, 1, 1, 1, 0], [1, 0, 0, 1, 1], [2, 1, 3, 1, 1.0]])
    face, bary = locate_many(fields, F, np.arange(len(F)), coords, weights)
    q = np.einsum("dj,djk->dk", bary, V[F[face]])
    assert np.all(np.linalg.norm(q - p, axis=1) < 0.01)
    assert np.all(bary >= 0) and np.allclose(bary.sum(axis=1), 1.0)


def test_locate_many_agrees_with_one_fit_per_weighting_on_noisy_fields():
    V, F = grid(21, size=1.0)
    rng = np.random.default_rng(3)
    nodes = rng.choice(len(V), 8, replace=False)
    fields = np.linalg.norm(V[None] - V[nodes][:, None], axis=2) * (1 + 0.1 * rng.random((8, len(V))))
    coords = np.linalg.norm(V[nodes] - np.array([0.4, 0.55, 0.0]), axis=1)
    faces = np.arange(0, len(F), 2)
    weights = rng.random((5, 8)) * (rng.random((5, 8)) < 0.7)
    face, bary = locate_many(fields, F, faces, coords, weights)
    for d in range(len(weights)):
        b, r = fit_on_faces(fields, F, faces, coords, weights[d])
        j = int(np.argmin(r))
        assert face[d] == faces[j]
        np.testing.assert_allclose(bary[d], b[j], atol=1e-9)


def test_direction_signature_is_the_signed_sine_between_gradients():
    V, F = grid(5, size=1.0)
    # Fields x and y: gradients +x and +y, turning counter-clockwise about the +z normal.
    fields = np.stack([V[:, 0], V[:, 1]])
    sig = direction_signature(fields, F, np.arange(len(F)), face_gradient_basis(V, F), face_normals(V, F))
    normal_z = np.sign(face_normals(V, F)[:, 2])
    np.testing.assert_allclose(sig[:, 0, 1], normal_z, atol=1e-12)
    np.testing.assert_allclose(sig[:, 1, 0], -normal_z, atol=1e-12)
    np.testing.assert_allclose(sig[:, 0, 0], 0.0, atol=1e-12)


def test_candidate_faces_are_those_with_a_corner_inside_every_interval():
    V, F = grid(9, size=1.0)
    nodes = np.array([0, 8, 80])
    fields = np.linalg.norm(V[None] - V[nodes][:, None], axis=2)
    coords = np.array([0.5, 0.6, 0.7])
    faces = candidate_faces(fields, F, coords, (0.5, 1.5), slack=0.01)
    lo, hi = 0.5 * coords - 0.01, 1.5 * coords + 0.01
    inside = (fields >= lo[:, None]) & (fields <= hi[:, None])          # (nodes, vertices)
    expected = np.flatnonzero(inside[:, F].any(axis=2).all(axis=0))     # a corner per node
    np.testing.assert_array_equal(faces, expected)
    assert 0 < len(faces) < len(F)
    assert len(candidate_faces(fields, F, np.array([5.0, 5.0, 5.0]), (0.5, 1.5), 0.0)) == 0


def test_turning_disagreement_is_the_weighted_share_of_node_pairs_that_turn_the_other_way():
    V, F = grid(7, size=1.0)
    rng = np.random.default_rng(5)
    nodes = rng.choice(len(V), 4, replace=False)
    fields = np.linalg.norm(V[None] - V[nodes][:, None], axis=2) * (1 + 0.2 * rng.random((4, len(V))))
    G, N = face_gradient_basis(V, F), face_normals(V, F)
    faces = np.arange(len(F))
    sig = direction_signature(fields, F, faces, G, N)
    sig_s, weights = sig[10], rng.random(4) + 0.5
    got = turning_disagreement(fields, F, faces, G, N, sig_s, weights)
    w = np.abs(sig_s) * np.sqrt(np.outer(weights, weights))
    expected = ((np.sign(sig) != np.sign(sig_s)) * w).sum(axis=(1, 2)) / w.sum()
    np.testing.assert_allclose(got, expected, atol=1e-12)
    assert got[10] == 0.0 and got.max() > 0.5                             # the face itself agrees
    # A source that turns the other way everywhere (a mirror image): every pair disagrees.
    np.testing.assert_allclose(turning_disagreement(fields, F, np.array([10]), G, N, -sig_s, weights), 1.0)


def test_orientation_keeps_the_right_side_when_distances_are_mirror_ambiguous():
    # Two nodes on the x axis: a point and its mirror image across the axis have the same
    # distances; only the turning sense tells them apart.
    for target in ([0.3, 0.5, 0], [0.3, -0.5, 0]):
        target = np.array(target)
        V, F, fields, coords, orientation = mirror_ambiguous_plane(target)
        loc = localize(fields, F, coords, orientation=orientation)
        q = loc.bary @ V[F[loc.face]]
        assert np.sign(q[1]) == np.sign(target[1])
        assert np.linalg.norm(q - target) < 0.05


def test_algorithms_2_and_3_on_a_plane():
    V, _F = grid(41, size=2.0)
    a, c, b = 0, 41 * 41 - 1, 40                     # corners (0,0), (2,2) and (0,2)
    fields = np.linalg.norm(V[None] - V[[a, c, b]][:, None], axis=2)
    v = 30 * 41 + 10                                 # (1.5, 0.5)
    field_v = np.linalg.norm(V - V[v], axis=1)
    coords = fields[:, v]
    # Two nodes on the diagonal: the mirror point (0.5, 1.5) has the same coordinates (Alg. 2).
    err2 = localization_error(coords[:2], fields[:2], field_v, epsilon=0.02)
    err3 = localization_error(coords, fields, field_v, epsilon=0.02)
    assert err2 == pytest.approx(np.sqrt(2.0), abs=0.05)
    assert err3 < 0.1
    # Alg. 3: the center lies on the rim of the hull of these three corners (not enclosed), and
    # inside the hull of all four (enclosed); a point seen from a single node is never enclosed.
    center = 20 * 41 + 20
    field_c = np.linalg.norm(V - V[center], axis=1)
    assert not is_enclosed(fields[:, center], fields, field_c, radius=0.2)
    four = np.vstack([fields, np.linalg.norm(V - V[41 * 40], axis=1)[None]])
    assert is_enclosed(four[:, center], four, field_c, radius=0.2)
    edge = 40 * 41 + 20                              # (2, 1): outside the diagonal's side
    field_e = np.linalg.norm(V - V[edge], axis=1)
    assert not is_enclosed(fields[:1, edge], fields[:1], field_e, radius=0.2)


def test_minimal_graph_grows_until_the_landmark_is_unique_and_enclosed():
    V, _F = grid(41, size=2.0)
    corners = [0, 40, 41 * 40, 41 * 41 - 1, 20]          # four corners and an edge midpoint
    P = V[corners]
    fields = np.linalg.norm(V[None] - P[:, None], axis=2)
    W = np.linalg.norm(P[:, None] - P[None], axis=2)
    v = 13 * 41 + 27
    field_v = np.linalg.norm(V - V[v], axis=1)
    g = minimal_graph(fields[:, v], W, 0.02 * W + 0.01, fields, field_v, epsilon=0.02,
                      enclose_radius=0.2)
    assert 3 <= len(g.nodes) <= 5
    assert g.localization_error < 0.1
    assert g.nodes[0] == int(np.argmin(fields[:, v]))   # grown from the nearest feature point


def test_compiling_the_kernels_ahead_covers_the_array_types_of_a_real_transfer(prepared_sample):
    # The app's worker compiles them while idle; a type it missed would compile (seconds) at
    # the user's first landmark instead.
    compile_kernels()
    names = ("_interval_kernel", "_corner_kernel", "_face_fits_kernel", "_signature_kernel",
             "_disagreement_kernel")  # (the helper they call is compiled into them)
    kernels = [getattr(localize_module, name) for name in names]
    compiled = [len(k.signatures) for k in kernels]
    assert min(compiled) >= 1
    params, source, target = prepared_sample
    session = TargetSession(source, target, params)
    for v in (0, 1000, 2000):
        point = SurfacePoint.at_vertex(source.V, source.F, v)
        assert session.transfer(plan_landmark(source, Landmark(f"L{v}", point), params)).point is not None
    assert [len(k.signatures) for k in kernels] == compiled
