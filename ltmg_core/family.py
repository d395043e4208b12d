"""Transfer through the family (beyond the paper).

The method assumes the target is a near-isometric deformation of the source. A pose far from the
source's (a cat curled up or stretched out, where geodesic distances change by 15-20%) can defeat
the direct map, while another member of the family lies between the two: source -> that target
-> the far one is then two milder deformations. Each map's probe distortion (how much it changes
geodesic distances between probe points, :attr:`TargetSession.map_distortion`) tells which maps
are mild, so no ground truth is needed to choose.

Rule: a target whose direct map distorts more than ``Params.chain_distortion`` is also reached
through each of the ``Params.chain_intermediates`` other targets with the mildest direct maps;
the route whose worse leg distorts least is kept when that leg distorts at least 20% less than
the direct map (``Params.chain_gain``: two maps compound their errors, and a distortion is
measured to about +-0.01, so a route must be clearly milder).
Measured on the Sumner cat and lion poses 02-09 from 01 (100 landmarks within 0.05, every other
pose a possible intermediate): cat 77.1 -> 83.8% (04 66 -> 82, 05 30 -> 41, 06 57 -> 83), lion
80.2 -> 83.7% (05 43 -> 74, 06 66 -> 76, and the one loss: 04 83 -> 70); no map of the evaluation
cases (TOSCA-5k, Sumner 02-03) reaches the threshold, their answers are unchanged.

Second opinions (``Params.second_opinion``): every target is also reached through the other
target with the mildest direct map, whatever its own map's distortion, and each landmark keeps
the most confident of its answers (direct, through that target, and through the far-pose route
if one was taken). Two maps err in different places, and the confidence tells which one to
trust well enough: measured on whole families (100 landmarks from the first shape to every
other, within 0.05, heat-method errors), Sumner cat 83.1 -> 85.8%, horse 95.2 -> 96.1%, lion
83.9 -> 89.4%, TOSCA cats 91.1 -> 91.0%, dogs 96.8 -> 97.8%; it costs one more map per target.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from .params import Params
from .prepare import PreparedMesh
from .transfer import Landmark, LandmarkResult, TargetSession, plan_landmark


@dataclass(frozen=True)
class Route:
    """How a target's landmarks were obtained.

    Attributes
    ----------
    via : int or None
        Index of the intermediate target, or None for the direct map.
    distortion : float
        Probe distortion of the direct map, or of the route's worse leg.
    direct_distortion : float
    second : int or None
        Index of the target giving a second opinion (:func:`second_opinion`), or None.
    """

    via: int | None
    distortion: float
    direct_distortion: float
    second: int | None = None

    @property
    def opinions(self) -> tuple[int, ...]:
        """The intermediates whose answers compete with the direct ones, landmark by landmark."""
        return tuple(dict.fromkeys(m for m in (self.via, self.second) if m is not None))


def intermediates(target: int, direct: Sequence[float], params: Params) -> list[int]:
    """The targets tried as intermediates on the way to ``target``, mildest direct map first.

    Empty for a target whose direct map is mild (or failed). Otherwise at most
    ``Params.chain_intermediates``, each with a milder direct map than the target's, and only
    those whose own direct map can still leave a route's worse leg clearly milder than the
    direct map (below ``Params.chain_gain`` times it): the other legs cannot win, whatever they
    measure, so they are not computed.

    Parameters
    ----------
    target : int
    direct : sequence of float
        Probe distortion of every target's direct map (NaN where there is none).
    params : Params

    Returns
    -------
    list of int
    """
    d_direct = float(direct[target])
    if not d_direct > params.chain_distortion or params.chain_intermediates <= 0:
        return []
    others = [int(m) for m in np.argsort(np.nan_to_num(direct, nan=np.inf), kind="stable")
              if m != target and np.isfinite(direct[m]) and direct[m] < d_direct]
    return [m for m in others[: params.chain_intermediates] if float(direct[m]) < params.chain_gain * d_direct]


def legs_to_measure(direct: Sequence[float], params: Params) -> list[tuple[int, int]]:
    """Every ``(via, target)`` leg :func:`choose_routes` measures, target by target, so that a
    batch can compute them all at once (in several processes) and hand them in."""
    legs = [(m, t) for t in range(len(direct)) for m in intermediates(t, direct, params)]
    seconds = [(m, t) for t in range(len(direct)) if (m := second_opinion(t, direct, params)) is not None]
    return list(dict.fromkeys(legs + seconds))


def second_opinion(target: int, direct: Sequence[float], params: Params) -> int | None:
    """The target whose answers give ``target`` a second opinion: the other one with the mildest
    direct map (None when ``Params.second_opinion`` is off, or no other target has a map, or the
    target's own map is exact: distortion 0, the source's triangulation)."""
    if not params.second_opinion or not float(direct[target]) > 0.0:
        return None
    others = [m for m in range(len(direct)) if m != target and np.isfinite(direct[m])]
    return min(others, key=lambda m: float(direct[m])) if others else None


def most_confident(candidates: Sequence[Sequence[LandmarkResult]]) -> list[LandmarkResult]:
    """Landmark by landmark, the most confident of several answers (a transferred one before a
    failed one; on a tie, the earlier candidate).

    Parameters
    ----------
    candidates : sequence of sequences of LandmarkResult
        Each the answers for the same landmarks, in the same order.

    Returns
    -------
    list of LandmarkResult
    """
    def rank(r: LandmarkResult) -> tuple[bool, float]:
        return (r.point is not None, float(r.confidence))

    if len(candidates) == 1:
        return list(candidates[0])
    return [max(answers, key=rank) for answers in zip(*candidates, strict=True)]


def could_win(via: int, target: int, direct: Sequence[float], leg_distortion: float, params: Params) -> bool:
    """Whether the route through ``via`` is clearly milder than ``target``'s direct map, so that
    :func:`choose_route` may keep it (it keeps the mildest of those)."""
    if not np.isfinite(leg_distortion):  # the leg could not be mapped
        return False
    return max(float(direct[via]), float(leg_distortion)) < params.chain_gain * float(direct[target])


def choose_route(target: int, direct: Sequence[float], leg: Callable[[int, int], float],
                 params: Params) -> Route:
    """The route to one target (see the module docstring).

    Parameters
    ----------
    target : int
    direct : sequence of float
        Probe distortion of every target's direct map (NaN where there is none).
    leg : callable
        ``leg(via, target)``: distortion of the map from target ``via`` to ``target`` (computed
        only for the :func:`intermediates`).
    params : Params

    Returns
    -------
    Route
    """
    d_direct = float(direct[target])
    best = Route(None, d_direct, d_direct)
    for m in intermediates(target, direct, params):
        second = float(leg(m, target))
        worse = max(float(direct[m]), second)
        if could_win(m, target, direct, second, params) and (best.via is None or worse < best.distortion):
            best = Route(m, worse, d_direct)
    return best


def route_with_opinion(target: int, direct: Sequence[float], leg: Callable[[int, int], float],
                       params: Params) -> Route:
    """:func:`choose_route`, with the target's :func:`second_opinion`."""
    return replace(choose_route(target, direct, leg, params), second=second_opinion(target, direct, params))


