"""Routes through the family: a far pose reached through a milder one, second opinions
through the mildest (ltmg_core.family)."""

import csv

import numpy as np
import pytest
from conftest import SAMPLE, vts

from ltmg_core import Landmark, Params, SurfacePoint, prepare_mesh, read_mesh
from ltmg_core.evaluate import ExactDistances, fps_landmarks
from ltmg_core.family import (
    MeasuredLeg,
    Route,
    choose_route,
    intermediates,
    legs_to_measure,
    most_confident,
    reroute,
    second_opinion,
    through,
)
from ltmg_core.transfer import LandmarkResult, TargetSession, plan_landmark


def test_route_is_the_one_whose_worse_leg_is_mildest_and_clearly_milder_than_direct():
    params = Params(chain_distortion=0.12, chain_intermediates=3, chain_gain=0.8)
    direct = [0.05, 0.20, 0.08, 0.15, float("nan")]
    legs = {(0, 1): 0.18, (2, 1): 0.10, (3, 1): 0.05, (0, 3): 0.13, (2, 3): 0.125}
    asked = []

    def leg(m, t):
        asked.append((m, t))
        return legs[(m, t)]

    # Target 1: via 0 the worse leg is 0.18, via 2 0.10, via 3 max(0.15, 0.05) = 0.15 (> 0.8 * 0.20).
    assert choose_route(1, direct, leg, params) == Route(2, 0.10, 0.20)
    assert sorted(asked) == [(0, 1), (2, 1), (3, 1)]  # the failed target 4 is never an intermediate
    # Target 3 (0.15): via 2 the worse leg is 0.125, not below 0.8 * 0.15 = 0.12 -> direct stays.
    assert choose_route(3, direct, leg, params) == Route(None, 0.15, 0.15)
    asked.clear()
    # Mild direct maps, and targets that failed, keep their answers without computing any leg.
    assert choose_route(0, direct, leg, params).via is None
    assert choose_route(4, direct, leg, params).via is None
    assert asked == []
    # Only the mildest intermediate (0) is tried: its route is not milder.
    assert choose_route(1, direct, leg, params.replace(chain_intermediates=1)).via is None
    # A leg that could not be mapped (NaN) is no route.
    assert choose_route(1, direct, lambda m, t: float("nan"), params).via is None


def test_legs_that_cannot_win_are_not_measured():
    params = Params(chain_distortion=0.12, chain_intermediates=3, chain_gain=0.8)
    direct = [0.05, 0.20, 0.17, 0.18, float("nan"), 0.30]
    # Target 1 (0.20): its three mildest others are 0, 2 and 3, but a route through 2 (0.17) or
    # 3 (0.18) has a worse leg of at least that, never below 0.8 * 0.20 = 0.16: only 0 is tried.
    assert intermediates(1, direct, params) == [0]
    assert intermediates(5, direct, params) == [0, 2, 3]   # below 0.8 * 0.30 = 0.24
    assert intermediates(2, direct, params) == [0] and intermediates(3, direct, params) == [0]
    assert intermediates(0, direct, params) == [] and intermediates(4, direct, params) == []
    far_legs = [(0, 1), (0, 2), (0, 3), (0, 5), (2, 5), (3, 5)]
    assert legs_to_measure(direct, params.replace(second_opinion=False)) == far_legs
    # With second opinions, also the leg to target 0 from the mildest other (2); the others'
    # second opinions (from 0) are among the far-pose legs already.
    assert legs_to_measure(direct, params) == [*far_legs, (2, 0)]
    asked = []
    assert choose_route(1, direct, lambda m, t: asked.append((m, t)) or 0.01, params) == Route(0, 0.05, 0.20)
    assert asked == [(0, 1)]


