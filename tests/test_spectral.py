"""Laplace-Beltrami basis and ZoomOut on meshes whose answers are known."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from shapes import capsule

from ltmg_core.mesh import vertex_areas
from ltmg_core.spectral import (
    LazyNearestRows,
    WeightedLeastSquares,
    laplacian_eigenbasis,
    nearest_candidates,
    nearest_rows,
    wave_kernel_signature,
    zoomout,
)


def _capsule_basis(k=20):
    V, F = capsule(n_around=16, n_along=24)
    evals, evecs = laplacian_eigenbasis(V, F, k)
    return V, F, evals, evecs


def test_the_basis_is_orthonormal_for_the_unit_area_mass_and_starts_with_a_constant():
    V, F, evals, evecs = _capsule_basis()
    area = vertex_areas(V, F)
    area = area / area.sum()
    gram = evecs.T @ (area[:, None] * evecs)
    np.testing.assert_allclose(gram, np.eye(evecs.shape[1]), atol=1e-8)
    assert abs(evals[0]) < 1e-8 and np.all(np.diff(evals) >= -1e-9)
    assert np.ptp(evecs[:, 0]) < 1e-6  # the constant function
    # Along an 8-long capsule of radius 1 the first non-constant mode is the axial cosine.
    axial = np.corrcoef(evecs[:, 1], np.cos(np.pi * (V[:, 2] - V[:, 2].min()) / np.ptp(V[:, 2])))[0, 1]
    assert abs(axial) > 0.95


def test_the_eigenpairs_solve_the_generalized_problem_to_a_tight_residual():
    """The eigensolver stops at tol 1e-12, not machine precision: the pairs still solve
    L phi = lambda M phi (M the unit-area mass) to far better than any later step needs."""
    import robust_laplacian

    V, F = capsule(n_around=16, n_along=24)
    evals, evecs = laplacian_eigenbasis(V, F, 40)
    L, M = robust_laplacian.mesh_laplacian(V, F)
    mass = M.diagonal() / M.diagonal().sum()
    residual = L @ evecs - mass[:, None] * evecs * evals[None, :]
    scale = np.abs(evals).max() * np.abs(mass[:, None] * evecs).max()
    assert np.abs(residual).max() < 1e-12 * scale  # measured 4e-14 (tol 1e-6 would give 8e-11)


def test_the_wave_kernel_signature_depends_only_on_the_intrinsic_position():
    """On a capsule (a surface of revolution, symmetric end to end) the signature of a vertex
    depends only on its distance from the middle, not on the units; it tells the tips from the
    middle."""
    V, F = capsule(n_around=16, n_along=24)
    W = wave_kernel_signature(*laplacian_eigenbasis(V, F, 30), vertex_areas(V, F), 16)
    area = vertex_areas(V, F) / vertex_areas(V, F).sum()
    np.testing.assert_allclose((W**2 * area[:, None]).sum(axis=0), 1.0, rtol=1e-9)
    np.testing.assert_allclose(wave_kernel_signature(*laplacian_eigenbasis(10.0 * V, F, 30),
                                                     vertex_areas(10.0 * V, F), 16), W, rtol=1e-6, atol=1e-8)
    size = np.linalg.norm(W, axis=1).mean()
    mirror = np.array([np.argmin(np.linalg.norm(V - v * [1, 1, -1], axis=1)) for v in V])
    assert np.max(np.linalg.norm(W[mirror] - W, axis=1)) < 0.02 * size
    ring = np.round(V[:, 2], 6)
    for z in np.unique(ring):
        assert np.ptp(W[ring == z], axis=0).max() < 0.02 * size
    tip, middle = np.argmax(V[:, 2]), np.argmin(np.abs(V[:, 2]))
    assert np.linalg.norm(W[tip] - W[middle]) > 0.1 * size  # 0.14 here, against 0.02 above


def test_zoomout_of_the_identity_stays_the_identity():
    _, _, _, B = _capsule_basis()
    n = len(B)
    C, p2p = zoomout(B, B, np.arange(n), 20, 20, 4)
    np.testing.assert_array_equal(p2p, np.arange(n))
    np.testing.assert_allclose(C, np.eye(20), atol=1e-8)


def test_area_weights_make_the_fit_independent_of_how_often_a_point_is_sampled():
    """A sample listed twice with half its area each is the same sample: the weighted fit does
    not change, the unweighted one does."""
    V, F, _, B = _capsule_basis()
    rng = np.random.default_rng(1)
    n = len(B)
    area = vertex_areas(V, F)
    noisy = np.where(rng.random(n) < 0.2, rng.integers(0, n, n), np.arange(n))  # 20% wrong images
    dup = np.concatenate([np.arange(n), np.arange(n // 3)])
    w_dup = area[dup].copy()
    w_dup[: n // 3] *= 0.5
    w_dup[n:] *= 0.5
    C_once, _ = zoomout(B, B, noisy, 8, 8, 1, weights=area)
    C_twice, _ = zoomout(B[dup], B, noisy[dup], 8, 8, 1, weights=w_dup)
    np.testing.assert_allclose(C_twice, C_once, atol=1e-10)
    C_plain_once, _ = zoomout(B, B, noisy, 8, 8, 1)
    C_plain_twice, _ = zoomout(B[dup], B, noisy[dup], 8, 8, 1)
    assert np.abs(C_plain_twice - C_plain_once).max() > 1e-3


def test_fits_shared_by_a_source_give_the_same_maps_as_fits_made_per_refinement():
    """The QR of the first k columns is the leading block of the QR of more columns, so one
    factorization of a source's widest basis, shared by all its targets, serves every size."""
    V, F, _, B = _capsule_basis()
    rng = np.random.default_rng(2)
    n = len(B)
    area = vertex_areas(V, F)
    noisy = np.where(rng.random(n) < 0.2, rng.integers(0, n, n), np.arange(n))
    shared = WeightedLeastSquares(B, area)
    # The far poses' fits on every vertex are cached per source without their pseudo-inverses
    # (map_samples.vertex_fits): made again per fit, the same numbers, and nothing kept but the QR.
    light = WeightedLeastSquares(B, area, keep_pinvs=False)
    for k_end in (8, 14, 20):
        C_own, p_own = zoomout(B, B, noisy, 4, k_end, 2, weights=area)
        C_shared, p_shared = zoomout(B, B, noisy, 4, k_end, 2, weights=area, source_fit=shared)
        np.testing.assert_array_equal(p_shared, p_own)
        np.testing.assert_allclose(C_shared, C_own, atol=1e-10)
        C_light, p_light = zoomout(B, B, noisy, 4, k_end, 2, weights=area, source_fit=light)
        np.testing.assert_array_equal(p_light, p_shared)
        np.testing.assert_array_equal(C_light, C_shared)
    assert len(shared._pinv) == 9 and not light._pinv  # k = 4, 6, ..., 20


