"""The batched robust heat method (ltmg_core/heat.py) against potpourri3d's, which it replaces."""

import os

import numpy as np
import potpourri3d as pp3d
import pytest
import robust_laplacian
import scipy.sparse as sp
from shapes import grid, icosphere

from ltmg_core import clean_mesh, read_mesh
from ltmg_core.geodesics import GeodesicSolver, sqrt_area
from ltmg_core.heat import BatchHeatSolver, batch_solver, intrinsic_heat_operators

SAMPLE = os.path.join(os.path.dirname(__file__), "..", "resources", "sample")


def _pp3d_fields(V, F, sources):
    solver = pp3d.MeshHeatMethodDistanceSolver(V, F, t_coef=1.0, use_robust=True)
    return np.array([solver.compute_distance(int(v)) for v in sources])


def _two_spheres():
    V1, F1 = icosphere(2)
    V2, F2 = icosphere(3, radius=0.5)
    return np.vstack([V1, V2 + np.array([3.0, 0.0, 0.0])]), np.vstack([F1, F2 + len(V1)])


def _sliver_grid():
    # A grid whose rows are squeezed every other time: long thin triangles that are not Delaunay,
    # where the intrinsic flips matter.
    V, F = grid(15)
    V[:, 1] = np.where(np.arange(len(V)) // 15 % 2 == 1, V[:, 1] - 0.06, V[:, 1])
    return V, F


@pytest.mark.parametrize("shape", ["closed sphere", "grid with boundary", "slivers", "two components", "cat"])
def test_fields_equal_potpourri3d_robust_heat_method(shape):
    if shape == "cat":
        V, F, _ = read_mesh(os.path.join(SAMPLE, "cat0.off"))  # closed, 5000 vertices
    else:
        V, F = {"closed sphere": lambda: icosphere(3), "grid with boundary": lambda: grid(21),
                "slivers": _sliver_grid, "two components": _two_spheres}[shape]()
    sources = np.unique(np.linspace(0, len(V) - 1, 12).astype(int))
    expected = _pp3d_fields(V, F, sources)
    got = BatchHeatSolver(V, F).from_vertices(sources)
    scale = np.abs(expected[np.isfinite(expected)]).max()
    # The same construction, factored and summed in another order: equal to rounding (and to the
    # choice between the diagonals of cocircular quads, which the grid's right triangles have).
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-8 * scale)


def test_sliver_grid_needs_flips_and_gets_robust_laplacians_operator():
    V, F = _sliver_grid()
    ops = intrinsic_heat_operators(V, F)
    assert ops.n_flips > 0
    L, M = robust_laplacian.mesh_laplacian(V, F)  # the same tufted intrinsic Delaunay Laplacian
    assert abs(ops.laplacian - L).max() <= 1e-12 * abs(L).max()
    np.testing.assert_allclose(ops.mass, M.diagonal(), rtol=1e-12)
    off = ops.laplacian - sp.diags(ops.laplacian.diagonal())
    assert off.max() <= 1e-6  # Delaunay: no negative edge weight left (up to the flip tolerance)


def test_a_batch_gives_each_source_the_field_it_gets_alone():
    V, F = icosphere(3)
    solver = BatchHeatSolver(V, F)
    sources = np.arange(0, len(V), 17)
    batch = solver.from_vertices(sources)
    assert np.array_equal(batch, np.vstack([solver.from_vertices([v]) for v in sources]))
    assert np.all(batch[np.arange(len(sources)), sources] == 0.0)


def test_the_mesh_given_is_not_changed():
    V, F = _sliver_grid()
    F_before = F.copy()
    BatchHeatSolver(V, F)
    assert np.array_equal(F, F_before)  # the flips work on a copy


def test_distance_to_a_set_equals_potpourri3d():
    V, F = grid(21)
    sources = [0, 220, 440]
    solver = pp3d.MeshHeatMethodDistanceSolver(V, F, t_coef=1.0, use_robust=True)
    expected = solver.compute_distance_multisource(sources)
    np.testing.assert_allclose(BatchHeatSolver(V, F).from_set(sources), expected, atol=1e-10)


