"""The evaluation: its exact geodesic measure and its per-landmark rows."""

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