def test_second_opinion_is_the_mildest_other_map_and_none_for_exact_or_failed_targets():
    params = Params()
    direct = [0.07, 0.0, 0.05, float("nan"), 0.09]
    assert [second_opinion(t, direct, params) for t in range(5)] == [1, None, 1, None, 1]
    assert second_opinion(0, [0.0, 0.05], params) is None  # the source's triangulation: exact already
    assert second_opinion(0, [0.07, float("nan")], params) is None  # no other map
    assert second_opinion(0, direct, params.replace(second_opinion=False)) is None


def _result(label, confidence, point=True):
    return LandmarkResult(label, object() if point else None, confidence)


def test_most_confident_keeps_per_landmark_the_surest_transferred_answer():
    direct = [_result("a", 0.8), _result("b", 0.3), _result("c", 0.5, point=False), _result("d", 0.6)]
    other = [_result("a", 0.7), _result("b", 0.9), _result("c", 0.2), _result("d", 0.6)]
    merged = most_confident([direct, other])
    # b: the other is surer; c: the direct one failed; d: a tie keeps the direct answer.
    assert [r is d for r, d in zip(merged, direct, strict=True)] == [True, False, False, True]
    assert merged[1] is other[1] and merged[2] is other[2]
    with pytest.raises(ValueError):
        most_confident([direct, other[:2]])


def test_reroute_takes_legs_measured_elsewhere_without_preparing_anything():
    params = Params(chain_distortion=0.12, chain_intermediates=2, chain_gain=0.8, second_opinion=False)
    direct = [0.05, 0.20, 0.08]
    answers = [object()]   # stands for the landmarks carried along the leg
    measured = {(0, 1): MeasuredLeg(0.15, answers), (2, 1): MeasuredLeg(0.17, None)}

    def prepared(i):
        raise AssertionError("nothing to prepare: every leg was measured")

    routes = reroute([["d0"], ["d1"], ["d2"]], direct, prepared, params, measured)
    assert [r.via for r, _ in routes] == [None, 0, None]
    assert routes[1] == (Route(0, 0.15, 0.20), answers) and routes[2][1] == ["d2"]
    # With second opinions: each landmark the surer of the direct and the routed answers.
    direct_answers = [[_result("a", 0.5)], [_result("a", 0.2)], [_result("a", 0.9)]]
    via_0 = [_result("a", 0.4)]
    measured = {(2, 0): MeasuredLeg(0.06, [_result("a", 0.6)]), (0, 1): MeasuredLeg(0.15, via_0),
                (2, 1): MeasuredLeg(0.17, None), (0, 2): MeasuredLeg(0.07, [_result("a", 0.3)])}
    routes = reroute(direct_answers, direct, prepared, params.replace(second_opinion=True), measured)
    assert [(r.via, r.second, r.opinions) for r, _ in routes] == [(None, 2, (2,)), (0, 0, (0,)), (None, 0, (0,))]
    assert [a[0].confidence for _, a in routes] == [0.6, 0.4, 0.9]


@pytest.fixture(scope="module")
def family():
    params = Params()
    meshes = [prepare_mesh(*read_mesh(SAMPLE / f"{n}.off")[:2], params, n) for n in ("cat0", "cat1", "cat10")]
    return params, meshes


