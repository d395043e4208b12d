"""Mirrored patches of a map: found by the turning sense, turned back with the source's symmetry
(or the target's)."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import SAMPLE, shared_tosca_pair, vts
from scipy.spatial import cKDTree
from shapes import bent, creature

from ltmg_core import Params, prepare_mesh, read_mesh
from ltmg_core.descriptor import grid_samples
from ltmg_core.map_repair import source_symmetry
from ltmg_core.map_samples import refinement_samples, sample_fits, source_anchors
from ltmg_core.mesh import face_normals, vertex_normals
from ltmg_core.orientation import face_gradient_basis, triple_orientation, vertex_gradient_operator
from ltmg_core.spectral import nearest_columns
from ltmg_core.symmetry import map_orientation, mirror_copy, mirrored, mirrored_samples, sample_turning, torn_parts
from ltmg_core.transfer import TargetSession


@pytest.fixture(scope="module")
def creatures():
    """The mirror-symmetric creature, its bent pose (same triangulation), and its mirror map."""
    params = Params()
    V, F = creature(4)
    W = bent(V)
    mirror = np.array([np.argmin(np.linalg.norm(V - v * [1, -1, 1], axis=1)) for v in V])
    return params, prepare_mesh(V, F, params, "creature"), prepare_mesh(W, F, params, "bent"), mirror


def test_a_right_map_keeps_the_turning_sense_and_its_mirror_reverses_it(creatures):
    _, source, target, mirror = creatures
    samples = np.arange(0, len(source.V), 3)
    P_s, N_s = source.V[samples], source.vertex_normals[samples]
    right = map_orientation(P_s, target.V[samples], N_s, target.vertex_normals[samples])
    wrong = map_orientation(P_s, target.V[mirror[samples]], N_s, target.vertex_normals[mirror[samples]])
    assert right > 0.9 and wrong < 0.1


def test_the_mirrored_patch_of_a_map_is_found(creatures):
    _, source, target, mirror = creatures
    samples = np.arange(0, len(source.V), 2)
    head = source.V[samples, 0] > 0.7  # the head and front legs, 18% of the surface
    images = np.where(head, mirror[samples], samples)  # right on the body, mirrored on the front
    P_s = source.V[samples]
    turning = sample_turning(P_s, target.V[images], source.vertex_normals[samples], target.vertex_normals[images])
    neighbourhoods = cKDTree(P_s).query(P_s, k=40)[1]
    patch = mirrored_samples(turning, neighbourhoods, 0.35)
    inside = head & head[neighbourhoods].all(axis=1)  # away from the border, where both sides are seen
    assert inside.sum() > 50 and np.mean(patch[inside]) > 0.95
    assert np.mean(patch[head]) > 0.6
    assert np.mean(patch[~head]) < 0.02


def test_the_mirror_copy_is_the_same_surface_with_outward_normals():
    V, F = creature(2)
    Vm, Fm = mirror_copy(V, F)
    np.testing.assert_allclose(face_normals(Vm, Fm), face_normals(V, F) * [-1, 1, 1], atol=1e-12)
    edges = lambda X, G: np.linalg.norm(X[G] - X[np.roll(G, 1, axis=1)], axis=2)  # noqa: E731
    np.testing.assert_allclose(np.sort(edges(Vm, Fm), axis=1), np.sort(edges(V, F), axis=1))
    assert np.all(np.einsum("ij,ij->i", vertex_normals(Vm, Fm), Vm) > 0)  # a star-shaped body: outwards


def test_the_mirrored_prepared_mesh_is_what_preparing_the_mirror_copy_gives(creatures):
    _, source, _, _ = creatures
    copy = mirrored(source)
    V, F = mirror_copy(source.V, source.F)
    np.testing.assert_array_equal(copy.V, V)
    np.testing.assert_array_equal(copy.F, F)
    np.testing.assert_allclose(copy.vertex_normals, vertex_normals(V, F), atol=1e-12)
    np.testing.assert_allclose(copy.face_normals, face_normals(V, F), atol=1e-12)
    np.testing.assert_allclose(copy.face_gradients, face_gradient_basis(V, F), atol=1e-12)
    assert abs(copy.gradient_operator - vertex_gradient_operator(V, F)).max() < 1e-12
    recomputed = triple_orientation(copy.feature_fields, copy.gradient_operator, copy.vertex_normals,
                                    grid_samples(V, Params().descriptor_max_samples))
    sure = np.abs(recomputed) > 0.3
    assert sure.sum() > 20 and np.all(np.sign(copy.orientation[sure]) == np.sign(recomputed[sure]))
    assert copy.cache is not source.cache and copy.feature_fields is source.feature_fields


def test_the_source_symmetry_sends_each_point_to_its_mirror_image(creatures):
    params, source, _, mirror = creatures
    symmetry = source_symmetry(source, params)
    assert symmetry is not None
    gap = np.linalg.norm(source.V[symmetry] - source.V[mirror], axis=1) / source.scale
    # Measured: median 0.005, 99% within 0.03 (units of sqrt(area)).
    assert np.median(gap) < 0.02 and np.mean(gap < 0.05) > 0.95
    assert source_symmetry(source, params) is symmetry  # cached on the source


def test_on_a_real_cat_the_symmetry_matches_the_mirror_truth():
    params = Params()
    V, F, _ = read_mesh(SAMPLE / "cat0.off")
    source = prepare_mesh(V, F, params, "cat0")
    symmetry = source_symmetry(source, params)
    truth, mirrored = vts("cat0")[::25], vts("cat0", sym=True)[::25]
    gap = np.array([source.solver.from_vertex(int(b))[symmetry[a]] for a, b in zip(truth, mirrored, strict=True)])
    gap /= source.scale
    # Measured: mean 0.003, 99.4% within 0.05 (heat-method distances); a vertex itself is 0.2 away.
    assert np.mean(gap) < 0.01 and np.mean(gap < 0.05) > 0.97


@pytest.mark.parametrize("symmetric_source", [True, False], ids=["source symmetry", "target symmetry"])
def test_a_map_mirrored_on_the_head_is_turned_back_and_a_right_one_is_left_alone(creatures, symmetric_source):
    params, source, target, mirror = creatures
    if not symmetric_source:
        # A source without a clean symmetry (a pose bent differently on its two sides): the
        # repair falls back on the target's.
        source = replace(source, cache={("symmetry", params.symmetry_distortion, params.symmetry_mirrored_share): None})
        assert source_symmetry(source, params) is None
    session = TargetSession(source, target, params)
    src = source_anchors(source, params)
    tsamp = refinement_samples(target, params.zoomout_target_samples)
    assert np.array_equal(tsamp, np.arange(len(target.V)))  # so sample i of the target is vertex i
    k = params.spectral_k
    fits = sample_fits(source, src.samples, k)

    def fitted(images):
        return fits.fit(k, target.basis[tsamp][images, :k])

    right = src.samples.copy()
    C = fitted(right)
    assert session._repair_mirrored(src, tsamp, C, right)[1] is right and session.repaired_share == 0.0

    front = source.V[src.samples, 0] > 0.7
    wrong = np.where(front, mirror[src.samples], src.samples)
    _, repaired = session._repair_mirrored(src, tsamp, fitted(wrong), wrong)
    assert session.repaired_share > 0.5 * front.mean()
    P_s = source.V[src.samples]
    inside = front & front[cKDTree(P_s).query(P_s, k=params.mirror_neighbours)[1]].all(axis=1)
    lateral = np.abs(P_s[:, 1]) > 0.3  # off the symmetry plane, where the sides are far apart
    W = target.V

    def right_side(which):
        image, truth, other = W[tsamp[repaired[which]]], W[src.samples[which]], W[mirror[src.samples[which]]]
        return np.mean(np.linalg.norm(image - truth, axis=1) < np.linalg.norm(image - other, axis=1))

    # Measured: all of the patch's interior back on its side, half of the front (from none): the
    # cut across the body is a wide border, where neighbourhoods see both sides (a turned head's
    # border is its neck).
    assert right_side(inside & lateral) > 0.9
    assert right_side(front & lateral) > 0.4


def test_a_repairs_restarts_refined_at_once_are_the_maps_refined_one_by_one(creatures):
    # MapSession._refine_all: a mirrored patch's two restarts, refined in two threads at once,
    # must be the refinements each gets alone (shared out in halves), to the bit.
    params, source, target, mirror = creatures
    session = TargetSession(source, target, params)
    src = source_anchors(source, params)
    tsamp = refinement_samples(target, params.zoomout_target_samples)
    front = source.V[src.samples, 0] > 0.7
    starts = [src.samples.copy(), np.where(front, mirror[src.samples], src.samples)]
    one_by_one = [session._refine_full(src, tsamp, start) for start in starts]
    at_once = session._refine_all(src, tsamp, starts)
    assert not np.array_equal(one_by_one[0][1], one_by_one[1][1])
    for (C, images), (C2, images2) in zip(one_by_one, at_once, strict=True):
        assert np.array_equal(C, C2) and np.array_equal(images, images2)


def test_torn_parts_are_the_blocks_a_map_sends_away_from_their_neighbours():
    g = np.arange(10.0)
    P = np.array([(x, y, 0.0) for x in g for y in g])
    block = (P[:, 0] >= 7) & (P[:, 1] >= 7)  # a 3 x 3 corner of the 10 x 10 grid
    Q = P * 1.5 + np.where(block[:, None], [0.0, 0.0, 40.0], 0.0)  # stretched, the corner lifted away
    parts = torn_parts(P, Q)
    assert np.all(parts[~block] == 0) and np.all(parts[block] == 1)
    assert np.all(torn_parts(P, P * 1.5) == 0)  # a uniform stretch by less than 3 tears nothing


def _left_front_leg(creatures):
    """A session on the creatures, its anchors, target samples, basis size, fits, and the
    samples on the left front leg."""
    params, source, target, _ = creatures
    # The creature's front legs are only 2.5-4 sample spacings apart at their roots (a dog's,
    # 10 and more), so a tear is a stretch of 2 here.
    params = params.replace(torn_stretch=2.0)
    session = TargetSession(source, target, params)
    src = source_anchors(source, params)
    tsamp = refinement_samples(target, params.zoomout_target_samples)
    k = params.spectral_k
    axis = np.array([0.5, 0.6, -0.6]) / np.linalg.norm([0.5, 0.6, -0.6])
    leg = source.V[src.samples] @ axis > 1.15
    return session, src, tsamp, k, sample_fits(source, src.samples, k), leg


def test_a_leg_sent_to_the_other_leg_is_sent_back(creatures):
    _, source, target, mirror = creatures
    session, src, tsamp, k, fits, leg = _left_front_leg(creatures)
    params = session.params
    assert np.all(torn_parts(source.V[src.samples], target.V[src.samples], stretch=2.0) == 0)  # the right map
    P = source.V[src.samples]
    assert 0.015 < leg.mean() < 0.05
    wrong = np.where(leg, mirror[src.samples], src.samples)  # on the right front leg, torn from the body
    assert np.all(torn_parts(P, target.V[tsamp[wrong]], stretch=params.torn_stretch)[leg] > 0)
    _, repaired = session._repair_torn(src, tsamp, fits.fit(k, target.basis[tsamp][wrong, :k]), wrong)
    assert session.repaired_share >= leg.mean()
    W = target.V
    right_side = np.linalg.norm(W[tsamp[repaired[leg]]] - W[src.samples[leg]], axis=1) < np.linalg.norm(
        W[tsamp[repaired[leg]]] - W[mirror[src.samples[leg]]], axis=1)
    assert right_side.mean() > 0.9


def test_a_cat_whose_turned_head_was_mirrored_gets_it_back(shared_dir):
    """TOSCA cat0 -> cat6: the map mirrors the turned head (its ears exchanged)."""
    from test_pipeline import _errors

    params = Params()
    source, target, plans, truth = shared_tosca_pair(shared_dir, "cat0", "cat6", 60, params)
    errors = {}
    for repair in (False, True):
        p = params.replace(mirror_repair=repair)
        session = TargetSession(source, target, p)
        errors[repair] = _errors(target, [session.transfer(plan) for plan in plans], truth)
    assert session.repaired_share > 0.1
    # Measured on 100 landmarks: within 0.05 78 -> 84%, max error 0.23 -> 0.08.
    assert errors[True].max() < 0.12 < errors[False].max()
    assert np.mean(errors[True] <= 0.05) >= np.mean(errors[False] <= 0.05) + 0.03


def test_a_turn_back_that_tears_the_map_apart_is_refused(shared_dir, caplog):
    """TOSCA dog1 -> dog6: the map mirrors 9% of the samples; turned back by the symmetry, that
    patch keeps its turning sense, but the map then tears off 44% of the samples (and the torn
    repair after it sends them to the other side: 73 -> 57% of 100 landmarks within 0.05)."""
    from test_pipeline import _errors

    params = Params()
    source, target, plans, truth = shared_tosca_pair(shared_dir, "dog1", "dog6", 60, params)
    session = TargetSession(source, target, params)
    with caplog.at_level("DEBUG", logger="ltmg_core.map_repair"):
        errors = _errors(target, [session.transfer(plan) for plan in plans], truth)
    assert "more than the patch: not kept" in caplog.text
    assert session.repaired_share == 0.0
    # Measured on these 60: 77% within 0.05, max 0.20 (with the repairs: 63%, max 0.76).
    assert np.mean(errors <= 0.05) >= 0.72 and errors.max() < 0.3


def test_a_paw_that_only_looks_torn_stays_where_its_shape_is(shared_dir):
    """TOSCA cat3 -> cat6: the map holds cat3's raised forepaw apart from the body at the wrist,
    but had it right; placed from its distances to the body (which this pose changes), its wave
    kernel signature would differ 12 times more, so it stays."""
    from test_pipeline import _errors

    errors, shares = {}, {}
    for ratio in (Params().torn_descriptor_ratio, np.inf):
        params = Params(torn_descriptor_ratio=ratio)
        source, target, plans, truth = shared_tosca_pair(shared_dir, "cat3", "cat6", 60, params)
        session = TargetSession(source, target, params)
        errors[ratio] = _errors(target, [session.transfer(plan) for plan in plans], truth)
        shares[ratio] = session.repaired_share
    kept, moved = errors.values()
    assert shares[np.inf] > 0.02 and shares[Params().torn_descriptor_ratio] == 0.0
    # Measured on these 60: 77% within 0.05, max 0.18; with the paw moved 73%, max 0.70.
    assert kept.max() < 0.3 < moved.max()
    assert np.mean(kept <= 0.05) >= np.mean(moved <= 0.05)


def test_cli_says_which_target_had_a_mirrored_part_turned_back(shared_dir, tmp_path, capsys):
    from ltmg_core.cli import main as cli_main

    root = shared_dir / "tosca-5k"
    args = [str(root / "cat0.off"), str(SAMPLE / "cat0_landmarks.csv"), str(root / "cat6.off"), str(root / "cat1.off")]
    assert cli_main(["transfer", *args, "--jobs", "1", "-o", str(tmp_path / "out.csv")]) == 0
    notes = [line for line in capsys.readouterr().err.splitlines() if "put back" in line]
    # Measured: cat6's turned head, 19% of the samples; cat1's map has no mirrored part kept.
    assert len(notes) == 1 and notes[0].startswith("ltmg: note: cat6.off: a part of its map (19% of the surface)")


def test_a_tail_sent_onto_a_leg_is_placed_back_from_the_body(creatures):
    """A part sent onto another part that is not its mirror (a far pose's tail onto a hind leg):
    the other side does not rejoin it to the body, its geodesic coordinates to the body do."""
    params, source, target, _ = creatures
    params = params.replace(torn_stretch=2.0)  # as above: the creature's parts are close at their roots
    session = TargetSession(source, target, params)
    src = source_anchors(source, params)
    tsamp = refinement_samples(target, params.zoomout_target_samples)
    k = params.spectral_k
    P = source.V[src.samples]
    tail_axis, leg_axis = np.array([-1.0, 0.0, 0.2]), np.array([-0.5, 0.6, -0.6])
    tail_axis, leg_axis = tail_axis / np.linalg.norm(tail_axis), leg_axis / np.linalg.norm(leg_axis)
    tail = P @ tail_axis > 1.15
    assert 0.01 < tail.mean() < 0.05
    # The rotation taking the tail's axis onto the left hind leg's sends each tail sample onto the leg.
    v = np.cross(tail_axis, leg_axis)
    c = float(tail_axis @ leg_axis)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    R = np.eye(3) + vx + vx @ vx / (1 + c)
    tree = cKDTree(source.V[tsamp])  # the same triangulation: a source vertex is its target image
    _, wrong = tree.query(source.V[src.samples])
    _, wrong[tail] = tree.query(P[tail] @ R.T)
    assert np.all(torn_parts(P, target.V[tsamp[wrong]], stretch=params.torn_stretch)[tail] > 0)
    C = sample_fits(source, src.samples, k).fit(k, target.basis[tsamp][wrong, :k])
    _, repaired = session._repair_torn(src, tsamp, C, wrong)
    assert session.repaired_share >= tail.mean()
    gap = np.linalg.norm(target.V[tsamp[repaired[tail]]] - target.V[src.samples[tail]], axis=1)
    assert np.mean(gap < 0.3) > 0.9  # back on the tail (their images on the leg lay 1.4 and more away)


def test_a_mesh_without_a_clean_symmetry_is_refused_before_its_map_is_refined(creatures):
    params, source, _, _ = creatures
    V = source.V.copy()
    V[V[:, 1] > 0, 1] *= 1.6  # one side wider: the mirror is no longer an isometry
    lopsided = prepare_mesh(V, source.F, params, "lopsided")
    session = TargetSession(lopsided, mirrored(lopsided), params.replace(mirror_repair=False))
    assert session.refined_map(accept_below=params.symmetry_distortion) is None
    # Refined anyway, the map is refused all the same: its coarse map distorts too much.
    assert session.refined_map().distortion > params.symmetry_distortion
    assert source_symmetry(lopsided, params) is None


def test_mirror_maps_are_scored_only_when_they_could_win():
    class Session:
        params = Params()

        def __init__(self):
            self.scored = []

        def _distortion(self, src, C):
            self.scored.append(C)
            return 0.2

    session = Session()
    candidates = [(np.inf, "m0", "coarse0"), (0.3, "m1", "coarse1")]
    mirrored_maps = {0: "C0"}
    TargetSession._score_mirrored(session, None, candidates, mirrored_maps)
    # 0.3 beats any mirror map (its distortion plus 1), by more than either margin.
    assert session.scored == [] and candidates[0][0] == np.inf and mirrored_maps == {0: "C0"}
    # A mirror map scoring 1.01 would be within the descriptor's 20% of 0.85 (not the finalists' 6%).
    candidates[1] = (0.85, "m1", "coarse1")
    TargetSession._score_mirrored(session, None, candidates, mirrored_maps)
    assert session.scored == ["C0"] and candidates[0] == (1.2, "m0", "coarse0") and mirrored_maps == {}
    only_mirrored = [(np.inf, "m0", "coarse0")]
    TargetSession._score_mirrored(session, None, only_mirrored, {0: "C1"})
    assert only_mirrored[0][0] == 1.2


def test_a_part_that_sits_where_its_distances_say_is_not_sent_to_the_other_side(creatures):
    """A part the tear test flags although the map is right there (a centaur's hand that lay by
    its flank on the source) is not restarted at its mirror, which costs the target's own
    symmetry; a leg sent onto the other leg is."""
    _, _, target, mirror = creatures
    session, src, tsamp, k, fits, leg = _left_front_leg(creatures)
    right = src.samples  # the same triangulation: a source vertex is its own image
    def body_probes(images):
        return lambda: session._body_probes(src, fits.fit(k, target.basis[images, :k]), ~leg)

    assert session._fits_where_it_is(src, tsamp, right, leg, body_probes(right))
    swapped = np.where(leg, mirror[src.samples], src.samples)
    assert not session._fits_where_it_is(src, tsamp, swapped, leg, body_probes(swapped))

    # In the repair of a torn part: the other side is tried first unless the part fits where it is.
    for fits_here, expected in ((False, ["mirror", "body"]), (True, ["body"])):
        tried = []
        session._fits_where_it_is = lambda *a, answer=fits_here, **kw: answer
        session._mirror_start = lambda *a, log=tried, **kw: log.append("mirror")
        session._body_start = lambda *a, log=tried, **kw: log.append("body")
        session._repair_torn(src, tsamp, fits.fit(k, target.basis[swapped, :k]), swapped)
        assert tried == expected


def _humanoid_head_errors(params):
    """A synthetic humanoid (benchmarks/make_humanoid.py --far: its rest pose and the high kick,
    one triangulation) and the Euclidean errors / sqrt(area) of its head vertices."""
    from ltmg_core import Landmark, SurfacePoint
    from ltmg_core.geodesics import sqrt_area
    from ltmg_core.transfer import plan_landmark

    data = np.load(Path(__file__).parent / "data" / "humanoid_kick.npz")
    F = data["faces"].astype(np.int64)
    rest, kick = data["rest"], data["kick"]
    source = prepare_mesh(rest, F, params, "rest")
    target = prepare_mesh(kick, F, params, "kick")
    session = TargetSession(source, target, params)
    head = np.flatnonzero(rest[:, 2] > 1.6)[::40]
    points = [session.transfer(plan_landmark(source, Landmark(f"h{i}", SurfacePoint.at_vertex(rest, F, v)), params))
              for i, v in enumerate(head)]
    scale = sqrt_area(kick, F)
    return np.array([np.linalg.norm(r.point.xyz - kick[v]) / scale for r, v in zip(points, head, strict=True)]), session


def test_a_head_mirrored_front_to_back_is_placed_again_from_the_body():
    # The map mirrors the head front to back (an ellipsoid with a small nose); the source's
    # left-right symmetry turns it into a half turn, which the turning test refuses; placed
    # again from its distances to the body it comes right.
    errors, session = _humanoid_head_errors(Params())
    assert session.repaired_share > 0.05
    assert np.all(errors < 0.05), np.round(errors, 3)
    without, _ = _humanoid_head_errors(Params(body_repair_gain=1.0))  # the body start never kept
    assert np.mean(without > 0.1) > 0.3, np.round(without, 3)


def test_a_body_start_finds_the_same_nearest_vertices_as_a_k_d_tree():
    # MapRepairs._body_start places each sample at the target vertex whose distances to the body
    # probes match its own best (spectral.nearest_columns, also the screens' probe images): a scan
    # in float64 must pick what an exact k-d tree picks, in the few dozen dimensions of those
    # distances and in a few, in chunks or not.
    rng = np.random.default_rng(5)
    for dims, n, q in ((48, 5000, 600), (6, 3000, 40)):
        points, queries = rng.random((dims, n)), rng.random((dims, q))
        expected = cKDTree(points.T).query(queries.T)[1]
        np.testing.assert_array_equal(nearest_columns(queries, points), expected)
        np.testing.assert_array_equal(nearest_columns(queries, points, chunk=7), expected)
    # A query at a point is that point.
    np.testing.assert_array_equal(nearest_columns(points[:, [3, 17]], points), [3, 17])
