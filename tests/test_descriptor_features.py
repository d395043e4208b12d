"""Intrinsic wave descriptor, convexity and feature points (section 4.2)."""

import numpy as np
import pytest
from shapes import capsule, creature, grid, icosphere

from ltmg_core import Params, clean_mesh, prepare_mesh
from ltmg_core.descriptor import convexity, grid_samples, isocurve_lengths, wave_descriptor
from ltmg_core.features import feature_clusters
from ltmg_core.geodesics import augmented_edge_graph, truncated_distances
from ltmg_core.mesh import vertex_adjacency, vertex_areas


def test_isocurve_length_of_a_cone_of_distances_on_a_plane_is_2_pi_r():
    V, F = grid(81, size=2.0)
    center = V[40 * 81 + 40]
    d = np.linalg.norm(V - center, axis=1)
    radii = np.array([0.2, 0.4, 0.6])
    lengths = isocurve_lengths(V[F], d[F], radii)
    np.testing.assert_allclose(lengths, 2 * np.pi * radii, rtol=0.01)


def test_descriptor_is_one_on_a_plane_and_convexity_a_quarter():
    V, F = grid(61, size=2.0)
    center = np.array([30 * 61 + 30])
    D = wave_descriptor(V, F, radius=0.5, n_isocurves=16, samples=center)
    # Graph distances overestimate the straight line a little, which shortens the isocurves.
    np.testing.assert_allclose(D[0], 1.0, atol=0.08)
    assert convexity(D)[0] == pytest.approx(0.25, abs=0.02)


def test_convexity_on_a_sphere_is_sin_x_over_x():
    V, F = icosphere(4)
    V, F, _ = clean_mesh(V, F)
    D = wave_descriptor(V, F, radius=0.8, n_isocurves=16, samples=np.array([0]))
    r = 0.8 * np.arange(1, 17) / 16
    expected = np.sin(r) / r  # l(r) = 2 pi sin(r) on the unit sphere
    np.testing.assert_allclose(D[0][4:], expected[4:], atol=0.06)


def _slivered_grid() -> tuple[np.ndarray, np.ndarray]:
    """A grid whose columns widen fast along x (x -> 3 x^4), its vertices jittered along y:
    slivers whose longest edges are 6 times the median edge of the augmented graph."""
    V, F = grid(31, size=1.0)
    rng = np.random.default_rng(3)
    V = np.c_[3.0 * V[:, 0] ** 4, V[:, 1] + rng.uniform(-0.01, 0.01, len(V)), V[:, 2]]
    return V, F


@pytest.mark.parametrize("mesh, radius", [("creature", 0.6), ("creature", 0.15), ("slivers", 0.5)])
def test_descriptor_equals_truncated_dijkstra_then_isocurve_lengths(mesh, radius):
    # The descriptor fuses a bounded Dijkstra search and the level-set lengths per sample; it must
    # give what the two steps give separately: Dijkstra to radius + 3 median edges, corners
    # beyond that at twice the limit, every triangle with a corner inside the ball. It stops its
    # search once the corners of those triangles are settled, which must change none of them,
    # also where edges are far longer than the median (the slivers).
    if mesh == "creature":
        V, F = creature(3)
        V, F, _ = clean_mesh(V, F)
    else:
        V, F = _slivered_grid()
    G = augmented_edge_graph(V, F)
    samples = np.array([0, 17, 123, 480, len(V) - 1])
    D = wave_descriptor(V, F, radius=radius, n_isocurves=16, samples=samples, graph=G)
    limit = radius + 3.0 * np.median(G.data)
    radii = radius * np.arange(1, 17) / 16
    for row, s in zip(D, samples, strict=True):
        d = truncated_distances(G, [s], limit)[0]
        faces = np.any(d[F] <= radius, axis=1)
        dc = np.where(np.isfinite(d), d, 2.0 * limit)[F[faces]]
        expected = isocurve_lengths(V[F[faces]], dc, radii) / (2 * np.pi * radii)
        np.testing.assert_allclose(row, expected, rtol=1e-12, atol=1e-12)
        assert row.max() > 0.2


def test_descriptor_is_the_same_with_one_thread():
    import numba

    V, F = creature(3)
    V, F, _ = clean_mesh(V, F)
    samples = np.arange(0, len(V), 7)
    shared = wave_descriptor(V, F, radius=0.6, n_isocurves=16, samples=samples)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        alone = wave_descriptor(V, F, radius=0.6, n_isocurves=16, samples=samples)
    finally:
        numba.set_num_threads(threads)
    np.testing.assert_array_equal(alone, shared)


