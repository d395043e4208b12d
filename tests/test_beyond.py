"""What goes beyond the paper: the right side, alternatives, confidence, large meshes."""

import csv

import numpy as np
import pytest
from conftest import SAMPLE
from shapes import bent, creature, grid, mirror_ambiguous_plane
from test_pipeline import _errors, _landmarks_and_truth

from ltmg_core import Landmark, Params, SurfacePoint, prepare_mesh, read_mesh
from ltmg_core.cli import main as cli_main
from ltmg_core.evaluate import confidence_quality
from ltmg_core.geodesics import GeodesicSolver
from ltmg_core.localize import localize
from ltmg_core.map_samples import source_anchors
from ltmg_core.mesh import subdivide_midpoint
from ltmg_core.spectral import NearestRows
from ltmg_core.transfer import LandmarkResult, TargetSession, bootstrap_subsets, plan_landmark


def test_on_a_mirror_symmetric_shape_landmarks_land_on_their_own_side():
    V, F = creature(4)
    W = bent(V)
    mirror = np.array([np.argmin(np.linalg.norm(V - v * [1, -1, 1], axis=1)) for v in V])
    # The shape is intrinsically symmetric: the mirror keeps geodesic distances, so distances
    # alone cannot tell a left leg from a right one.
    solver = GeodesicSolver(V, F)
    a = int(np.argmax(V[:, 1]))
    np.testing.assert_allclose(solver.from_vertex(a)[mirror], solver.from_vertex(mirror[a]), atol=0.03 * 4.5)
    params = Params()
    source, target = prepare_mesh(V, F, params, "creature"), prepare_mesh(W, F, params, "bent")
    session = TargetSession(source, target, params)
    lateral = np.flatnonzero(np.abs(V[:, 1]) > 0.4)  # off the symmetry plane
    chosen = np.random.default_rng(0).choice(lateral, 30, replace=False)
    right_side, errors = 0, []
    for j, v in enumerate(chosen):
        res = session.transfer(plan_landmark(source, Landmark(f"L{j}", SurfacePoint.at_vertex(V, F, v)), params))
        q = res.point.xyz
        right_side += np.linalg.norm(q - W[v]) < np.linalg.norm(q - W[mirror[v]])
        errors.append(np.linalg.norm(q - W[v]) / target.scale)
    # Measured: 30 of 30 on the right side, median error 0.015, max 0.05 (units of sqrt(area)).
    assert right_side >= 29
    assert np.median(errors) < 0.03


def test_the_mirror_alternative_is_the_other_side_and_marked_as_turning_the_wrong_way():
    target = np.array([0.3, 0.5, 0.0])
    V, F, fields, coords, orientation = mirror_ambiguous_plane(target)
    loc = localize(fields, F, coords, orientation=orientation, n_others=2, separation=0.2, V=V)
    assert loc.has_mirror
    m_face, m_bary, _, m_dis = loc.others[0]
    m = m_bary @ V[F[m_face]]
    assert np.linalg.norm(m - target * [1, -1, 1]) < 0.05      # the mirror image of the answer
    assert m_dis > 0.5                                            # its node pairs turn the wrong way
    assert np.linalg.norm(loc.bary @ V[F[loc.face]] - target) < 0.05
    for face_k, bary_k, _, _ in loc.others:                        # every alternative is elsewhere
        assert np.linalg.norm(bary_k @ V[F[face_k]] - target) >= 0.2


def test_choosing_an_alternative_swaps_it_with_the_answer():
    V, F = grid(5)
    a, b = SurfacePoint.on(V, F, 0, [1, 0, 0]), SurfacePoint.on(V, F, 7, [0, 1, 0])
    res = LandmarkResult("L1", a, 0.8, alternatives=((b, 0.3, "mirror"),))
    chosen = res.with_alternative(0)
    assert chosen.point == b and chosen.confidence == 0.3 and chosen.diagnostics["chosen"] == "mirror"
    assert chosen.alternatives[0][0] == a and chosen.alternatives[0][1] == 0.8
    back = chosen.with_alternative(0)
    assert back.point == a and back.confidence == 0.8
    with pytest.raises(IndexError):
        res.with_alternative(1)


