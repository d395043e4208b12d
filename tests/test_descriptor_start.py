"""Smooth shapes with too few feature points: the map starts from the wave kernel signature,
made to keep the turning sense by its orientation operators (Ren et al. 2018)."""

import csv

import numpy as np
import pytest
from conftest import SAMPLE, vts
from shapes import grid, icosphere, write_obj

from ltmg_core import Landmark, Params, SurfacePoint, prepare_mesh, read_mesh
from ltmg_core.cli import main
from ltmg_core.evaluate import fps_landmarks
from ltmg_core.geodesics import GeodesicSolver, interpolate_at, sqrt_area
from ltmg_core.mesh import face_areas, face_normals
from ltmg_core.orientation import face_gradient_basis
from ltmg_core.spectral import orientation_operators, oriented_fmap
from ltmg_core.transfer import TargetSession, plan_landmark


def test_the_orientation_operator_of_x_turns_y_by_plus_one_and_its_mirror_by_minus_one():
    # On the plane z = 0 (normal +z): n . (grad x  x  grad y) = 1 everywhere, and the operator of
    # f = x maps the basis function y onto the constant; the constant itself is not turned. On
    # the mirror image of the plane the same values at the same vertices turn the other way.
    V, F = grid(11)
    basis = np.stack([np.ones(len(V)), V[:, 1]], axis=1)
    for mirror, sign in ((False, 1.0), (True, -1.0)):
        W, G = (V * [-1, 1, 1], F[:, ::-1]) if mirror else (V, F)  # reflected, normals still +z
        ops = orientation_operators(basis, G, face_gradient_basis(W, G), face_normals(W, G), face_areas(W, G),
                                    V[:, [0]], 2, 1.0)
        np.testing.assert_allclose(ops[0, :, 0], 0.0, atol=1e-12)
        np.testing.assert_allclose(ops[0, 0, 1], sign, rtol=1e-9)


def test_the_orientation_term_chooses_between_a_map_and_its_mirror():
    # Descriptors that are even under a symmetry (no coefficient on the odd third basis function)
    # cannot tell the map X = I from its mirror diag(1, 1, -1); the operators can: X = I commutes
    # with them, the mirror anticommutes (on a mirrored target the operators change sign).
    A = np.array([[1.0, 0.5, 0.2, 0.1], [0.3, -0.4, 0.9, 0.5], [0.0, 0.0, 0.0, 0.0]])
    O = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.5], [-1.0, -0.5, 0.0]])[None]
    same = oriented_fmap(A, A, O, O, 1.0).T
    mirrored = oriented_fmap(A, A, O, -O, 1.0).T
    np.testing.assert_allclose(same, np.eye(3), atol=0.05)
    np.testing.assert_allclose(mirrored, np.diag([1.0, 1.0, -1.0]), atol=0.05)
    without = oriented_fmap(A, A, O, O, 0.0).T
    assert abs(without[2, 2]) < 1e-3  # left undecided


def organ(twist=0.0):
    """A smooth lobed body, mirror-symmetric in z (two feature points, its ends), optionally
    twisted about its long axis; vertex i of every pose is the same point."""
    V, F = icosphere(4)
    X = V * np.array([2.5, 1.2, 0.8])
    X[:, 1] += 0.3 * np.exp(-((X[:, 0] - 1.0) ** 2) / 0.5)
    a = twist * X[:, 0]
    X[:, 1], X[:, 2] = np.cos(a) * X[:, 1] - np.sin(a) * X[:, 2], np.sin(a) * X[:, 1] + np.cos(a) * X[:, 2]
    return X, F


def own_side(source, results, landmarks):
    """Share of the lateral landmarks (|z| > 0.5 on the source) on their own side of the twisted organ."""
    P = np.array([r.point.xyz for r in results])
    z = P[:, 2] * np.cos(0.3 * P[:, 0]) - P[:, 1] * np.sin(0.3 * P[:, 0])  # untwisted
    lateral = np.abs(source.V[landmarks, 2]) > 0.5
    return float(np.mean(np.sign(z[lateral]) == np.sign(source.V[landmarks[lateral], 2]))), int(lateral.sum())


def transfer_all(params, source, target, landmarks):
    """The session and the answers of landmarks at some source vertices."""
    session = TargetSession(source, target, params)
    plans = [plan_landmark(source, Landmark(f"L{j}", SurfacePoint.at_vertex(source.V, source.F, v)), params)
             for j, v in enumerate(landmarks)]
    return session, [session.transfer(plan) for plan in plans]


@pytest.fixture(scope="module")
def organs():
    params = Params()
    (V, F), (W, _) = organ(), organ(0.3)
    # The target's vertices in another order: nothing to gain from their indices.
    perm = np.random.default_rng(1).permutation(len(W))
    inv = np.argsort(perm)
    return params, prepare_mesh(V, F, params, "organ"), prepare_mesh(W[perm], inv[F], params, "twisted"), inv


