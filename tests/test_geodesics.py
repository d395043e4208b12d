"""Geodesic distances (section 4.1) on meshes with known distances."""

import numpy as np
import pytest
from shapes import grid, tetrahedron

from ltmg_core.geodesics import GeodesicSolver, augmented_edge_graph, interpolate_at, truncated_distances
from ltmg_core.mesh import subdivide_midpoint


def test_heat_method_on_a_plane_is_close_to_euclidean():
    # The heat method's known error on a regular grid: ~1.5% typical, up to ~7% along the
    # directions the triangulation favours least.
    V, F = grid(41, size=2.0)
    solver = GeodesicSolver(V, F)
    center = 20 * 41 + 20
    d = solver.from_vertex(center)
    true = np.linalg.norm(V - V[center], axis=1)
    far = true > 0.2
    rel = np.abs(d[far] - true[far]) / true[far]
    assert np.median(rel) < 0.02
    assert np.max(rel) < 0.08
    assert d[center] == 0.0


def test_tetrahedron_corners_are_one_edge_apart():
    # The shortest path between two corners of a regular tetrahedron is the edge (length 1).
    # The heat method needs some resolution, so the faces are subdivided first.
    V, F = tetrahedron()
    for _ in range(4):
        V, F = subdivide_midpoint(V, F)
    d = GeodesicSolver(V, F).from_vertex(0)
    np.testing.assert_allclose(d[1:4], 1.0, rtol=0.03)


def test_distance_from_a_surface_point_blends_the_corners():
    V, F = grid(41, size=2.0)
    solver = GeodesicSolver(V, F)
    face = 500
    bary = np.array([0.2, 0.3, 0.5])
    p = bary @ V[F[face]]
    d = solver.from_point(face, bary)
    true = np.linalg.norm(V - p, axis=1)
    far = true > 0.3
    assert np.median(np.abs(d[far] - true[far]) / true[far]) < 0.02
    np.testing.assert_allclose(d[F[face]], true[F[face]])


def test_interpolate_at_is_exact_for_linear_fields():
    V, F = grid(5)
    field = 3.0 * V[:, 0] - 2.0 * V[:, 1]
    faces = np.array([0, 7, 13])
    bary = np.array([[1, 0, 0], [0.25, 0.25, 0.5], [0.1, 0.6, 0.3]])
    pts = np.einsum("pc,pcd->pd", bary, V[F[faces]])
    np.testing.assert_allclose(interpolate_at(field, F, faces, bary), 3 * pts[:, 0] - 2 * pts[:, 1])


def test_augmented_edge_graph_of_a_unit_square_and_of_no_faces():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    G = augmented_edge_graph(V, np.array([[0, 1, 2], [1, 3, 2]]))
    r2 = np.sqrt(2.0)
    # Four sides, the shared diagonal 1-2, and 0-3 unfolded across it (the quad is convex).
    np.testing.assert_allclose(G.toarray(), [[0, 1, 1, r2], [1, 0, r2, 1], [1, r2, 0, 1], [r2, 1, 1, 0]])
    assert G.has_sorted_indices and G.nnz == 12
    # A quad that is not convex once unfolded (the segment 0-3 passes beyond corner 1): no diagonal.
    V[3] = [2.0, -0.5, 0.0]
    assert augmented_edge_graph(V, np.array([[0, 1, 2], [1, 3, 2]]))[0, 3] == 0
    assert augmented_edge_graph(V, np.zeros((0, 3), dtype=np.int64)).nnz == 0


def test_truncated_dijkstra_stops_at_the_radius_and_is_close_to_euclidean():
    V, F = grid(41, size=2.0)
    G = augmented_edge_graph(V, F)
    center = 20 * 41 + 20
    d = truncated_distances(G, [center], 0.5)[0]
    true = np.linalg.norm(V - V[center], axis=1)
    reached = np.isfinite(d)
    assert np.all(true[reached] <= 0.5 + 1e-9)
    assert np.all(reached[true < 0.45])
    inner = reached & (true > 0.1)
    assert np.all(d[inner] >= true[inner] - 1e-9)
    # The across-edge diagonals at least halve the mean metric error of plain edge Dijkstra.
    E = np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    import scipy.sparse as sp

    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    plain = sp.coo_matrix((np.r_[w, w], (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=G.shape).tocsr()
    d_plain = truncated_distances(plain, [center], 0.5)[0]
    both = inner & np.isfinite(d_plain)
    err_aug = np.mean((d[both] - true[both]) / true[both])
    err_plain = np.mean((d_plain[both] - true[both]) / true[both])
    assert err_aug < 0.5 * err_plain
    assert np.max((d[inner] - true[inner]) / true[inner]) < 0.09


def test_solver_counts_solves():
    V, F = tetrahedron()
    s = GeodesicSolver(V, F)
    s.from_vertices([0, 1, 2])
    assert s.n_solves == 3
    with pytest.raises(IndexError):
        s.from_vertex(99)


def test_solver_survives_pickling_with_the_same_distances():
    # --jobs sends the prepared source to worker processes; the factorization is remade there.
    import pickle

    V, F = tetrahedron()
    V, F = subdivide_midpoint(V, F)
    s = GeodesicSolver(V, F)
    s.from_vertex(0)
    copy = pickle.loads(pickle.dumps(s))
    assert copy.n_solves == 1
    np.testing.assert_array_equal(copy.from_vertex(3), s.from_vertex(3))
