"""Engine jobs and the worker process's loop (no Qt here: this module runs in the worker process).

See :mod:`app.worker` for how the GUI talks to it.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import threading
import traceback
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, replace
from functools import cache, partial

import numpy as np

from ltmg_core import Params, Progress
from ltmg_core.errors import LtmgError
from ltmg_core.family import choose_routes, kept_answers, legs_to_measure, through
from ltmg_core.localize import compile_kernels
from ltmg_core.map_repair import source_symmetry
from ltmg_core.map_samples import warm_source
from ltmg_core.parts import (
    PartNumbering,
    ambiguous_ranks,
    check_transferable,
    corresponding_parts,
    no_corresponding_part,
    part_status,
    result_from_parts,
)
from ltmg_core.prepare import PreparedMesh, iter_prepare
from ltmg_core.surface import SurfacePoint
from ltmg_core.threads import one_blas_thread
from ltmg_core.transfer import Landmark, LandmarkResult, TargetSession, plan_landmark, shared_triangulation_result

log = logging.getLogger(__name__)

PARENT_CHECK_SECONDS = 1.0  # how often an idle worker checks that the window is still there
TRANSFER_GRACE_SECONDS = 0.2  # how long after preparing a target the worker waits for its transfers


def frozen(a: np.ndarray) -> np.ndarray:
    """A read-only copy: what the GUI hands to the worker is never written again."""
    b = np.array(a, copy=True)
    b.setflags(write=False)
    return b


@dataclass(frozen=True)
class MeshData:
    """A mesh as the worker receives it."""

    key: str
    name: str
    V: np.ndarray
    F: np.ndarray


@dataclass(frozen=True)
class PreparedInfo:
    """What the GUI needs to show about a prepared mesh."""

    key: str
    feature_vertices: np.ndarray
    n_features: int
    timings: dict


@dataclass(frozen=True)
class TransferBatch:
    """Results of some landmarks on one target."""

    target_key: str
    results: tuple[tuple[int, LandmarkResult], ...]  # (landmark version, result)
    error: str | None = None
    map_distortion: float = float("nan")  # of the map behind them (a route's worse leg)
    repaired_share: float = 0.0  # of that map's samples in a part put back (a route's larger)
    descriptor_start: bool = False  # a leg's map started from the wave kernel signature (too few feature points)
    parts_only: bool = False  # landmarks on the mesh's other parts: the map fields say nothing of the target
    note: str | None = None  # something the user should check (parts paired by size alone)


@dataclass(frozen=True)
class RouteInfo:
    """How each target of the family is reached (see :mod:`ltmg_core.family`)."""

    source_key: str
    # (target key, far-pose intermediate key or None, keys of every intermediate whose answers
    # compete with the direct ones: the far-pose one and the second opinion's)
    routes: tuple[tuple[str, str | None, tuple[str, ...]], ...]


@dataclass(frozen=True)
class Paths:
    """Geodesic polylines on one mesh, for drawing a graph."""

    mesh_key: str
    tag: str
    polylines: tuple[np.ndarray, ...]


class Job:
    """A unit of work: ``run(state)`` is a generator of Progress and results (in the worker)."""

    kind = "job"

    def __init__(self):
        self.id = -1
        self.cancelled = threading.Event()  # GUI side only

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("cancelled", None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.cancelled = threading.Event()

    def run(self, state: WorkerState) -> Iterator[object]:  # pragma: no cover - interface
        raise NotImplementedError


class WorkerState:
    """Engine objects owned by the worker thread."""

    def __init__(self):
        self.prepared: dict[str, PreparedMesh] = {}
        self.sessions: dict[tuple[str, str], TargetSession] = {}
        # (source, target) -> (far-pose intermediate or None, every intermediate: RouteInfo.routes)
        self.routes: dict[tuple[str, str], tuple[str | None, tuple[str, ...]]] = {}
        self.path_solvers: dict[str, object] = {}
        # (source, target) -> label -> (what the answer is of, the direct map's answer): see direct_answers
        self.answers: dict[tuple[str, str], dict[str, tuple[tuple, LandmarkResult]]] = {}
        self.params = Params()
        # Work on the source for an idle moment (the user is placing landmarks): (mesh key, step)
        self.idle_work: deque[tuple[str, object]] = deque()
        self.kernels_queued = False

    def warm_up(self, source_key: str) -> None:
        """Queue, for when no job is waiting, what the first transfers from this source would
        otherwise compute before their first answer: its anchors, fits and neighbours, then its
        symmetry (0.4-0.9 s on a 5k source, needed by a target with a mirrored patch). The first
        time, the localization's compiled kernels come first (after a fresh install, compiling
        them made the first landmark wait several seconds)."""
        if not self.kernels_queued:
            self.idle_work.append(("", compile_kernels))
            self.kernels_queued = True
        if self.params.method != "refined":
            return
        source, params = self.prepared[source_key], self.params
        self.idle_work.append((source_key, lambda: warm_source(source, params)))
        if params.mirror_repair:
            self.idle_work.append((source_key, lambda: source_symmetry(source, params)))

    def run_idle_step(self) -> bool:
        """Run one step of the idle work; False when there is none."""
        if not self.idle_work:
            return False
        _, step = self.idle_work.popleft()
        try:
            step()
        except Exception:  # the same work is redone (and reported) by the transfer that needs it
            log.warning("idle work (warming up) failed:\n%s", traceback.format_exc())
        return True

    def forget(self, key: str) -> None:
        def of_mesh(k: str) -> bool:  # the mesh, or one of its other parts (part_key)
            return k == key or k.startswith(key + "#")

        self.idle_work = deque(w for w in self.idle_work if w[0] != key)
        for k in [k for k in self.prepared if of_mesh(k)]:
            del self.prepared[k]
        self.path_solvers.pop(key, None)
        for k in [k for k in self.sessions if of_mesh(k[0]) or of_mesh(k[1])]:
            del self.sessions[k]
        for k in [k for k in self.answers if key in k]:
            del self.answers[k]
        for k in [k for k, (_, vias) in self.routes.items() if key in k or key in vias]:
            del self.routes[k]

    def set_params(self, params: Params) -> None:
        if params != self.params:
            self.params = params
            self.prepared.clear()
            self.sessions.clear()
            self.answers.clear()
            self.routes.clear()
            self.idle_work.clear()

    def session(self, source_key: str, target_key: str) -> TargetSession:
        """The (cached) session between two prepared meshes, matched and refined."""
        key = (source_key, target_key)
        if key not in self.sessions:
            session = TargetSession(self.prepared[source_key], self.prepared[target_key], self.params)
            if self.params.method == "refined":
                session.anchors()
            self.sessions[key] = session
        return self.sessions[key]

    def direct_answers(self, source_key: str, target_key: str,
                       landmarks: tuple[tuple[str, int, SurfacePoint], ...], plan) -> list[LandmarkResult]:
        """The direct map's answers for some landmarks (label, version, point on the source),
        each computed once per version of its landmark: a target's answer is also the first leg
        of the second opinion of the targets reached through it. ``plan(i)`` is the plan of
        landmark i (made only for those not known yet)."""
        known = self.answers.setdefault((source_key, target_key), {})
        keys = [(label, version, point.face, tuple(point.bary)) for label, version, point in landmarks]
        missing = [i for i, key in enumerate(keys) if known.get(key[0], (None,))[0] != key]
        if missing:
            results = self.session(source_key, target_key).transfer_many([plan(i) for i in missing])
            for i, res in zip(missing, results, strict=True):
                known[keys[i][0]] = (keys[i], res)
        return [known[key[0]][1] for key in keys]


def part_key(mesh_key: str, rank: int) -> str:
    """The worker's key of a mesh's other part ``rank`` (:mod:`ltmg_core.parts`)."""
    return f"{mesh_key}#part{rank}"


class PrepareJob(Job):
    kind = "prepare"

    def __init__(self, mesh: MeshData, params: Params, index: int | None):
        super().__init__()
        self.mesh, self.params, self.index = mesh, params, index

    def run(self, state: WorkerState):
        state.set_params(self.params)
        if self.mesh.key in state.prepared:
            return
        prepared = yield from iter_prepare(np.asarray(self.mesh.V), np.asarray(self.mesh.F), self.params,
                                           self.mesh.name, self.index)
        state.prepared[self.mesh.key] = prepared
        if self.index is None and prepared.n_features:
            state.warm_up(self.mesh.key)
        # Vertices of the mesh as given (the engine may work on a simplified proxy of it).
        yield PreparedInfo(self.mesh.key, prepared.full_vertices(prepared.feature_vertices), prepared.n_features,
                           dict(prepared.timings))


class TransferJob(Job):
    """Transfer some source landmarks to one target (preparing the target session if needed)."""

    kind = "transfer"

    def __init__(self, source_key: str, target_key: str, target_index: int, params: Params,
                 landmarks: tuple[tuple[str, int, SurfacePoint], ...]):
        super().__init__()
        self.source_key, self.target_key, self.index = source_key, target_key, target_index
        self.params = params
        self.landmarks = landmarks  # (label, version, point on the source as given)

    def run(self, state: WorkerState):
        state.set_params(self.params)
        source = state.prepared.get(self.source_key)
        target = state.prepared.get(self.target_key)
        if source is None or target is None:
            return
        if source.n_features == 0 or target.n_features == 0:
            which = "source" if source.n_features == 0 else "target"
            msg = f"no feature points on the {which} (a shape without tips, such as a sphere)"
            yield TransferBatch(self.target_key, tuple(
                (ver, LandmarkResult(lab, None, 0.0, status=msg)) for lab, ver, _ in self.landmarks), msg)
            return
        if (self.source_key, self.target_key) not in state.sessions:
            yield Progress("refine", self.index, 0.5, f"{target.name}: matching and refining")
        session = state.session(self.source_key, self.target_key)
        far_via, vias = state.routes.get((self.source_key, self.target_key), (None, ()))

        @cache
        def plan(i: int):
            label, _, point = self.landmarks[i]
            return plan_landmark(source, Landmark(label, point), self.params)

        versions = [version for _, version, _ in self.landmarks]

        def direct(target_key: str) -> list[LandmarkResult]:
            return state.direct_answers(self.source_key, target_key, self.landmarks, plan)

        # Through each intermediate target; the answers kept as ltmg_core.family keeps them.
        others = [through(state.prepared[via], target, direct(via), self.params, state.session(via, self.target_key))
                  for via in vias]
        chosen = kept_answers(partial(direct, self.target_key), others, self.params)
        out = list(zip(versions, chosen, strict=True))
        # The map shown as behind them: the direct one, or the far-pose route's two legs.
        legs = [session] if far_via is None else [state.session(self.source_key, far_via),
                                                  state.session(far_via, self.target_key)]
        yield TransferBatch(self.target_key, tuple(out), None, max(leg.map_distortion for leg in legs),
                            max(leg.repaired_share for leg in legs), any(leg.descriptor_start for leg in legs))


class PartTransferJob(Job):
    """Transfer source landmarks that lie on the source's other parts (a mandible beside a skull)
    to one target: each part on its own, to the target's corresponding part, as ``ltmg transfer``
    does (:mod:`ltmg_core.parts`: carried where the part has the source part's triangulation,
    else a direct map between the two parts, each prepared once). Points are in the whole
    meshes' numbering (:class:`~ltmg_core.parts.PartNumbering`) both ways."""

    kind = "transfer"

    def __init__(self, source_key: str, source: PartNumbering, target_key: str, target_name: str,
                 target: PartNumbering, target_index: int, params: Params,
                 landmarks: tuple[tuple[str, int, SurfacePoint], ...]):
        super().__init__()
        self.source_key, self.source = source_key, source
        self.target_key, self.target_name, self.target = target_key, target_name, target
        self.index, self.params = target_index, params
        self.landmarks = landmarks  # (label, version, point on the source's whole mesh)

    def run(self, state: WorkerState):
        state.set_params(self.params)
        paired = corresponding_parts(list(self.source.parts), list(self.target.parts), self.params.shared_triangulation)
        ambiguous = ambiguous_ranks(list(self.source.parts)), ambiguous_ranks(list(self.target.parts))
        by_size = []
        on_part: dict[int, list[tuple[int, Landmark]]] = {}
        for label, version, point in self.landmarks:
            rank, local = self.source.to_part(point)
            if rank:
                on_part.setdefault(rank, []).append((version, Landmark(label, local)))
        out = []
        for rank, items in sorted(on_part.items()):
            part = self.source.parts[rank - 1]
            versions, lms = [v for v, _ in items], [lm for _, lm in items]
            if rank not in paired:
                out += [(v, LandmarkResult(lm.label, None, 0.0, status=no_corresponding_part(part)))
                        for v, lm in items]
                continue
            try:
                target_part, carried = paired[rank]
                if carried:
                    results = shared_triangulation_result(lms, target_part.V, target_part.F).landmarks
                else:
                    yield Progress("refine", self.index, 0.5, f"{self.target_name}: part {target_part.rank}")
                    results = yield from self._transfer(state, rank, target_part, lms)
                    if rank in ambiguous[0] or target_part.rank in ambiguous[1]:
                        by_size.append(rank)
                results = [result_from_parts(res, self.source, rank, self.target, target_part.rank) for res in results]
            except LtmgError as exc:
                results = [LandmarkResult(lm.label, None, 0.0, status=str(exc)) for lm in lms]
            except Exception as exc:  # a bug must not lose the other parts' landmarks
                log.error("part %d to %s failed:\n%s", rank, self.target_name, traceback.format_exc())
                results = [LandmarkResult(lm.label, None, 0.0, status=f"internal error: {exc.__class__.__name__}")
                           for lm in lms]
            out += [(version, replace(res, status=part_status(res.status, part)))
                    for version, res in zip(versions, results, strict=True)]
        note = None
        if by_size:
            note = (f"{self.target_name}: the source's part(s) {', '.join(map(str, by_size))} paired with a part of "
                    "nearly the same size as another: check that the landmarks there are on the right one")
        yield TransferBatch(self.target_key, tuple(out), parts_only=True, note=note)

    def _transfer(self, state: WorkerState, rank: int, target_part, lms: list[Landmark]):
        """The landmarks on source part ``rank`` transferred to ``target_part`` (a generator of
        the parts' preparation progress, returning the results: a large part can be cancelled)."""
        part = self.source.parts[rank - 1]
        check_transferable(part, target_part)
        keys = part_key(self.source_key, rank), part_key(self.target_key, target_part.rank)
        names = f"source part {rank}", f"{self.target_name} part {target_part.rank}"
        for key, p, name in zip(keys, (part, target_part), names, strict=True):
            if key not in state.prepared:
                state.prepared[key] = yield from iter_prepare(p.V, p.F, self.params, name, self.index)
        source, target = (state.prepared[k] for k in keys)
        if source.n_features == 0 or target.n_features == 0:
            which = "source's" if source.n_features == 0 else "target's"
            raise LtmgError(f"no feature points on the {which} part")
        session = state.session(*keys)
        plans = []
        for lm in lms:
            try:
                plans.append(plan_landmark(source, lm, self.params))
            except LtmgError as exc:
                plans.append(exc)
        found = iter(session.transfer_many([p for p in plans if not isinstance(p, Exception)]))
        return [LandmarkResult(lm.label, None, 0.0, status=str(p)) if isinstance(p, Exception) else next(found)
                for lm, p in zip(lms, plans, strict=True)]


