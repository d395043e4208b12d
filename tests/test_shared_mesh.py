"""Targets with the source's triangulation (animation frames, template registrations): landmarks
are carried on their faces and barycentric coordinates, exactly, without preparing anything."""

import csv

import numpy as np
from conftest import SAMPLE
from shapes import bent, creature, grid, write_off

from ltmg_core import (
    Landmark,
    Params,
    PreparedMesh,
    SurfacePoint,
    TargetResult,
    iter_transfer,
    prepare_mesh,
    read_mesh,
    transfer,
)
from ltmg_core.cli import main as cli_main
from ltmg_core.inputs import load_landmarks
from ltmg_core.shared_mesh import carry_point, same_triangulation


def test_same_triangulation_needs_the_same_faces_in_the_same_order():
    V, F = grid(5)
    W = bent(V)
    assert same_triangulation(V, F, W, F.copy())
    rotated = F.copy()
    rotated[3] = rotated[3][[1, 2, 0]]  # the same triangle, its corners listed from another one
    assert not same_triangulation(V, F, W, rotated)
    assert not same_triangulation(V, F, W, F[::-1])
    assert not same_triangulation(V, F, np.vstack([W, [[9.0, 9.0, 9.0]]]), F)  # one more vertex
    assert not same_triangulation(V, F, W, F[:-1])


def test_carried_point_keeps_face_and_barycentric_coordinates():
    V, F = grid(5)
    W = bent(V, 0.8)
    p = SurfacePoint.on(V, F, 7, [0.2, 0.5, 0.3])
    q = carry_point(p, W, F)
    assert q.face == 7
    np.testing.assert_array_equal(q.bary, p.bary)
    np.testing.assert_allclose(q.xyz, 0.2 * W[F[7, 0]] + 0.5 * W[F[7, 1]] + 0.3 * W[F[7, 2]], atol=1e-15)


def _creature_case():
    V, F = creature(3)
    rng = np.random.default_rng(0)
    faces = rng.choice(len(F), 6, replace=False)
    bary = rng.dirichlet(np.ones(3), 6)
    lms = [Landmark(f"L{i}", SurfacePoint.on(V, F, f, b)) for i, (f, b) in enumerate(zip(faces, bary, strict=True))]
    return V, F, lms


def test_iter_transfer_carries_a_frame_and_prepares_nothing_for_it():
    V, F, lms = _creature_case()
    W = bent(V, 0.6)
    events = list(iter_transfer((V, F), lms, [(W, F), (W * 2.0, F)], Params(), names=["frame", "frame x2"]))
    assert not [e for e in events if isinstance(e, PreparedMesh)]  # neither the source nor the frames
    results = [e for e in events if isinstance(e, TargetResult)]
    assert [r.name for r in results] == ["frame", "frame x2"]
    for r, scale in zip(results, (1.0, 2.0), strict=True):
        assert r.shared_triangulation and r.error is None
        for lm, res in zip(lms, r.landmarks, strict=True):
            assert res.status == "ok" and res.confidence == 1.0 and res.point.face == lm.point.face
            np.testing.assert_allclose(res.point.xyz, scale * (lm.point.bary @ W[F[lm.point.face]]), atol=1e-12)


def test_shared_triangulation_off_transfers_the_frame_geometrically():
    V, F, lms = _creature_case()
    W = bent(V, 0.6)
    events = list(iter_transfer((V, F), lms, [(W, F)], Params(shared_triangulation=False)))
    prepared = [e for e in events if isinstance(e, PreparedMesh)]
    assert len(prepared) == 2  # the source and the frame
    (result,) = [e for e in events if isinstance(e, TargetResult)]
    assert not result.shared_triangulation
    assert all(res.confidence < 1.0 for res in result.landmarks if res.point is not None)
    # the geometric answers are near the exact ones (this 642-vertex creature is coarse: median
    # 0.064 sqrt(area) measured), not equal to them
    exact = np.array([lm.point.bary @ W[F[lm.point.face]] for lm in lms])
    got = np.array([res.point.xyz for res in result.landmarks])
    gap = np.linalg.norm(got - exact, axis=1) / prepared[1].scale
    assert np.median(gap) < 0.1 and gap.min() > 1e-9


def _bent_copy(V):
    """The sample cat in another pose: the same vertices and faces, bent along its body."""
    centre, size = V.mean(0), np.ptp(V, axis=0).max()
    return bent((V - centre) * (4.0 / size), 0.4) * (size / 4.0) + centre