def choose_routes(direct: Sequence[float], leg: Callable[[int, int], float], params: Params) -> list[Route]:
    """:func:`route_with_opinion` for every target, in order."""
    return [route_with_opinion(t, direct, leg, params) for t in range(len(direct))]


def kept_answers(direct: Callable[[], Sequence[LandmarkResult]], others: Sequence[Sequence[LandmarkResult]],
                 params: Params) -> list[LandmarkResult]:
    """The answers a target keeps: landmark by landmark the most confident of its direct ones
    and ``others``, those along its :attr:`Route.opinions` (:func:`most_confident`). Without
    ``Params.second_opinion``, a far-pose route's answers replace the direct ones, which are
    then not asked for (``direct`` is called only when they compete)."""
    if others and not params.second_opinion:
        return most_confident(others)
    return most_confident([direct(), *others])


def through(intermediate: PreparedMesh, target: PreparedMesh, first_leg: Sequence[LandmarkResult],
            params: Params, session: TargetSession | None = None) -> list[LandmarkResult]:
    """Landmarks carried to ``target`` from their answers on ``intermediate``.

    Each result's confidence is the smaller of its two legs' (the route is as sure as its weaker
    map); a landmark that failed on the intermediate fails here with the same status. The nodes
    on the source (``source_nodes``, ``graph_source``) are the first leg's.

    Parameters
    ----------
    intermediate, target : PreparedMesh
    first_leg : sequence of LandmarkResult
        Answers on the intermediate (points on the mesh as given).
    params : Params
    session : TargetSession, optional
        The intermediate -> target session, if already made.
    """
    session = session or TargetSession(intermediate, target, params)
    placed = [r for r in first_leg if r.point is not None]
    # All at once, so that the leg's reverse map is refined beside the localizations.
    seconds = iter(session.transfer_many([plan_landmark(intermediate, Landmark(r.label, r.point), params)
                                          for r in placed]))
    out = []
    for r in first_leg:
        if r.point is None:
            out.append(r)
            continue
        second = next(seconds)
        if second.point is None:
            out.append(second)
            continue
        # The nodes shown on the source are the first leg's; those on the target the second's.
        out.append(replace(second, confidence=min(r.confidence, second.confidence),
                           source_nodes=r.source_nodes, graph_source=r.graph_source,
                           alternatives=tuple((p, min(c, r.confidence), k) for p, c, k in second.alternatives),
                           diagnostics={**second.diagnostics, "first_leg_confidence": r.confidence}))
    return out