class RouteJob(Job):
    """Decide how each target of the family is reached: directly, or through a milder target when
    its own map is far (ltmg_core.family). Later transfers to it follow that route."""

    kind = "route"

    def __init__(self, source_key: str, family: tuple[str, ...], params: Params):
        super().__init__()
        self.source_key, self.family, self.params = source_key, family, params

    def run(self, state: WorkerState):
        state.set_params(self.params)
        source = state.prepared.get(self.source_key)
        members = [k for k in self.family if k in state.prepared and state.prepared[k].n_features]
        if source is None or source.n_features == 0 or len(members) < 2:
            return
        direct = []
        for i, key in enumerate(members):
            if (self.source_key, key) not in state.sessions:
                yield Progress("refine", None, i / len(members), f"{state.prepared[key].name}: matching and refining")
            direct.append(state.session(self.source_key, key).map_distortion)
        # One step per leg of the routes (each a whole map, a second or more): reported, and the
        # job can be cancelled between them.
        legs = legs_to_measure(direct, self.params)
        measured = {}
        for j, (m, t) in enumerate(legs):
            if (members[m], members[t]) not in state.sessions:
                names = f"{state.prepared[members[m]].name} -> {state.prepared[members[t]].name}"
                yield Progress("route", None, j / len(legs),
                               f"routes through the family: {names} ({j + 1} of {len(legs)})")
            measured[(m, t)] = state.session(members[m], members[t]).map_distortion
        routes = []
        chosen = choose_routes(direct, lambda m, t: measured[(m, t)], self.params)
        for key, route in zip(members, chosen, strict=True):
            via = members[route.via] if route.via is not None else None
            opinions = tuple(members[m] for m in route.opinions)
            if opinions:
                state.routes[(self.source_key, key)] = (via, opinions)
            else:
                state.routes.pop((self.source_key, key), None)
            routes.append((key, via, opinions))
        yield RouteInfo(self.source_key, tuple(routes))


