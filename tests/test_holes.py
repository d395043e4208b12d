"""Holes: their rims found, small ones closed on the working mesh, answers on the mesh as given."""

import numpy as np
from shapes import creature, grid, icosphere

from ltmg_core import Landmark, Params, SurfacePoint, clean_mesh, prepare_mesh, transfer
from ltmg_core.geodesics import sqrt_area
from ltmg_core.holes import boundary_loops, fill_holes, rim_circumference


def _directed_edges(F):
    return np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])


def _cut(V, F, centres, radius):
    """Faces whose centroid lies within ``radius`` of one of the vertices nearest ``centres``."""
    cen = V[F].mean(axis=1)
    cut = np.zeros(len(F), dtype=bool)
    for c in centres:
        v = np.argmin(np.linalg.norm(V - np.asarray(c, dtype=float), axis=1))
        cut |= np.linalg.norm(cen - V[v], axis=1) < radius
    return clean_mesh(V, F[~cut])[:2]


def _closed_and_oriented(V, F):
    """Each edge once each way (one orientation), no rim left, Euler characteristic 2."""
    directed = _directed_edges(F)
    one_way = len(np.unique(directed, axis=0)) == len(directed)
    return one_way and boundary_loops(F) == [] and len(V) - len(directed) // 2 + len(F) == 2


def test_the_rim_of_a_square_is_one_loop_in_face_order():
    V, F = grid(6)
    (loop,) = boundary_loops(F)
    assert len(loop) == 4 * 5
    face_edges = {tuple(e) for e in _directed_edges(F)}
    assert all((int(a), int(b)) in face_edges for a, b in zip(loop, np.roll(loop, -1), strict=True))
    assert set(loop.tolist()) == set(np.flatnonzero((V[:, 0] % 1 == 0) | (V[:, 1] % 1 == 0)).tolist())
    assert boundary_loops(icosphere(2)[1]) == []


def test_small_holes_are_closed_consistently_and_large_ones_left_open():
    V, F = icosphere(3)
    Vh, Fh = _cut(V, F, [(0, 0, 1), (1, 0, 0), (0, -1, 0)], 0.15)
    assert len(boundary_loops(Fh)) == 3
    Vf, Ff, n = fill_holes(Vh, Fh, 0.5 * sqrt_area(Vh, Fh))
    assert n == 3 and len(Vf) == len(Vh) + 3
    np.testing.assert_array_equal(Vf[: len(Vh)], Vh)
    np.testing.assert_array_equal(Ff[: len(Fh)], Fh)
    assert _closed_and_oriented(Vf, Ff)  # a sphere again, one orientation
    # A rim longer than the limit stays open.
    assert fill_holes(Vh, Fh, 1e-6)[2] == 0
    Vg, Fg = grid(6)
    assert fill_holes(Vg, Fg, 0.5 * sqrt_area(Vg, Fg))[2] == 0  # the square's rim is its whole outline


def test_holes_that_touch_at_a_vertex_are_two_loops_and_both_are_closed():
    V, F = icosphere(3)
    neighbours = [set(F[np.isin(F, v).any(axis=1)].ravel()) - {v} for v in range(len(V))]
    a = 0
    # b: its ring meets a's in exactly one vertex c (so the two holes share c and nothing else)
    b = next(v for v in range(len(V)) if v != a and v not in neighbours[a]
             and len(neighbours[a] & neighbours[v]) == 1)
    (c,) = neighbours[a] & neighbours[b]
    Fh = F[~np.isin(F, [a, b]).any(axis=1)]  # the vertices a and b stay, unused
    assert boundary_loops(Fh) == []  # without positions, which way a loop goes on at c is not known
    loops = boundary_loops(Fh, V)
    assert len(loops) == 2 and all(c in loop for loop in loops)
    assert sorted(map(len, loops)) == sorted([len(neighbours[a]), len(neighbours[b])])
    assert all(len(set(loop.tolist())) == len(loop) for loop in loops)  # each simple
    Vc, Fc = clean_mesh(V, Fh)[:2]
    Vf, Ff, n = fill_holes(Vc, Fc, 0.5 * sqrt_area(Vc, Fc))
    assert n == 2 and _closed_and_oriented(Vf, Ff)


def test_a_ragged_rim_is_measured_by_its_circle_not_its_length():
    angles = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    circle = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    assert np.isclose(rim_circumference(circle), 2.0 * np.pi)
    ragged = circle * np.where(np.arange(40) % 2 == 0, 0.8, 1.2)[:, None]  # a zigzag 2.7 circles long
    length = np.linalg.norm(ragged - np.roll(ragged, -1, axis=0), axis=1).sum()
    assert length > 2.0 * 2.0 * np.pi
    assert np.isclose(rim_circumference(ragged), 2.0 * np.pi)


def test_a_holed_target_is_worked_on_closed_and_answers_land_on_the_mesh_as_given():
    V, F = creature(4)
    holed_V, holed_F = _cut(V, F, [(0, 0, 1.5), (0, 1.5, 0.3), (0, -1.5, 0.3)], 0.04 * sqrt_area(V, F))
    params = Params()
    target = prepare_mesh(holed_V, holed_F, params, "holed")
    assert target.proxy is not None and len(target.V) == len(holed_V) + 3  # three fans
    assert boundary_loops(target.F) == []
    assert np.array_equal(target.full_mesh[1], holed_F)
    # a point on one of the mesh's own faces is the same point on the working copy, exactly
    assert target.proxy.shared_faces == len(holed_F)
    p = SurfacePoint.on(holed_V, holed_F, 5, [0.2, 0.3, 0.5])
    q = target.working_point(p)
    assert q.face == 5 and np.array_equal(q.bary, p.bary) and target.full_point(q).face == 5
    source = prepare_mesh(V, F, params, "clean")
    # Landmarks where the holes are (on the source they exist) and elsewhere.
    picks = [np.argmin(np.linalg.norm(V - c, axis=1)) for c in [(0, 0, 1.5), (0, 1.5, 0.3), (2.2, 0, 0.6)]]
    lms = [Landmark(f"L{i}", SurfacePoint.at_vertex(V, F, v)) for i, v in enumerate(picks)]
    (result,) = transfer(source, lms, [target], params)
    for lm, res in zip(lms, result.landmarks, strict=True):
        assert 0 <= res.point.face < len(holed_F)
        np.testing.assert_allclose(res.point.xyz, res.point.bary @ holed_V[holed_F[res.point.face]], atol=1e-9)
        # near where the landmark is on the unholed shape (the hole's rim for one inside a hole)
        assert np.linalg.norm(res.point.xyz - lm.point.xyz) < 0.1 * sqrt_area(V, F)