def test_a_smooth_organ_transfers_to_its_own_side_without_feature_points_to_match(organs):
    params, source, target, inv = organs
    assert source.n_features == target.n_features == 2  # its two ends
    landmarks = fps_landmarks(source.solver, np.arange(len(source.V)), 40)
    _, results = transfer_all(params, source, target, landmarks)
    assert all(r.status == "ok" for r in results)
    solver, scale = GeodesicSolver(target.V, target.F), sqrt_area(target.V, target.F)
    errors = np.array([interpolate_at(solver.from_vertex(int(inv[v])), target.F, [r.point.face], [r.point.bary])[0]
                       for v, r in zip(landmarks, results, strict=True)]) / scale
    assert np.mean(errors <= 0.05) >= 0.5 and errors.max() < 0.1  # 58%, 0.09
    # Only the turning sense tells the two sides (z > 0, z < 0) apart (see the next test).
    share, n_lateral = own_side(source, results, landmarks)
    assert n_lateral >= 10 and share == 1.0


def test_without_the_orientation_term_the_organ_comes_out_partly_mirrored(organs):
    params, source, target, _ = organs
    landmarks = fps_landmarks(source.solver, np.arange(len(source.V)), 40)
    no_orientation = params.replace(orientation_weights=(0.0,))
    # Without the mirror repair's restart from the body, which would turn that part back.
    _, results = transfer_all(no_orientation.replace(body_repair_gain=1.0), source, target, landmarks)
    share, _ = own_side(source, results, landmarks)
    assert share < 0.8  # 67%: the descriptors alone cannot tell the sides apart
    _, results = transfer_all(no_orientation, source, target, landmarks)
    assert own_side(source, results, landmarks)[0] == 1.0  # the mirrored part placed again from the body


def test_a_shape_without_any_feature_point_is_still_refused(organs):
    # A sphere's descriptors are the same everywhere: nothing would pin its map down.
    params, organ_mesh, _, _ = organs
    sphere = prepare_mesh(*icosphere(3), params, "sphere")
    assert sphere.n_features == 0
    landmark = Landmark("L", SurfacePoint.at_vertex(organ_mesh.V, organ_mesh.F, 0))
    result = TargetSession(organ_mesh, sphere, params).transfer(plan_landmark(organ_mesh, landmark, params))
    assert result.point is None and "no feature points" in result.status


def test_on_a_real_cat_the_descriptor_start_alone_finds_the_map():
    # Forced on a pair that has feature points (they are ignored): TOSCA cat0 -> cat10 measured
    # 95% of 100 landmarks within 0.05 this way, 96% from the feature points.
    params = Params(min_matched_features=1000)
    (Vs, Fs, _), (Vt, Ft, _) = read_mesh(SAMPLE / "cat0.off"), read_mesh(SAMPLE / "cat10.off")
    source, target = prepare_mesh(Vs, Fs, params, "cat0"), prepare_mesh(Vt, Ft, params, "cat10")
    vs, vt = vts("cat0"), vts("cat10")
    rows = fps_landmarks(source.solver, vs, 40)  # source vertices with ground truth
    truth = vt[[int(np.flatnonzero(vs == v)[0]) for v in rows]]
    session, results = transfer_all(params, source, target, rows)
    assert session.refined_map() is not None and session.refined_map().matching.n_matched == 0
    solver, scale = GeodesicSolver(Vt, Ft), sqrt_area(Vt, Ft)
    errors = np.array([interpolate_at(solver.from_vertex(int(v)), Ft, [r.point.face], [r.point.bary])[0]
                       for v, r in zip(truth, results, strict=True)]) / scale
    assert np.mean(errors <= 0.05) >= 0.9 and np.mean(errors <= 0.1) >= 0.95


def test_cli_transfers_a_smooth_organ_and_says_how_its_map_started(tmp_path, capsys):
    (V, F), (W, _) = organ(), organ(0.3)
    perm = np.random.default_rng(2).permutation(len(W))
    write_obj(tmp_path / "organ.obj", V, F)
    write_obj(tmp_path / "twisted.obj", W[perm], np.argsort(perm)[F])  # not the source's triangulation
    picks = [0, 500, 1200, 2000]
    (tmp_path / "lms.csv").write_text("label,x,y,z\n" + "".join(f"P{v},{x},{y},{z}\n" for v, (x, y, z) in
                                                                zip(picks, V[picks], strict=True)))
    out = tmp_path / "out.csv"
    code = main(["transfer", str(tmp_path / "organ.obj"), str(tmp_path / "lms.csv"), str(tmp_path / "twisted.obj"),
                 "-o", str(out)])
    err = capsys.readouterr().err
    rows = list(csv.DictReader(out.open()))
    assert code == 0 and [r["status"] for r in rows] == ["ok"] * 4
    assert "twisted.obj: too few feature points to match (2 on the source, 2 here)" in err
    for row, v in zip(rows, picks, strict=True):  # near where the twist takes each point (within 0.1 sqrt(area))
        truth = W[v]
        got = np.array([float(row[c]) for c in "xyz"])
        assert np.linalg.norm(got - truth) < 0.1 * sqrt_area(W, F)