class ForgetJob(Job):
    """Drop what the worker holds for meshes the window no longer shows."""

    kind = "forget"

    def __init__(self, keys: tuple[str, ...]):
        super().__init__()
        self.keys = keys

    def run(self, state: WorkerState):
        for key in self.keys:
            state.forget(key)
        yield from ()


class PathsJob(Job):
    """Geodesic paths between vertex pairs on one mesh (edge-flip geodesics)."""

    kind = "paths"

    def __init__(self, mesh_key: str, tag: str, V: np.ndarray, F: np.ndarray, pairs: tuple[tuple[int, int], ...]):
        super().__init__()
        self.mesh_key, self.tag, self.V, self.F, self.pairs = mesh_key, tag, V, F, pairs

    def run(self, state: WorkerState):
        import potpourri3d as pp3d

        solver = state.path_solvers.get(self.mesh_key)
        if solver is None:
            try:
                solver = pp3d.EdgeFlipGeodesicSolver(np.asarray(self.V), np.asarray(self.F))
            except RuntimeError:
                solver = False  # non-manifold mesh: straight segments instead
            state.path_solvers[self.mesh_key] = solver
        lines = []
        for a, b in self.pairs:
            if a == b:
                continue
            if solver:
                try:
                    lines.append(np.asarray(solver.find_geodesic_path(int(a), int(b))))
                    continue
                except RuntimeError:
                    pass
            lines.append(np.asarray(self.V)[[a, b]])
        yield Paths(self.mesh_key, self.tag, tuple(lines))