def test_confidence_orders_landmarks_by_their_real_error(prepared_sample):
    params, source, target = prepared_sample
    lms, truth, _ = _landmarks_and_truth(source, 60)
    session = TargetSession(source, target, params)
    results = [session.transfer(plan_landmark(source, lm, params)) for lm in lms]
    err = _errors(target, results, truth)
    conf = np.array([r.confidence for r in results])
    order = np.argsort(conf)
    least, most = err[order[:20]], err[order[-20:]]
    # Measured on this pair: mean error 0.045 for the 20 least confident, 0.014 for the 20 most;
    # rank correlation 0.59, of the map gap alone 0.37.
    assert least.mean() > 1.5 * most.mean()
    rank = lambda x: np.argsort(np.argsort(x))  # noqa: E731
    assert np.corrcoef(rank(1 - conf), rank(err))[0, 1] > 0.3
    gap = np.array([r.diagnostics["map_gap"] for r in results])
    assert np.corrcoef(rank(gap), rank(err))[0, 1] > 0.2
    # The reverse map's round trip alone: measured 0.53.
    trip = np.array([r.diagnostics["round_trip"] for r in results])
    assert np.corrcoef(rank(trip), rank(err))[0, 1] > 0.35
    # How the map changes distances among the landmark's nearest anchors, alone: measured 0.26.
    local = np.array([r.diagnostics["local_distortion"] for r in results])
    assert np.corrcoef(rank(local), rank(err))[0, 1] > 0.15


def test_the_bootstrap_draws_the_same_node_subsets_for_a_landmark_on_every_target():
    first = bootstrap_subsets(1234, 16, 6)
    assert bootstrap_subsets(1234, 16, 6) is first            # made once, shared
    assert len(first) == 6 and all(len(c) == 9 and len(set(c)) == 9 for c in first)  # 60% of 16
    assert all(c.min() >= 0 and c.max() < 16 and not c.flags.writeable for c in first)
    assert len({tuple(c) for c in first}) > 1                 # different subsets in one landmark
    assert [len(c) for c in bootstrap_subsets(7, 5, 3)] == [4, 4, 4]  # at least four nodes
    assert any(not np.array_equal(a, b) for a, b in zip(first, bootstrap_subsets(1235, 16, 6), strict=True))


def test_a_copy_of_the_source_gets_every_landmark_exactly_back(prepared_sample):
    params, source, _ = prepared_sample
    copy = prepare_mesh(source.V.copy(), source.F.copy(), params, "copy")
    session = TargetSession(source, copy, params)
    lms = _landmarks_and_truth(source, 60)[0]
    results = [session.transfer(plan_landmark(source, lm, params)) for lm in lms]
    moved = [np.linalg.norm(r.point.xyz - lm.point.xyz) / source.scale for r, lm in zip(results, lms, strict=True)]
    # Before matched feature points were checked against the refined map, the two ear tips of
    # the matching stayed swapped and three landmarks near them moved 0.03-0.11.
    assert max(moved) < 1e-6
    assert max(r.diagnostics["round_trip"] for r in results) < 1e-6
    assert max(r.diagnostics["local_distortion"] for r in results) < 1e-6  # distances kept exactly
    # The refined map alone (before the localization) sends each landmark to its own vertex.
    assert [session.map_image(lm.point) for lm in lms] == [lm.point.nearest_vertex(source.F) for lm in lms]


def test_refining_on_every_vertex_restarts_small_and_drops_a_wrong_fine_scale(prepared_sample):
    # On a copy of the source the true map is the identity, C = I in any basis. Give the final
    # refinement one whose coarse part is right and whose fine part (basis functions 21-100) is
    # turned at random: its images slide (0.17 sqrt(area) on average). Restarted from 20 on
    # every vertex, it comes back (0.0002).
    params, source, _ = prepared_sample
    params = params.replace(vertex_refine_k=20)
    copy = prepare_mesh(source.V.copy(), source.F.copy(), params, "copy")
    session = TargetSession(source, copy, params)
    k, k0 = params.spectral_k, params.vertex_refine_k
    rotation, _ = np.linalg.qr(np.random.default_rng(3).standard_normal((k - k0, k - k0)))
    wrong = np.eye(k)
    wrong[k0:, k0:] = rotation
    tsamp = np.arange(len(copy.V))
    samples = source_anchors(source, params).samples

    def slide(C):  # mean distance from each sample's image to itself, / sqrt(area)
        images = NearestRows(copy.basis[:, :k] @ C.T)(source.basis[samples, :k])
        return np.mean(np.linalg.norm(copy.V[images] - source.V[samples], axis=1)) / source.scale

    C, images = session._refine_on_vertices(source_anchors(source, params), tsamp, wrong, np.zeros(len(samples), int))
    assert slide(wrong) > 0.1
    assert slide(C) < 0.003
    assert np.array_equal(images, NearestRows(copy.basis[:, :k] @ C.T)(source.basis[samples, :k]))
    off = params.replace(vertex_refine_k=0)
    kept = TargetSession(source, copy, off)._refine_on_vertices(source_anchors(source, off), tsamp, wrong, images)
    assert kept[0] is wrong and kept[1] is images