def _finned_sphere(fins=1):
    # Fins on one edge of a sphere, each a flat triangle (its apex near the edge's midpoint, an
    # obtuse angle that the intrinsic flips replace) at another angle around the edge.
    V, F = icosphere(3)
    a, b = F[10, 0], F[10, 1]
    mid, out = 0.5 * (V[a] + V[b]), 0.5 * (V[a] + V[b])
    side = np.cross(V[b] - V[a], out)
    side /= np.linalg.norm(side)
    apexes = [mid + 0.02 * (np.cos(t) * out + np.sin(t) * side) for t in (0.0, 2.2, -2.0)[:fins]]
    n = len(V)
    faces = [[a, b, n + i] if i % 2 == 0 else [b, a, n + i] for i in range(fins)]
    return np.vstack([V, apexes]), np.vstack([F, faces])


def test_an_edge_of_three_faces_or_a_face_against_its_neighbours_get_potpourri3ds_fields():
    V, F = _finned_sphere(1)
    flipped = icosphere(3)[1].copy()
    flipped[10] = flipped[10, ::-1]  # one face against its neighbours
    for V_, F_ in ((V, F), (icosphere(3)[0], flipped)):
        solver = GeodesicSolver(V_, F_)
        assert solver._batch is not None  # in batches, not potpourri3d's one source at a time
        sources = np.arange(0, len(V_), 37)
        expected = _pp3d_fields(V_, F_, sources)
        np.testing.assert_allclose(solver.from_vertices(sources), np.maximum(expected, 0.0), rtol=0,
                                   atol=1e-12 * expected.max())


def test_faces_around_an_edge_of_five_are_glued_in_turn_as_robust_laplacian_does():
    # The order matters for the intrinsic flips: the first two faces in turn swapped changes this
    # Laplacian by 21% of its largest entry (measured while writing this test; potpourri3d's
    # order gives fields 1.2% of the largest distance away from these).
    V, F = _finned_sphere(3)
    ops = intrinsic_heat_operators(V, F)
    L, M = robust_laplacian.mesh_laplacian(V, F)
    assert abs(ops.laplacian - L).max() <= 1e-12 * abs(L).max()
    np.testing.assert_allclose(ops.mass, M.diagonal(), rtol=1e-12)
    # The fins hang off the sphere: its own distances hardly change (0.35% of the largest).
    V0, F0 = icosphere(3)
    sources = np.arange(0, len(V0), 37)
    with_fins = BatchHeatSolver(V, F).from_vertices(sources)[:, : len(V0)]
    without = BatchHeatSolver(V0, F0).from_vertices(sources)
    assert np.abs(with_fins - without).max() <= 0.01 * without.max()


def test_a_vertex_on_no_face_is_left_to_potpourri3d():
    V, F = grid(5)
    assert batch_solver(np.vstack([V, [[5.0, 5.0, 5.0]]]), F) is None
    assert batch_solver(V, F) is not None


def _holed_cat():
    # The sample cat with five disks cut out: jagged rims, whose ears (triangles with two
    # boundary edges) share two edges with their back in the tufted cover; their flips join a
    # vertex to itself, as geometry-central's do.
    V, F, _ = read_mesh(os.path.join(SAMPLE, "cat0.off"))
    rng = np.random.default_rng(7)
    centroids = V[F].mean(axis=1)
    scale = sqrt_area(V, F)
    cut = np.zeros(len(F), dtype=bool)
    for c in rng.choice(len(V), 5, replace=False):
        cut |= np.linalg.norm(centroids - V[c], axis=1) < 0.04 * scale
    V, F, _ = clean_mesh(V, F[~cut])
    return V, F


def test_rims_of_holes_give_potpourri3d_fields_and_robust_laplacians_operator():
    V, F = _holed_cat()
    ops = intrinsic_heat_operators(V, F)
    assert ops is not None
    L, M = robust_laplacian.mesh_laplacian(V, F)
    assert abs(ops.laplacian - L).max() <= 1e-12 * abs(L).max()
    np.testing.assert_allclose(ops.mass, M.diagonal(), rtol=1e-10)
    sources = np.arange(0, len(V), 499)
    expected = _pp3d_fields(V, F, sources)
    np.testing.assert_allclose(BatchHeatSolver(V, F).from_vertices(sources), expected, atol=1e-10 * expected.max())