def test_cli_keeps_landmarks_on_a_frame_and_says_so(tmp_path, capsys):
    src, lms_path = str(SAMPLE / "cat0.off"), str(SAMPLE / "cat0_landmarks.csv")
    V, F, _ = read_mesh(src)
    W = _bent_copy(V)
    frame = tmp_path / "frame.off"
    write_off(frame, W, F)
    other = str(SAMPLE / "cat10.off")
    out = tmp_path / "out.csv"
    assert cli_main(["transfer", src, lms_path, str(frame), other, "-o", str(out)]) == 0
    assert "1 target(s) have the source's triangulation" in capsys.readouterr().err
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    lms = load_landmarks(lms_path, V, F)
    on_frame = [r for r in rows if r["target"] == str(frame)]
    assert [r["label"] for r in on_frame] == [lm.label for lm in lms]
    Wr, Fr, _ = read_mesh(frame)
    for r, lm in zip(on_frame, lms, strict=True):
        assert int(r["face"]) == lm.point.face and float(r["confidence"]) == 1.0 and r["status"] == "ok"
        xyz = np.array([float(r[c]) for c in "xyz"])
        np.testing.assert_allclose(xyz, lm.point.bary @ Wr[Fr[lm.point.face]], rtol=0, atol=1e-6 * np.ptp(W))
    assert all(float(r["confidence"]) < 1.0 for r in rows if r["target"] == other)  # transferred

    geo = tmp_path / "geo.csv"
    assert cli_main(["transfer", src, lms_path, str(frame), "-o", str(geo), "--geometric"]) == 0
    assert "triangulation" not in capsys.readouterr().err
    with open(geo) as fh:
        moved = [np.array([float(r[c]) for c in "xyz"]) for r in csv.DictReader(fh)]
    exact = np.array([lm.point.bary @ Wr[Fr[lm.point.face]] for lm in lms])
    gap = np.linalg.norm(np.array(moved) - exact, axis=1) / np.sqrt(_area(Wr, Fr))
    assert np.median(gap) < 0.05 and gap.max() > 1e-6


def _area(V, F):
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()


def test_a_source_prepared_on_a_proxy_is_compared_and_carried_at_full_resolution():
    V, F = creature(4)  # 2562 vertices, prepared on a ~1500-vertex proxy
    params = Params(proxy_vertices=1500)
    source = prepare_mesh(V, F, params, "source")
    assert source.proxy is not None and len(source.V) < len(V)
    assert source.full_mesh[0] is source.proxy.V and np.array_equal(source.full_mesh[1], F)
    W = bent(V, 0.6)
    lms = [Landmark(f"L{i}", SurfacePoint.on(V, F, f, [0.5, 0.25, 0.25])) for i, f in enumerate((3, 900, 4000))]
    (result,) = transfer(source, lms, [(W, F)], params)
    assert result.shared_triangulation
    for lm, res in zip(lms, result.landmarks, strict=True):
        assert res.point.face == lm.point.face
        np.testing.assert_allclose(res.point.xyz, lm.point.bary @ W[F[lm.point.face]], atol=1e-12)


def test_cli_carries_landmarks_of_a_source_without_feature_points_to_its_frames(tmp_path, capsys):
    from shapes import icosphere, write_obj

    V, F = icosphere(3)  # no tips: nothing to transfer from
    src, frame, other = tmp_path / "ball.obj", tmp_path / "squashed.obj", tmp_path / "other.obj"
    write_obj(src, V, F)
    write_obj(frame, V * [1.0, 1.0, 0.6], F)  # the same ball squashed: its triangulation
    write_obj(other, *icosphere(2))
    lms = tmp_path / "lms.csv"
    lms.write_text("label,x,y,z\ntop,0,0,1\nside,1,0,0\n")
    out = tmp_path / "out.csv"
    missing = tmp_path / "missing.obj"
    assert cli_main(["transfer", str(src), str(lms), str(frame), str(other), str(missing), "-o", str(out)]) == 3
    assert "only the targets with its triangulation" in capsys.readouterr().err
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    carried = {r["label"]: np.array([float(r[c]) for c in "xyz"]) for r in rows if r["target"] == str(frame)}
    np.testing.assert_allclose(carried["top"], [0, 0, 0.6], atol=1e-6)
    np.testing.assert_allclose(carried["side"], [1, 0, 0], atol=1e-6)
    assert all("no feature points" in r["status"] for r in rows if r["target"] == str(other))
    assert all("no such file" in r["status"] for r in rows if r["target"] == str(missing))
    # no target with its triangulation: refused as before (exit 2, no file)
    assert cli_main(["transfer", str(src), str(lms), str(other), "-o", str(tmp_path / "none.csv")]) == 2
    assert not (tmp_path / "none.csv").exists()