class _CountedStarts(TargetSession):
    """A session that records, per start of a coarse map, whether it used the wave kernel."""

    def __init__(self, *args):
        super().__init__(*args)
        self.starts = []
        self.vertex_refinements = []  # (far, whether the map changed)

    def _initial_maps(self, *args):
        for start in super()._initial_maps(*args):
            self.starts.append(bool(args[-1]))
            yield start

    def _refine_on_vertices(self, src, tsamp, C, refined, far=False):
        out = super()._refine_on_vertices(src, tsamp, C, refined, far)
        self.vertex_refinements.append((far, out[0] is not C))
        return out


def test_only_a_far_pose_gets_the_wave_kernel_start_and_it_never_makes_the_map_worse(prepared_sample):
    params, source, target = prepared_sample
    near = _CountedStarts(source, target, params)
    near.anchors()
    assert near.map_distortion < params.wks_distortion  # cat0 -> cat1 is an ordinary pose (0.08)
    assert near.starts and not any(near.starts)
    # Treated as far, every matching gets one more start; the chosen map is the least distorting
    # of more candidates, and the answers on the sample stay as accurate (measured: the same
    # map, 0.087, and 92.5% within 0.05 both ways; 95% once the far pose's map is refined on
    # every vertex too).
    forced = _CountedStarts(source, target, params.replace(wks_distortion=0.0))
    forced.anchors()
    assert sum(forced.starts) == len(near.starts) // 2
    assert forced.map_distortion <= near.map_distortion
    # ... and its map is refined on finer samples (those of an ordinary pose and more).
    assert len(near.refined_map().source_samples) == params.zoomout_samples
    fine = forced.refined_map().source_samples
    assert len(fine) == params.far_samples and np.isin(near.refined_map().source_samples, fine).all()
    # ... and refined once more on every source vertex (Params.far_vertex_refine_k).
    assert near.vertex_refinements == [(False, False)]
    assert forced.vertex_refinements == [(True, True)]
    lms, truth, _ = _landmarks_and_truth(source, 40)
    for session in (near, forced):
        errors = _errors(target, [session.transfer(plan_landmark(source, lm, params)) for lm in lms], truth)
        assert np.mean(errors < 0.05) >= 0.9


def test_a_subdivided_target_gives_the_same_answers_on_its_finer_surface(prepared_sample):
    params, source, target = prepared_sample
    V, F = target.V, target.F
    for _ in range(2):                    # ~75k vertices: worked on through a simplified proxy
        V, F = subdivide_midpoint(V, F)
    assert len(V) > 60_000
    fine = prepare_mesh(V, F, params, "cat1-fine")
    lms = [lm for lm in _landmarks_and_truth(source, 12)[0]]
    coarse_session, fine_session = TargetSession(source, target, params), TargetSession(source, fine, params)
    moved = []
    for lm in lms:
        plan = plan_landmark(source, lm, params)
        a, b = coarse_session.transfer(plan), fine_session.transfer(plan)
        assert b.point is not None and 0 <= b.point.face < len(F)
        np.testing.assert_allclose(b.point.xyz, b.point.bary @ V[F[b.point.face]], atol=1e-9)
        moved.append(np.linalg.norm(a.point.xyz - b.point.xyz) / target.scale)
    # Measured: median 0.0065, at most 0.041 (before the proxy's jitter, proxy._jittered: a
    # median 0.017, one of the 12 moved 0.19, where the stalled simplifier's proxy differed).
    assert np.median(moved) < 0.03