def test_a_forced_route_equals_two_transfers_and_stays_accurate(family):
    params, (source, cat1, cat10) = family
    vs = vts("cat0")
    first = {}
    for k, v in enumerate(vs):
        first.setdefault(int(v), k)
    verts = fps_landmarks(source.solver, np.array(sorted(first)), 20)
    lms = [Landmark(f"L{j}", SurfacePoint.at_vertex(source.V, source.F, v)) for j, v in enumerate(verts)]
    plans = [plan_landmark(source, lm, params) for lm in lms]
    targets = [cat1, cat10]
    direct, distortion = [], []
    for t in targets:
        s = TargetSession(source, t, params)
        direct.append([s.transfer(p) for p in plans])
        distortion.append(s.map_distortion)
    assert all(0.0 < d < params.chain_distortion for d in distortion)  # measured 0.087 (cat1) and 0.058 (cat10)
    # Default rule: both maps are mild, no far-pose route; each target has a second opinion from
    # the other, and keeps per landmark the surer answer.
    default = reroute(direct, distortion, targets.__getitem__, params)
    assert [(route.via, route.second) for route, _ in default] == [(None, 1), (None, 0)]
    for k, (_, answers) in enumerate(default):
        other = through(targets[1 - k], targets[k], direct[1 - k], params)
        for a, d, o in zip(answers, direct[k], other, strict=True):
            assert a.confidence == max(d.confidence, o.confidence)
            assert (a.point.face, tuple(a.point.bary)) in {(d.point.face, tuple(d.point.bary)),
                                                           (o.point.face, tuple(o.point.bary))}
    # Forced (any route is taken), without second opinions: the target with the worse direct map
    # goes through the other.
    forced = params.replace(chain_distortion=0.0, chain_gain=10.0, second_opinion=False)
    routes = reroute(direct, distortion, targets.__getitem__, forced)
    far = int(np.argmax(distortion))
    near = 1 - far
    route, answers = routes[far]
    assert route.via == near and routes[near][0].via is None
    manual = through(targets[near], targets[far], direct[near], forced)
    for a, b, first_leg in zip(answers, manual, direct[near], strict=True):
        assert a.point.face == b.point.face
        np.testing.assert_allclose(a.point.bary, b.point.bary)
        assert a.confidence == pytest.approx(min(first_leg.confidence, b.confidence))
    # Two mild legs: still close to the truth (measured: 17 of 20 within 0.05).
    name = ("cat1", "cat10")[far]
    truth = vts(name)[[first[int(v)] for v in verts]]
    exact = ExactDistances(targets[far].V, targets[far].F)
    err = np.array([exact.to_point(int(t), r.point.face, r.point.bary) / targets[far].scale
                    for r, t in zip(answers, truth, strict=True)])
    assert np.mean(err <= 0.05) >= 0.8


def test_cli_reports_the_route_and_writes_its_answers(tmp_path, monkeypatch, capsys):
    import ltmg_core.cli as cli

    monkeypatch.setattr(cli, "_params_from", lambda args: Params(chain_distortion=0.0, chain_gain=10.0))
    out = tmp_path / "out.csv"
    args = [str(SAMPLE / "cat0.off"), str(SAMPLE / "cat0_landmarks.csv"), str(SAMPLE / "cat1.off"),
            str(SAMPLE / "cat10.off")]
    assert cli.main(["transfer", *args, "-o", str(out)]) == 0
    err = capsys.readouterr().err
    routed = [line for line in err.splitlines() if "reached through" in line]
    assert len(routed) == 1 and ("cat1.off: reached through cat10.off" in routed[0]
                                 or "cat10.off: reached through cat1.off" in routed[0])
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 12 and all(r["status"] == "ok" for r in rows)


def test_cli_computes_the_routes_in_its_workers_with_the_same_rows(tmp_path, monkeypatch):
    """--jobs 2: the legs of the routes are measured in the worker processes (which receive the
    parameters), with the rows of one process; --jobs 1 reuses the targets it prepared."""
    import ltmg_core.cli as cli

    monkeypatch.setattr(cli, "_params_from", lambda args: Params(chain_distortion=0.0, chain_gain=10.0))
    measured, prepared_again = [], []
    measure, prepare = cli._measure_legs, cli.prepare_mesh
    monkeypatch.setattr(cli, "_measure_legs", lambda *a: measured.append(measure(*a)) or measured[-1])
    monkeypatch.setattr(cli, "prepare_mesh", lambda *a: prepared_again.append(a[-1]) or prepare(*a))
    args = [str(SAMPLE / "cat0.off"), str(SAMPLE / "cat0_landmarks.csv"), str(SAMPLE / "cat1.off"),
            str(SAMPLE / "cat10.off")]
    rows = []
    for jobs in ("1", "2"):
        out = tmp_path / f"jobs{jobs}.csv"
        assert cli.main(["transfer", *args, "-o", str(out), "--quiet", "--jobs", jobs]) == 0
        with open(out) as fh:
            rows.append(list(csv.DictReader(fh)))
    # One process measures its legs itself (not in a pool), and they need no target prepared again
    # (kept from their transfers); the two workers measured the two legs (the route's, from the target with
    # the milder direct map, is also the far target's second opinion; the other the milder
    # target's second opinion), with their answers.
    assert prepared_again == []
    [legs] = measured
    assert sorted(legs) == [(0, 1), (1, 0)]
    assert all(leg.answers is not None and len(leg.answers) == 12 for leg in legs.values())
    assert rows[0] == rows[1] and len(rows[0]) == 2 * 12


