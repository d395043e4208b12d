"""The evaluation: its exact geodesic measure and its per-landmark rows."""

import numpy as np
import pytest
from conftest import SAMPLE
from scipy.spatial import cKDTree
from shapes import bent, creature, grid, icosphere, write_obj, write_off

from ltmg_core import clean_mesh, read_mesh
from ltmg_core.errors import LtmgError
from ltmg_core.evaluate import ExactDistances, detect_cases, family_mirror, reflection_map, target_truth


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


def test_a_distance_measured_on_the_part_of_the_mesh_near_its_source_is_the_whole_meshs():
    # Near pairs are measured on a small patch, far ones on a patch grown to the distance found
    # first; both must equal MMP on the whole mesh (to the bit here). With a cap, a distance
    # beyond it is only said to be beyond it.
    V, F, _ = read_mesh(str(SAMPLE / "cat1.off"))
    exact = ExactDistances(V, F)
    rng = np.random.default_rng(3)
    for face, vertex in [(7089, int(F[7089, 0])), (100, int(F[120, 1])), (2500, 4000), (9000, 17)]:
        for bary in (rng.dirichlet([1.0, 1.0, 1.0]), np.array([0.3, 0.7, 0.0]), np.array([0.0, 0.0, 1.0])):
            whole = exact._on_whole_mesh(vertex, face, exact._point(face, bary)[0])
            assert abs(exact.to_point(vertex, face, bary) - whole) <= 1e-12 * whole
            assert exact.to_point(vertex, face, bary, cap=0.9 * whole) > 0.9 * whole
            assert abs(exact.to_point(vertex, face, bary, cap=1.1 * whole) - whole) <= 1e-12 * whole


