"""A mesh's other connected parts: found, ranked, paired with a target's, landmarks snapped to them."""

import numpy as np
import pytest
from shapes import icosphere

from ltmg_core import NamedPoint, clean_mesh
from ltmg_core.errors import LandmarkFileError
from ltmg_core.inputs import snap_landmarks
from ltmg_core.parts import ambiguous_ranks, corresponding_parts, other_parts, parts_mesh


def spheres(radii, spacing=10.0, subdivisions=None):
    """Icospheres of the given radii side by side, as one mesh cleaned (the first the largest)."""
    subdivisions = subdivisions or [2] * len(radii)
    parts = [icosphere(k, r) for k, r in zip(subdivisions, radii, strict=True)]
    V = np.vstack([S + np.array([spacing * i, 0.0, 0.0]) for i, (S, _) in enumerate(parts)])
    offsets = np.cumsum([0] + [len(S) for S, _ in parts[:-1]])
    F = np.vstack([G + o for (_, G), o in zip(parts, offsets, strict=True)])
    return clean_mesh(V, F)


def test_other_parts_are_ranked_by_area_with_their_shares_and_specks_left_out():
    # Areas go as r^2: 4 : 1 : 0.25 : 0.0016, so shares 4/5.2516 ... of the whole.
    V, F, report = spheres([2.0, 1.0, 0.5, 0.04])
    parts = other_parts((V, F), report.dropped_parts)
    total = 4.0 + 1.0 + 0.25 + 0.0016
    assert [p.rank for p in parts] == [1, 2]  # the 0.04 speck is 0.03% of the area: debris
    np.testing.assert_allclose([p.share for p in parts], [1.0 / total, 0.25 / total], rtol=1e-12)
    np.testing.assert_allclose(parts[0].V.mean(axis=0), [10.0, 0.0, 0.0], atol=1e-12)  # the radius-1 sphere
    np.testing.assert_allclose(np.linalg.norm(parts[1].V - [20.0, 0.0, 0.0], axis=1), 0.5, rtol=1e-12)
    assert len(parts[0].F) == len(icosphere(2)[1])
    assert other_parts((V, F), None) == [] and parts_mesh([]) is None
    Vp, Fp = parts_mesh(parts)  # as shown: both spheres, the second's faces after the first's vertices
    assert len(Vp) == len(parts[0].V) + len(parts[1].V) and np.array_equal(Fp[len(parts[0].F):].min(), len(parts[0].V))
    np.testing.assert_array_equal(Vp[Fp], np.vstack([parts[0].V[parts[0].F], parts[1].V[parts[1].F]]))


def test_a_target_part_corresponds_by_triangulation_first_then_by_rank_when_its_share_is_close():
    V, F, report = spheres([2.0, 1.0, 0.9])
    source = other_parts((V, F), report.dropped_parts)
    # The frame of a rig: the same triangulation, each part at its place in the file, moved and
    # resized (a sphere of radius 1.2 has the triangulation of the one of radius 1).
    Vt, Ft, rt = spheres([2.0, 1.2, 1.1], spacing=12.0)
    frame = other_parts((Vt, Ft), rt.dropped_parts)
    assert corresponding_parts(source, frame) == {1: (frame[0], True), 2: (frame[1], True)}
    # Another specimen (other triangulations): by rank, the largest with the largest (the share
    # of the radius-1.2 sphere, 1.44 / 7.65 of the area, is 1.09x the source's 1 / 5.81).
    Vt, Ft, rt = spheres([2.0, 1.1, 1.2], spacing=12.0, subdivisions=[2, 3, 3])
    other = other_parts((Vt, Ft), rt.dropped_parts)
    paired = corresponding_parts(source, other)
    assert [(r, c.rank, carried) for r, (c, carried) in paired.items()] == [(1, 1, False), (2, 2, False)]
    assert np.isclose(paired[1][0].V[:, 0].mean(), 24.0)
    # The parts in another order in the file, with their triangulations: the place in the file
    # decides, whatever the size now (the radius-1 sphere's part is the second largest here).
    Vt, Ft, rt = spheres([2.0, 1.1, 1.2], spacing=12.0)
    swapped = other_parts((Vt, Ft), rt.dropped_parts)
    assert {r: (c.rank, carried) for r, (c, carried) in corresponding_parts(source, swapped).items()} == {
        1: (2, True), 2: (1, True)}
    # A target part taken by its triangulation is not given to another source part by rank: the
    # source's part 2 (radius 0.8) has no partner then, though the target's part 2 has its rank.
    Vs, Fs, rs = spheres([2.0, 1.0, 0.8])
    Vt, Ft, rt = spheres([2.0, 0.95, 1.0], subdivisions=[2, 2, 3])
    paired = corresponding_parts(other_parts((Vs, Fs), rs.dropped_parts), other_parts((Vt, Ft), rt.dropped_parts))
    assert {r: (c.rank, carried) for r, (c, carried) in paired.items()} == {1: (2, True)}
    # A target whose first other part has 2.25x the radius-1 sphere's area (radius 1.5): none.
    Vt, Ft, rt = spheres([2.0, 1.5], subdivisions=[2, 3])
    assert corresponding_parts(source[:1], other_parts((Vt, Ft), rt.dropped_parts)) == {}
    assert corresponding_parts(source, []) == {}