def test_a_flat_tessellation_is_simplified_to_the_proxys_size():
    """Subdivided at its edges' midpoints, a mesh is flat between its first edges: every collapse
    there costs zero and the simplifier stalls (fast-simplification alone stops at 6578 vertices
    of this 41k-vertex polyhedron, for 500 asked). Jittered by a thousandth of an edge first
    (proxy._jittered), it reaches them, the same proxy on every run, on the same surface."""
    from shapes import icosphere

    from ltmg_core.proxy import simplify

    V, F = icosphere(1)  # 42 vertices on the unit sphere, 80 flat faces
    for _ in range(5):
        V, F = subdivide_midpoint(V, F)
    assert len(V) == 40962
    Vs, Fs = simplify(V, F, 500)
    assert 400 <= len(Vs) <= 1.25 * 500
    again = simplify(V, F, 500)
    assert np.array_equal(Vs, again[0]) and np.array_equal(Fs, again[1])
    # On the polyhedron (its vertices no farther out than the sphere, no nearer than its faces).
    r = np.linalg.norm(Vs, axis=1)
    assert r.max() < 1.0 + 1e-3 and r.min() > 0.79


def test_cli_alternatives_follow_each_answer_and_jobs_change_nothing(tmp_path):
    out1, out2 = tmp_path / "a.csv", tmp_path / "b.csv"
    args = [str(SAMPLE / "cat0.off"), str(SAMPLE / "cat0_landmarks.csv"), str(SAMPLE / "cat1.off"),
            str(SAMPLE / "cat10.off")]
    assert cli_main(["transfer", *args, "-o", str(out1), "--quiet", "--alternatives", "2"]) == 0
    assert cli_main(["transfer", *args, "-o", str(out2), "--quiet", "--alternatives", "2", "--jobs", "2"]) == 0
    with open(out1) as a, open(out2) as b:
        rows = list(csv.DictReader(a))
        assert rows == list(csv.DictReader(b))
    by_key: dict = {}
    for r in rows:
        by_key.setdefault((r["target"], r["label"]), []).append(r)
    assert len(by_key) == 2 * 12
    for group in by_key.values():
        ranks = [int(r["rank"]) for r in group]
        assert ranks == list(range(len(ranks))) and 1 <= len(ranks) <= 3   # answer, then up to 2
        answer = np.array([float(group[0][c]) for c in "xyz"])
        for alt in group[1:]:
            assert 0.0 <= float(alt["confidence"]) <= 1.0
            assert np.linalg.norm(np.array([float(alt[c]) for c in "xyz"]) - answer) > 1e-6


def test_a_mesh_with_holes_and_two_components_still_transfers(tmp_path, prepared_sample):
    params, source, _ = prepared_sample
    Vt, Ft, _ = read_mesh(SAMPLE / "cat10.off")
    keep = np.ones(len(Ft), bool)
    keep[np.random.default_rng(1).choice(len(Ft), 40, replace=False)] = False   # 40 holes
    F = Ft[keep]
    V = np.vstack([Vt, Vt[:3] + np.array([500.0, 0, 0])])       # plus a separate little triangle
    F = np.vstack([F, [[len(Vt), len(Vt) + 1, len(Vt) + 2]]])
    from ltmg_core.mesh import clean_mesh

    V, F, report = clean_mesh(V, F)
    assert report.n_dropped_component_faces == 1 and report.warnings
    target = prepare_mesh(V, F, params, "holes")
    lms = _landmarks_and_truth(source, 12)[0]
    session = TargetSession(source, target, params)
    results = [session.transfer(plan_landmark(source, lm, params)) for lm in lms]
    assert all(r.point is not None for r in results)


def test_confidence_quality_counts_the_wrong_landmarks_among_the_least_confident():
    # 20 landmarks, 4 wrong (> 0.05); the 2 least confident are wrong, so half are caught.
    errors = np.full(20, 0.01)
    errors[[3, 7, 11, 15]] = [0.2, 0.08, 0.06, np.inf]
    confidence = np.linspace(0.9, 0.5, 20)
    confidence[[3, 15]] = [0.1, 0.2]
    q = confidence_quality(errors, confidence)
    assert q["reviewed"] == 2 and q["wrong"] == 4
    assert q["caught"] == pytest.approx(0.5)
    perfect = confidence_quality(np.arange(10.0), -np.arange(10.0))
    assert perfect["spearman"] == pytest.approx(1.0)


def test_the_review_share_is_the_least_confident_tenth_rounded_up():
    from ltmg_core.confidence import review_threshold

    assert review_threshold([0.5, 0.1, 0.9]) == (1, 0.1)
    count, highest = review_threshold(np.linspace(1.0, 0.0, 11))  # 11 answers: 2 to review
    assert count == 2 and highest == pytest.approx(0.1)
    count, highest = review_threshold([])
    assert count == 0 and np.isnan(highest)