def test_evaluate_writes_one_row_per_landmark_with_its_errors_and_confidence(tmp_path):
    """End to end on a TOSCA-style folder made of the bundled cat0 -> cat1 pair."""
    import csv
    import json
    import shutil

    from ltmg_core.cli import main

    data = tmp_path / "mini"
    (data / "corres").mkdir(parents=True)
    for name in ("cat0", "cat1"):
        shutil.copy(SAMPLE / f"{name}.off", data)
        for ext in (".vts", ".sym.vts"):
            shutil.copy(SAMPLE / "corres" / (name + ext), data / "corres")
    (data / "test_pairs.txt").write_text("cat0\tcat1\n")
    out = tmp_path / "out"
    assert main(["evaluate", str(data), "-o", str(out), "--landmarks", "12", "--quiet"]) == 0
    with open(out / "landmarks.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 12
    assert {r["label"] for r in rows} == {f"L{j}" for j in range(1, 13)}
    assert all(r["target"] == "cat1.off" for r in rows)
    strict = np.array([float(r["strict"]) for r in rows])
    forgiven = np.array([float(r["flip_forgiven"]) for r in rows])
    confidence = np.array([float(r["confidence"]) for r in rows])
    assert np.all(forgiven <= strict + 1e-12)
    assert np.all((confidence > 0) & (confidence < 1))
    # The rows are the figures of the summary (its target's mean strict error), and each
    # row carries the terms the confidence is made of.
    summary = json.loads((out / "summary.json").read_text())
    assert abs(summary["targets"][0]["strict"]["mean"] - strict.mean()) < 1e-5
    assert all(float(r["local_distortion"]) >= 0 and r["residual"] != "" for r in rows)
    # Most of the cat's landmarks land close (measured: 11 of 12 within 0.05, the worst 0.070).
    assert np.mean(strict <= 0.05) >= 0.75


def _mirror_partners(V):
    """The partner of each vertex of a shape symmetric across y = 0 (by construction)."""
    return cKDTree(V).query(V * np.array([1.0, -1.0, 1.0]))[1]


def test_the_reflection_map_finds_a_tilted_mirror_plane_exactly():
    V, _ = creature(3)
    expected = _mirror_partners(V)
    assert np.mean(expected != np.arange(len(V))) > 0.9  # most vertices have a partner elsewhere
    angle = 0.4  # the plane y = 0 turned about the x axis, and the shape moved
    R = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
    mirror, residual = reflection_map(V @ R.T + [0.3, -2.0, 5.0])
    np.testing.assert_array_equal(mirror, expected)
    assert residual < 1e-6
    # A large mesh's plane is fitted on a subset of its vertices; every vertex still gets its partner.
    mirror, residual = reflection_map(V @ R.T + [0.3, -2.0, 5.0], fit_vertices=len(V) // 10)
    np.testing.assert_array_equal(mirror, expected)
    assert residual < 1e-6


def test_the_family_mirror_comes_from_its_most_symmetric_pose_through_the_screen(tmp_path):
    V, F = creature(3)
    paths = []
    for i, amount in enumerate([0.25, 0.15, 0.0, 0.2, 0.3]):  # pose 2 is the symmetric one
        # One side pushed up: the poses lose their mirror symmetry by this much.
        W = V + amount * np.clip(V[:, 1:2], 0, None) * np.array([0.0, 0.0, 1.0])
        paths.append(tmp_path / f"{i:02d}.obj")
        write_obj(paths[-1], W, F)
    mirror, residual = family_mirror([str(p) for p in paths], screen_vertices=200, finalists=2)
    np.testing.assert_array_equal(mirror, _mirror_partners(V))
    assert residual < 1e-6
    # Screened or not, the same answer.
    full, full_residual = family_mirror([str(p) for p in paths], finalists=len(paths))
    np.testing.assert_array_equal(full, mirror)
    assert full_residual == residual


def test_a_target_with_an_edge_of_three_faces_is_measured_by_the_heat_method(caplog):
    # MMP (pygeodesic) crashed the process on such a target: a remeshed humanoid with two of them.
    from ltmg_core.evaluate import landmark_errors
    from ltmg_core.geodesics import sqrt_area

    V, F = grid(21, size=2.0)
    i, j = F[205, 0], F[205, 1]  # an inner edge: two faces already
    V = np.vstack([V, (V[i] + V[j]) / 2 + [0.0, 0.0, 0.3]])  # a fin standing on the edge (i, j)
    F = np.vstack([F, [i, j, len(V) - 1]])
    face, bary = 150, np.array([0.2, 0.3, 0.5])
    truth, mirror = 160, 220  # inner vertices (the heat method is least accurate at corners)
    with caplog.at_level("WARNING"):
        strict, forgiven = landmark_errors(V, F, [(face, bary)], np.array([truth]), np.array([mirror]), "fin.obj")
    assert "fin.obj: 1 edges are shared by three or more faces" in caplog.text
    p = bary @ V[F[face]]
    straight = np.linalg.norm(V[[truth, mirror]] - p, axis=1) / sqrt_area(V, F)
    np.testing.assert_allclose(strict, straight[0], rtol=0.05)  # the heat method on a plane: within 5%
    np.testing.assert_allclose(forgiven, straight.min(), rtol=0.05)


def test_a_folder_of_poses_in_any_format_is_a_family_in_natural_order(tmp_path, caplog):
    # The poses directly in the folder given (not only in folders below it), .off as well as
    # .obj, named without zero padding; a mesh of another triangulation has no truth there.
    V, F = creature(3)
    for i in (1, 2, 10):
        write_off(tmp_path / f"frame{i}.off", bent(V, 0.1 * i), F)
    Vo, Fo = icosphere(2)
    write_obj(tmp_path / "other.obj", Vo, Fo)
    [case] = detect_cases(str(tmp_path))
    assert case.kind == "poses" and case.set_name == tmp_path.name
    assert [p.split("/")[-1] for p in [case.source, *case.targets]] == ["frame1.off", "frame2.off", "frame10.off"]
    np.testing.assert_array_equal(case.mirror, _mirror_partners(V))
    assert "other.obj" in caplog.text and "no ground truth" in caplog.text


def test_two_families_in_one_folder_are_told_apart_by_their_triangulation(tmp_path):
    V, F = creature(3)
    Vs, Fs = icosphere(2)
    for i in range(3):
        write_obj(tmp_path / f"creature_{i}.obj", bent(V, 0.2 * i), F)
        write_obj(tmp_path / f"ball_{i}.obj", Vs * (1.0 + 0.1 * i), Fs)
    cases = detect_cases(str(tmp_path))
    assert [c.set_name for c in cases] == [f"{tmp_path.name}/ball_0", f"{tmp_path.name}/creature_0"]
    assert [c.targets[-1].split("/")[-1] for c in cases] == ["ball_2.obj", "creature_2.obj"]


def test_a_tosca_style_folder_without_pairs_or_mirror_truth_takes_each_class_in_order(tmp_path):
    V, F = creature(3)
    (tmp_path / "corres").mkdir()
    for name in ("wolf0", "wolf2", "wolf10", "wolf1", "puma3", "puma7"):
        write_off(tmp_path / f"{name}.off", V, F)
        np.savetxt(tmp_path / "corres" / f"{name}.vts", np.arange(1, len(V) + 1), fmt="%d")
    write_off(tmp_path / "wolf5.off", V, F)  # no truth: not a case
    cases = detect_cases(str(tmp_path))
    names = [[p.split("/")[-1] for p in [c.source, *c.targets]] for c in cases]
    assert names == [["puma3.off", "puma7.off"], ["wolf0.off", "wolf1.off", "wolf2.off"]]
    truth, mirror = target_truth(cases[0], cases[0].targets[0], np.array([4, 2]))
    np.testing.assert_array_equal(truth, [4, 2])
    assert mirror is None  # no .sym.vts: flip-forgiven errors are the strict ones
    # Pairs listed with their files' extensions are the same shapes and classes.
    (tmp_path / "test_pairs.txt").write_text("wolf2.off\twolf10.off\nwolf2.off\twolf0.off\npuma7.off\tpuma3.off\n")
    names = [[p.split("/")[-1] for p in [c.source, *c.targets]] for c in detect_cases(str(tmp_path))]
    assert names == [["wolf2.off", "wolf10.off", "wolf0.off"], ["puma7.off", "puma3.off"]]


def test_a_folder_without_ground_truth_says_what_it_looks_for(tmp_path):
    V, F = creature(3)
    write_obj(tmp_path / "lone.obj", V, F)
    with pytest.raises(LtmgError, match=r"corres/NAME\.vts.*sharing one triangulation"):
        detect_cases(str(tmp_path))