@dataclass(frozen=True)
class MeasuredLeg:
    """A leg computed ahead of :func:`reroute` (in another process, say).

    Attributes
    ----------
    distortion : float
        Probe distortion of the map from the intermediate to the target (NaN if it failed).
    answers : list of LandmarkResult or None
        The landmarks carried along it (:func:`through`), when the route :func:`could_win`.
    """

    distortion: float
    answers: list[LandmarkResult] | None


def measure_leg(intermediate: PreparedMesh, target: PreparedMesh, via: int, to: int, direct: Sequence[float],
                first_leg: Sequence[LandmarkResult], params: Params) -> MeasuredLeg:
    """The leg ``via -> to`` as :func:`reroute` would compute it: its distortion, and its answers
    when its route could be chosen (any such leg may be, so all of them carry their answers) or
    it gives the target its second opinion."""
    session = TargetSession(intermediate, target, params)
    distortion = session.map_distortion
    needed = could_win(via, to, direct, distortion, params) or second_opinion(to, direct, params) == via
    answers = through(intermediate, target, first_leg, params, session) if needed else None
    return MeasuredLeg(distortion, answers)


def reroute(direct_results: Sequence[Sequence[LandmarkResult]], direct: Sequence[float],
            prepared: Callable[[int], PreparedMesh], params: Params,
            measured: dict[tuple[int, int], MeasuredLeg] | None = None) -> list[tuple[Route, list[LandmarkResult]]]:
    """Routes and answers for every target of a family.

    Parameters
    ----------
    direct_results : sequence of sequences of LandmarkResult
        Each target's answers by its direct map.
    direct : sequence of float
        Each target's direct map distortion (:attr:`TargetSession.map_distortion`; NaN when the
        target failed).
    prepared : callable
        ``prepared(i)``: target i prepared (only asked for the targets a route may use).
    params : Params
    measured : dict, optional
        Legs already computed (:func:`measure_leg`), by ``(via, target)``; the others are
        computed here.

    Returns
    -------
    list of (Route, list of LandmarkResult)
        One per target, in order: its route and the answers it keeps (:func:`kept_answers`;
        the direct ones where the route has no other opinion).
    """
    measured = measured or {}
    sessions: dict[tuple[int, int], TargetSession] = {}

    def session(m: int, t: int) -> TargetSession:
        if (m, t) not in sessions:
            sessions[(m, t)] = TargetSession(prepared(m), prepared(t), params)
        return sessions[(m, t)]

    def leg(m: int, t: int) -> float:
        return measured[(m, t)].distortion if (m, t) in measured else session(m, t).map_distortion

    def answers(m: int, t: int) -> list[LandmarkResult]:
        if (m, t) in measured and measured[(m, t)].answers is not None:
            return list(measured[(m, t)].answers)
        return through(prepared(m), prepared(t), direct_results[m], params, session(m, t))

    out = []
    for t in range(len(direct)):
        route = route_with_opinion(t, direct, leg, params)
        others = [answers(m, t) for m in route.opinions]
        out.append((route, kept_answers(partial(list, direct_results[t]), others, params)))
        for key in [k for k in sessions if k[1] == t]:  # done with this target: memory stays flat
            del sessions[key]
    return out