def test_the_finalists_are_the_best_scored_distinct_maps_within_the_margin():
    from types import SimpleNamespace

    # Target samples on a line, 1 apart; four samples per coarse map.
    V = np.c_[np.arange(20.0), np.zeros(20), np.zeros(20)]
    tsamp_c = np.arange(20)
    params = Params().replace(final_candidates=3, final_margin=0.06, final_separation=0.5)
    session = SimpleNamespace(target=SimpleNamespace(V=V, scale=1.0), params=params)
    best = (0.100, "a", np.array([0, 1, 2, 3]))
    same = (0.101, "b", np.array([0, 1, 2, 4]))  # mean image gap 0.25: the same map
    other = (0.102, "c", np.array([5, 6, 7, 8]))
    third = (0.105, "d", np.array([10, 11, 12, 13]))
    fourth = (0.1055, "e", np.array([15, 16, 17, 18]))
    beyond = (0.107, "f", np.array([19, 19, 19, 19]))  # more than 6% above the best
    finalists = TargetSession._finalists(session, [beyond, fourth, third, other, same, best], tsamp_c)
    assert [f[1] for f in finalists] == ["a", "c", "d"]
    wide = SimpleNamespace(target=session.target, params=params.replace(final_candidates=10))
    assert [f[1] for f in TargetSession._finalists(wide, [beyond, fourth, third, other, same, best], tsamp_c)] \
        == ["a", "c", "d", "e"]
    single = SimpleNamespace(target=session.target, params=params.replace(final_candidates=1))
    assert [f[1] for f in TargetSession._finalists(single, [other, best], tsamp_c)] == ["a"]


def test_a_near_tie_in_distortion_goes_to_the_map_that_keeps_the_wave_kernel_signature():
    from types import SimpleNamespace

    from ltmg_core.spectral import descriptor_disagreement

    # The descriptor of four source samples; target samples 0-3 carry it exactly, 4-7 with a
    # disagreement of 2/3 (|1 - 2| / 1.5), 8-11 of 2/11 (|1 - 1.2| / 1.1), 12-15 of 0.17/1.085.
    ws = np.eye(4)
    wt = np.vstack([np.eye(4), 2 * np.eye(4), 1.2 * np.eye(4), 1.17 * np.eye(4)])
    assert descriptor_disagreement(ws, wt[:4]) == 0.0
    assert descriptor_disagreement(ws, wt[4:8]) == pytest.approx(2 / 3)
    assert descriptor_disagreement(ws, wt[8:12]) == pytest.approx(2 / 11)
    assert descriptor_disagreement(ws, wt[12:]) == pytest.approx(0.17 / 1.085)

    def choose(candidates, **changes):
        params = Params().replace(descriptor_margin=0.06, descriptor_tie_break=0.2).replace(**changes)
        session = SimpleNamespace(source=SimpleNamespace(wave_kernel=ws), target=SimpleNamespace(wave_kernel=wt,
                                  name="t"), params=params)
        src = SimpleNamespace(samples=np.arange(4))
        return TargetSession._least_distortion(session, src, np.arange(16), candidates)[1]

    least = (0.100, "least", np.array([4, 5, 6, 7]))  # the least distortion, the descriptor changed
    tied = (0.105, "tied", np.array([0, 1, 2, 3]))  # 5% more: a near tie, the descriptor kept
    apart = (0.107, "apart", np.array([0, 1, 2, 3]))  # 7% more: not a tie
    assert choose([least, tied]) == "tied"
    assert choose([least, apart]) == "least"
    # The default margin, 20%: a map distorting 7% more is taken, one distorting 25% more is not
    # (other proportions: the right map can distort the probes well beyond a near tie).
    assert Params().descriptor_margin == 0.2
    assert choose([least, apart], descriptor_margin=0.2) == "apart"
    assert choose([least, (0.125, "far", np.array([0, 1, 2, 3]))], descriptor_margin=0.2) == "least"
    assert choose([least, tied], descriptor_tie_break=0.0) == "least"
    # A map that keeps the descriptor only a little better (14% here) does not overturn the
    # distortion.
    close = (0.100, "close", np.array([8, 9, 10, 11]))
    assert choose([close, (0.105, "tied", np.array([12, 13, 14, 15]))]) == "close"
    assert choose([close, (0.105, "tied", np.array([12, 13, 14, 15]))], descriptor_tie_break=0.1) == "tied"
    # A map reversing the turning sense (inf until measured) is never taken.
    assert choose([least, (np.inf, "mirror", np.array([0, 1, 2, 3]))]) == "least"
