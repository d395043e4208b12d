"""The evaluation's exact geodesic measure."""

import numpy as np
from conftest import SAMPLE
from shapes import grid

from ltmg_core import clean_mesh, read_mesh
from ltmg_core.evaluate import ExactDistances


def test_on_a_plane_the_exact_distance_to_any_point_is_the_straight_line():
    V, F = grid(21, size=2.0)
    exact = ExactDistances(V, F)
    rng = np.random.default_rng(0)
    for face in rng.choice(len(F), 12, replace=False):
        for bary in ([0.2, 0.3, 0.5], [0.6, 0.4, 0.0], [1.0, 0.0, 0.0]):
            p = np.asarray(bary) @ V[F[face]]
            d = exact.from_vertices_to_point([0, 220], face, bary)
            np.testing.assert_allclose(d, np.linalg.norm(V[[0, 220]] - p, axis=1), rtol=1e-9, atol=1e-12)


def test_a_point_on_an_edge_measures_the_same_from_both_of_its_triangles():
    # Unfolding one triangle from exact corner distances did not: here 14.09 and 14.61 from the
    # two triangles of the edge (on a TOSCA horse, 0.050 and 0.062 x sqrt(area), 0.053 exact).
    V, F, _ = read_mesh(str(SAMPLE / "cat1.off"))
    V, F, _ = clean_mesh(V, F)
    exact = ExactDistances(V, F)
    f0 = 7089
    i, j = F[f0, 0], F[f0, 1]
    tris = F
    sharing = np.flatnonzero((tris == i).any(axis=1) & (tris == j).any(axis=1))
    f1 = int(sharing[sharing != f0][0])
    b1 = np.where(F[f1] == i, 0.3, np.where(F[f1] == j, 0.7, 0.0))
    sources = [3629, 0, 1234]
    d0 = exact.from_vertices_to_point(sources, f0, [0.3, 0.7, 0.0])
    d1 = exact.from_vertices_to_point(sources, f1, b1)
    np.testing.assert_allclose(d0, d1, rtol=1e-12)
    # The straight line is a lower bound; the path through the nearer end of the edge an upper one.
    p = 0.3 * V[i] + 0.7 * V[j]
    assert np.all(d0 >= np.linalg.norm(V[sources] - p, axis=1) - 1e-9)
    assert np.all(d0 <= exact.from_vertices_to_point(sources, f0, [0.0, 1.0, 0.0]) + np.linalg.norm(V[j] - p) + 1e-9)