def test_zoomout_in_halves_gives_the_same_map_to_the_bit():
    # Its product and searches shared out by rows between two threads (threads.in_halves): each
    # row is computed as alone, so the map is the same as in one piece.
    V, F, _, B = _capsule_basis()
    rng = np.random.default_rng(3)
    n = len(B)
    area = vertex_areas(V, F)
    noisy = np.where(rng.random(n) < 0.3, rng.integers(0, n, n), np.arange(n))
    neighbours = cKDTree(V).query(V, k=24)[1].astype(np.int32)
    assert n >= 2 * 256  # enough rows to be halved (threads.MIN_HALF_ROWS)
    C_one, p_one = zoomout(B, B, noisy, 6, 20, 2, neighbours=neighbours, weights=area)
    C_two, p_two = zoomout(B, B, noisy, 6, 20, 2, neighbours=neighbours, weights=area, halves=True)
    np.testing.assert_array_equal(p_two, p_one)
    np.testing.assert_array_equal(C_two, C_one)
    assert np.mean(p_one == np.arange(n)) > np.mean(noisy == np.arange(n))  # it did refine


def test_nearest_rows_and_nearest_candidates_agree_with_brute_force():
    rng = np.random.default_rng(4)
    points = rng.standard_normal((300, 12)).astype(np.float32)
    queries = rng.standard_normal((50, 12)).astype(np.float32)
    dist = np.linalg.norm(queries[:, None, :].astype(float) - points[None, :, :], axis=2)
    np.testing.assert_array_equal(nearest_rows(queries, points, chunk=7), np.argmin(dist, axis=1))
    candidates = rng.integers(0, 300, size=(50, 9)).astype(np.int32)
    own = np.take_along_axis(dist, candidates, axis=1)
    expected = candidates[np.arange(50), np.argmin(own, axis=1)]
    np.testing.assert_array_equal(nearest_candidates(queries, points, candidates), expected)


def test_lazy_nearest_rows_read_like_the_array_and_search_only_the_rows_read():
    rng = np.random.default_rng(5)
    points = rng.standard_normal((300, 12))
    queries = rng.standard_normal((80, 12))
    expected = np.argmin(np.linalg.norm(queries[:, None, :] - points[None, :, :], axis=2), axis=1)
    lazy = LazyNearestRows(queries, points)
    assert lazy[7] == expected[7] and np.array_equal(lazy[[3, 3, 40]], expected[[3, 3, 40]])
    assert np.count_nonzero(lazy.found >= 0) == 3  # rows 3, 7 and 40 only
    mask = np.arange(80) % 5 == 0
    np.testing.assert_array_equal(lazy[mask], expected[mask])
    np.testing.assert_array_equal(points[lazy], points[expected])  # as an index array: every row
    np.testing.assert_array_equal(np.asarray(lazy), expected)
    assert len(lazy) == 80 and lazy.shape == (80,)


def test_a_prepared_mesh_has_the_basis_of_its_working_mesh_computed_beside_the_other_stages():
    """The preparation computes the eigenbasis in a thread while the descriptor and the feature
    points are made: the same basis to the bit as computed alone, and a failure in it reaches
    the caller."""
    from ltmg_core import Params, prepare_mesh
    from ltmg_core.threads import Background

    V, F = capsule(n_around=16, n_along=24)
    params = Params(spectral_k=20)
    prepared = prepare_mesh(V, F, params)
    _, evecs = laplacian_eigenbasis(prepared.V, prepared.F, 20)
    assert np.array_equal(prepared.basis, evecs)

    def fails():
        raise ValueError("no eigenpairs")

    with pytest.raises(ValueError, match="no eigenpairs"):
        Background(fails).result()

