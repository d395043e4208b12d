"""The whole pipeline on the bundled real pair (TOSCA cat0 -> cat1) with ground truth."""

import numpy as np
import pytest
from conftest import SAMPLE, vts

from ltmg_core import Landmark, Params, SurfacePoint, TargetResult, iter_transfer, read_mesh, transfer
from ltmg_core.evaluate import ExactDistances, fps_landmarks
from ltmg_core.inputs import load_landmarks
from ltmg_core.prepare import Progress
from ltmg_core.transfer import TargetSession, plan_landmark


def _landmarks_and_truth(source, n=30):
    vs, vt, st = vts("cat0"), vts("cat1"), vts("cat1", sym=True)
    first = {}
    for k, v in enumerate(vs):
        first.setdefault(int(v), k)
    verts = fps_landmarks(source.solver, np.array(sorted(first)), n)
    lms = [Landmark(f"L{j}", SurfacePoint.at_vertex(source.V, source.F, v)) for j, v in enumerate(verts)]
    return lms, np.array([vt[first[int(v)]] for v in verts]), np.array([st[first[int(v)]] for v in verts])


def _errors(target, results, truth):
    exact = ExactDistances(target.V, target.F)
    return np.array([
        exact.to_point(int(t), r.point.face, r.point.bary) / target.scale for r, t in zip(results, truth, strict=True)
    ])


def test_refined_transfer_on_a_real_pair_is_accurate_and_on_the_right_side(prepared_sample):
    params, source, target = prepared_sample
    lms, truth, mirror = _landmarks_and_truth(source)
    session = TargetSession(source, target, params)
    results = [session.transfer(plan_landmark(source, lm, params)) for lm in lms]
    assert all(r.status == "ok" and r.point is not None for r in results)
    err = _errors(target, results, truth)
    # Measured 0.97 within 0.05 on 100 landmarks of this pair; 30 landmarks, some margin.
    assert np.mean(err <= 0.05) >= 0.85
    assert np.mean(err <= 0.10) >= 0.95
    # Strict: the answer is the true side, not the mirror one.
    err_m = _errors(target, results, mirror)
    assert np.mean(err < err_m) >= 0.8
    for r in results:
        assert 0.0 <= r.confidence <= 1.0
        np.testing.assert_allclose(r.point.xyz, r.point.bary @ target.V[target.F[r.point.face]])


def test_paper_method_dense_runs_the_published_stages(prepared_sample):
    _, source, target = prepared_sample
    params = Params.paper(dense=True)
    lms, truth, mirror = _landmarks_and_truth(source, 20)
    session = TargetSession(source, target, params)
    results = [session.transfer(plan_landmark(source, lm, params)) for lm in lms]
    err = np.minimum(_errors(target, results, truth), _errors(target, results, mirror))
    # The paper's method on this hard pair (the cat stands up): flip-forgiven, looser bar.
    assert np.mean(err <= 0.10) >= 0.7
    assert len(session._matchings) == 1   # dense: one matching serves every landmark (7.1)


def test_iter_transfer_reports_progress_and_a_sphere_fails_alone():
    import sys

    sys.path.insert(0, str(SAMPLE.parent.parent / "tests"))
    from shapes import icosphere

    from ltmg_core import clean_mesh

    params = Params()
    Vs, Fs, _ = read_mesh(SAMPLE / "cat0.off")
    Vt, Ft, _ = read_mesh(SAMPLE / "cat10.off")
    Vb, Fb, _ = clean_mesh(*icosphere(3))
    lms = load_landmarks(SAMPLE / "cat0_landmarks.csv", Vs, Fs)
    events = list(iter_transfer((Vs, Fs), lms, [(Vb, Fb), (Vt, Ft)], params, names=["sphere", "cat10"]))
    stages = [e.stage for e in events if isinstance(e, Progress)]
    assert "descriptor" in stages and "transfer" in stages
    results = [e for e in events if isinstance(e, TargetResult)]
    assert [r.name for r in results] == ["sphere", "cat10"]
    assert results[0].error and "no feature points" in results[0].error
    assert all(lm.point is None for lm in results[0].landmarks)
    assert results[1].error is None and all(lm.status == "ok" for lm in results[1].landmarks)
    # Named landmarks land where they should: left paw on the left (+x on this cat), right on -x.
    by = {lm.label: lm for lm in results[1].landmarks}
    assert by["forepaw_left"].point.xyz[0] > 0 > by["forepaw_right"].point.xyz[0]
    assert by["ear_tip_left"].point.xyz[0] > 0 > by["ear_tip_right"].point.xyz[0]
    assert "total" in results[1].timings


def test_plain_transfer_function_and_scale_invariance(prepared_sample):
    params, source, _ = prepared_sample
    Vt, Ft, _ = read_mesh(SAMPLE / "cat10.off")
    lms = load_landmarks(SAMPLE / "cat0_landmarks.csv", source.V, source.F)
    base = transfer(source, lms, [(Vt, Ft)], params)[0]
    scaled = transfer(source, lms, [(Vt * 10.0, Ft)], params)[0]   # same target in other units
    a = np.array([lm.point.xyz for lm in base.landmarks])
    b = np.array([lm.point.xyz for lm in scaled.landmarks]) / 10.0
    size = np.linalg.norm(Vt.max(0) - Vt.min(0))
    assert np.max(np.linalg.norm(a - b, axis=1)) < 0.02 * size


@pytest.mark.parametrize("bad", ["nan", "empty"])
def test_bad_arrays_are_rejected_before_any_work(bad):
    from ltmg_core import MeshError, clean_mesh

    V, F, _ = read_mesh(SAMPLE / "cat2.off")
    if bad == "nan":
        V = V.copy()
        V[5] = np.nan
    else:
        F = F[:0]
    with pytest.raises(MeshError):
        clean_mesh(V, F)


def _same_result(a, b):
    fields = ("label", "status", "rank", "confidence", "residual")
    assert [getattr(a, f) for f in fields] == [getattr(b, f) for f in fields]
    assert (a.point.face, *a.point.bary) == (b.point.face, *b.point.bary)
    for name in ("source_nodes", "target_nodes", "graph_source", "graph_target"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.diagnostics == b.diagnostics
    def alternatives(r):
        return [(p.face, *p.bary, c, k) for p, c, k in r.alternatives]

    assert alternatives(a) == alternatives(b)


def test_transfer_many_gives_what_transfer_gives_one_by_one(prepared_sample):
    # transfer_many locates every landmark before concluding any (the round trips through the
    # reverse map wait for its thread): the same results to the bit, alternatives included.
    _, source, target = prepared_sample
    params = Params(alternatives=2)
    lms, _, _ = _landmarks_and_truth(source, 12)
    plans = [plan_landmark(source, lm, params) for lm in lms]
    one_by_one = TargetSession(source, target, params)
    singles = [one_by_one.transfer(p) for p in plans]
    batch = TargetSession(source, target, params).transfer_many(plans)
    assert len(batch) == len(singles) == 12
    assert sum(len(r.alternatives) for r in batch) >= 3  # compared too (6 here)
    for a, b in zip(singles, batch, strict=True):
        _same_result(a, b)
    # The paper's method is final after locate: conclude hands its result back.
    paper = TargetSession(source, target, Params.paper())
    located = paper.locate(plan_landmark(source, lms[0], Params.paper()))
    assert paper.conclude(located) is located