def test_cli_routes_first_through_the_targets_still_kept_from_their_transfers(tmp_path, monkeypatch):
    """One process keeps only the last few prepared targets; the legs to those come first, so a
    batch larger than that prepares only the others again, once each (in target order, each leg
    would evict the target the next one needs)."""
    import ltmg_core.cli as cli

    monkeypatch.setattr(cli, "_KEPT_MESHES", 2)
    monkeypatch.setattr(cli, "_KEPT", {})
    prepared_again, prepare = [], cli.prepare_mesh
    monkeypatch.setattr(cli, "prepare_mesh", lambda *a: prepared_again.append(a[-1]) or prepare(*a))
    targets = [str(SAMPLE / f"{name}.off") for name in ("cat1", "cat10", "cat2")]
    out = tmp_path / "out.csv"
    assert cli.main(["transfer", str(SAMPLE / "cat0.off"), str(SAMPLE / "cat0_landmarks.csv"), *targets,
                     "-o", str(out), "--quiet", "--jobs", "1"]) == 0
    # Every target has a second opinion; cat10 and cat2 were still kept, cat1 was not.
    assert prepared_again == ["cat1.off"]
    with open(out) as fh:
        assert len([r for r in csv.DictReader(fh) if r["status"] == "ok"]) == 3 * 12


def test_cli_names_the_targets_far_in_pose(tmp_path, monkeypatch, capsys):
    """A target whose map (through its route, if any) still distorts more than the far-pose
    threshold is named once; the others are not (cat1's map: 0.087, cat10's: 0.058)."""
    import ltmg_core.cli as cli

    monkeypatch.setattr(cli, "_params_from", lambda args: Params(wks_distortion=0.07))
    args = [str(SAMPLE / "cat0.off"), str(SAMPLE / "cat0_landmarks.csv"), str(SAMPLE / "cat1.off"),
            str(SAMPLE / "cat10.off")]
    assert cli.main(["transfer", *args, "-o", str(tmp_path / "out.csv")]) == 0
    far = [line for line in capsys.readouterr().err.splitlines() if "far in pose" in line]
    assert len(far) == 1 and far[0].startswith("ltmg: note: cat1.off is far in pose") and "by 9%" in far[0]


def test_cli_second_opinions_keep_the_surer_answer_and_can_be_turned_off(tmp_path):
    import ltmg_core.cli as cli

    src, lms = str(SAMPLE / "cat0.off"), str(SAMPLE / "cat0_landmarks.csv")
    targets = [str(SAMPLE / "cat1.off"), str(SAMPLE / "cat10.off")]

    def run(name, *args):
        out = tmp_path / f"{name}.csv"
        assert cli.main(["transfer", src, lms, *args, "-o", str(out), "--quiet", "--jobs", "1"]) == 0
        with open(out) as fh:
            return list(csv.DictReader(fh))

    alone = run("alone1", targets[0]) + run("alone10", targets[1])  # one target: no second opinion
    off = run("off", *targets, "--no-second-opinion")
    both = run("both", *targets)
    assert off == alone
    assert len(both) == len(alone) == 24
    conf = [(float(b["confidence"]), float(a["confidence"])) for b, a in zip(both, alone, strict=True)]
    assert all(b >= a for b, a in conf)
    # Measured: the other target's answer is surer for some landmarks of the sample.
    assert any(b > a for b, a in conf)