def next_job(pending: deque) -> Job:
    """Take the job to run next: transfers (those of landmarks on other parts too) and paths,
    what the user waits for, before preparations and routes, each kind in submission order. A
    target's transfers are asked for once it is prepared, so with many targets opened at once the
    first is painted while the others are still being prepared, instead of after all of them."""
    job = next((j for j in pending if isinstance(j, TransferJob | PartTransferJob | PathsJob)), pending[0])
    pending.remove(job)
    return job


def _worker_main(jobs, results, cancel_below) -> None:
    """The worker process: run jobs until told to stop, skipping and interrupting cancelled ones."""
    logging.basicConfig(level=logging.WARNING)
    one_blas_thread()  # the answers of ltmg transfer, whatever its --jobs
    if hasattr(os, "nice"):
        # On a machine with few cores the engine would otherwise compete with the window for the CPU;
        # at a lower priority it still gets every idle cycle, and the event loop never waits for it.
        os.nice(5)
    state = WorkerState()
    # The window's pid as recorded when it spawned us: os.getppid() read here, after a second or
    # more of imports, would already be init's if the window died meanwhile, and never change.
    parent = multiprocessing.parent_process()
    window = parent.pid if parent is not None else os.getppid()
    pending: deque[Job] = deque()
    grace = 0.0
    while True:
        incoming = []
        try:
            if state.idle_work and not pending and not grace:
                incoming.append(jobs.get_nowait())
            elif not pending or grace:
                incoming.append(jobs.get(timeout=PARENT_CHECK_SECONDS if not pending else grace))
            while True:
                incoming.append(jobs.get_nowait())
        except queue.Empty:
            pass
        if None in incoming:
            return
        pending.extend(incoming)
        if not pending:
            if os.getppid() != window:  # the window died without stopping us (killed, a crash)
                return
            state.run_idle_step()
            continue
        job = next_job(pending)
        grace = 0.0
        if job.id < cancel_below.value:
            results.put(("done", job.id, None))
            continue
        try:
            for payload in job.run(state):
                if job.id < cancel_below.value:
                    break
                results.put(("event", job.id, payload))
                if isinstance(payload, PreparedInfo) and job.index is not None:
                    # The window answers a prepared target with its transfers within
                    # milliseconds: wait that long for them before preparing the next one.
                    grace = TRANSFER_GRACE_SECONDS
        except LtmgError as exc:
            results.put(("failed", job.id, str(exc)))
        except Exception as exc:  # a bug in one job must not kill the worker
            log.error("job %s failed:\n%s", job.kind, traceback.format_exc())
            results.put(("failed", job.id, f"internal error: {exc.__class__.__name__}: {exc}"))
        results.put(("done", job.id, None))