def test_parts_of_nearly_the_same_size_are_named_as_ambiguous():
    V, F, report = spheres([2.0, 1.0, 0.97, 0.5])
    parts = other_parts((V, F), report.dropped_parts)
    assert ambiguous_ranks(parts) == {1, 2}  # 0.94 of the area of part 1; part 3 is a quarter
    V, F, report = spheres([2.0, 1.0, 0.9])
    assert ambiguous_ranks(other_parts((V, F), report.dropped_parts)) == set()  # 0.81: told apart


def test_landmarks_are_snapped_to_the_closest_part_and_refused_on_debris():
    V, F, report = spheres([2.0, 1.0, 0.04])
    parts = other_parts((V, F), report.dropped_parts)
    points = [NamedPoint("a", (2.0, 0.0, 0.0)), NamedPoint("b", (10.0, 0.0, 1.0)), NamedPoint("c", (9.0, 0.0, 0.0))]
    lms = snap_landmarks(V, F, points, parts=parts)
    assert [lm.part for lm in lms] == [0, 1, 1]
    for lm, p in zip(lms, points, strict=True):
        assert np.linalg.norm(lm.point.xyz - p.xyz) < 0.01  # on the sphere (the mesh's chords are short)
    assert np.all(parts[0].F[lms[1].point.face] >= 0) and lms[1].point.face < len(parts[0].F)
    # Without the parts (the app), every point goes to the largest part, or is refused as on a part.
    with pytest.raises(LandmarkFileError, match="separate part of the mesh, not on its largest"):
        snap_landmarks(V, F, points, dropped=report.dropped_parts)
    with pytest.raises(LandmarkFileError, match="smaller than 1% of its area"):
        snap_landmarks(V, F, [NamedPoint("d", (20.04, 0.0, 0.0))], dropped=report.dropped_parts, parts=parts)


def test_a_meshs_parts_are_numbered_as_one_mesh_after_its_largest_part():
    """The largest part's vertices and faces first, then each other part's by rank: a point of
    the whole mesh goes to its part's own numbering and back, and a result computed between
    two parts comes back with its answer, alternatives and graph in the whole meshes' numbering."""
    from ltmg_core import SurfacePoint
    from ltmg_core.parts import PartNumbering, result_from_parts
    from ltmg_core.transfer import LandmarkResult

    V, F, report = spheres([2.0, 1.0, 0.5])
    parts = other_parts((V, F), report.dropped_parts)
    numbering = PartNumbering(len(V), len(F), tuple(parts))
    m = len(F)  # 320 faces per sphere at 2 subdivisions, 162 vertices
    np.testing.assert_array_equal(numbering.face_starts, [0, m, 2 * m])
    np.testing.assert_array_equal(numbering.vertex_starts, [0, len(V), 2 * len(V)])
    Vw, Fw = numbering.whole(V, F)
    np.testing.assert_array_equal(Vw[Fw[m + 5]], parts[0].V[parts[0].F[5]])
    np.testing.assert_array_equal(Vw[Fw[2 * m + 7]], parts[1].V[parts[1].F[7]])
    assert [numbering.part_of(f) for f in (0, m - 1, m, 2 * m - 1, 2 * m)] == [0, 0, 1, 1, 2]
    point = SurfacePoint.on(Vw, Fw, 2 * m + 7, [0.2, 0.3, 0.5])
    rank, local = numbering.to_part(point)
    assert (rank, local.face) == (2, 7)
    np.testing.assert_allclose(local.xyz, SurfacePoint.on(parts[1].V, parts[1].F, 7, [0.2, 0.3, 0.5]).xyz)
    assert numbering.from_part(rank, local).face == point.face
    assert PartNumbering(len(V), len(F)).whole(V, F)[1] is F  # no other parts: the mesh itself
    # A result from the source's part 2 to a target's part 1 (the same spheres here).
    on_part = SurfacePoint.on(parts[0].V, parts[0].F, 3, [1.0, 0.0, 0.0])
    res = LandmarkResult("a", on_part, 0.5, graph_source=np.array([0, 4]), graph_target=np.array([1]),
                         alternatives=((on_part, 0.2, "mirror"),))
    whole = result_from_parts(res, numbering, 2, numbering, 1)
    assert whole.point.face == m + 3 and whole.alternatives[0][0].face == m + 3 and whole.confidence == 0.5
    np.testing.assert_array_equal(whole.graph_source, [2 * len(V), 2 * len(V) + 4])
    np.testing.assert_array_equal(whole.graph_target, [len(V) + 1])
    failed = result_from_parts(LandmarkResult("b", None, 0.0, status="no"), numbering, 2, numbering, 1)
    assert failed.point is None and failed.status == "no"


def test_what_the_cli_and_the_app_say_of_a_part():
    """The statuses both give a landmark on another part: which part, and why it failed."""
    from ltmg_core.errors import TransferError
    from ltmg_core.parts import check_transferable, no_corresponding_part, part_status

    V, F, report = spheres([2.0, 1.0, 0.5], subdivisions=[2, 2, 0])
    big, coarse = other_parts((V, F), report.dropped_parts)
    place = "the source's part 1 (19% of the mesh's area)"
    assert no_corresponding_part(big) == f"no part of this mesh corresponds to {place}"
    assert part_status("ok", big) == "ok"
    assert part_status("no feature points", big) == f"on {place}: no feature points"
    check_transferable(big, big)  # 162 vertices each
    with pytest.raises(TransferError, match="fewer than 100 vertices"):
        check_transferable(big, coarse)  # an icosahedron: 12