def test_capsule_feature_points_are_its_two_tips():
    V, F = capsule()
    V, F, _ = clean_mesh(V, F)
    M = prepare_mesh(V, F, Params())
    tips = np.sort(V[M.feature_vertices][:, 2])
    np.testing.assert_allclose(tips, [-5.0, 5.0], atol=1e-9)


def test_a_sphere_has_no_feature_points():
    V, F = icosphere(3)
    V, F, _ = clean_mesh(V, F)
    assert prepare_mesh(V, F, Params()).n_features == 0


def test_cluster_growing_separates_two_peaks_and_merges_shoulders():
    # A path graph with two peaks: gamma 0.5 at 2 and 0.45 at 8, valley at 5.
    gamma = np.array([0.3, 0.4, 0.5, 0.4, 0.3, 0.26, 0.3, 0.4, 0.45, 0.4, 0.3])
    n = len(gamma)
    import scipy.sparse as sp

    rows = np.arange(n - 1)
    A = sp.coo_matrix((np.ones(n - 1, bool), (rows, rows + 1)), shape=(n, n))
    A = (A + A.T).tocsr()
    fc = feature_clusters(gamma, A, np.ones(n), alpha=0.8, gamma_tolerance=0.3, min_cluster_area=0.0)
    assert sorted(fc.seeds.tolist()) == [2, 8]
    # every vertex of X_gamma belongs to the cluster of the peak on its side of the valley
    assert set(fc.labels[:5][fc.labels[:5] >= 0]) == {fc.labels[2]}
    assert set(fc.labels[6:][fc.labels[6:] >= 0]) == {fc.labels[8]}


def test_grid_samples_are_spread_and_bounded():
    V, _F = grid(101)
    s = grid_samples(V, 500)
    assert 400 <= len(s) <= 500
    assert len(np.unique(s)) == len(s)
    assert len(grid_samples(V[:300], 500)) == 300


def test_large_meshes_are_described_at_samples_and_spread():
    V, F = capsule(n_around=48, n_along=120, n_cap=16)
    V, F, _ = clean_mesh(V, F)
    p = Params(descriptor_max_samples=800)
    M = prepare_mesh(V, F, p)
    assert len(V) > 5000
    tips = np.sort(V[M.feature_vertices][:, 2])
    np.testing.assert_allclose(tips, [-5.0, 5.0], atol=0.2)
    assert vertex_adjacency(F, len(V)).shape[0] == len(V) and vertex_areas(V, F).sum() > 0


def test_farthest_point_sampling_spreads_over_a_capsule_and_hands_back_its_own_fields():
    from ltmg_core.features import farthest_point_sampling
    from ltmg_core.geodesics import GeodesicSolver

    V, F = capsule()
    solver = GeodesicSolver(V, F)
    chosen = farthest_point_sampling(solver, 6, start=0)
    again, fields = farthest_point_sampling(solver, 6, start=0, return_fields=True)
    np.testing.assert_array_equal(chosen, again)
    np.testing.assert_array_equal(fields, solver.from_vertices(chosen))  # the fields it sampled with
    # Vertex 0 is one tip (z = -5): the second sample is the other tip, the third on the waist.
    np.testing.assert_allclose(V[chosen[:2]], [[0, 0, -5], [0, 0, 5]])
    assert abs(V[chosen[2], 2]) < 0.5 and fields[0, chosen[1]] == fields[0].max()
    # Going on from its first three gives the same six, with three more solves, not six.
    before = solver.n_solves
    longer, longer_fields = farthest_point_sampling(solver, 6, start=0, return_fields=True,
                                                    prefix=(again[:3], fields[:3]))
    np.testing.assert_array_equal(longer, again)
    np.testing.assert_array_equal(longer_fields, fields)
    assert solver.n_solves - before == 3


def test_source_anchors_asked_for_a_few_first_are_the_first_of_all():
    from ltmg_core.map_samples import source_anchors

    params = Params(n_anchors=12)
    mesh = prepare_mesh(*capsule(), params, "capsule")
    alone = source_anchors(prepare_mesh(*capsule(), params, "capsule"), params)
    solves = mesh.solver.n_solves
    few = source_anchors(mesh, params, 5)
    assert mesh.solver.n_solves - solves == 5
    every = source_anchors(mesh, params)
    assert mesh.solver.n_solves - solves == 12  # went on from the five
    np.testing.assert_array_equal(every.vertices, alone.vertices)
    np.testing.assert_array_equal(every.fields, alone.fields)
    np.testing.assert_array_equal(few.vertices, every.vertices[:5])
    # The five are now a view of the twelve (no field kept twice), and asking again solves nothing.
    again = source_anchors(mesh, params, 5)
    assert np.shares_memory(again.fields, every.fields) and mesh.solver.n_solves - solves == 12
