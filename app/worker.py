"""The background worker: runs ltmg_core off the GUI thread and reports through Qt signals.

The GUI sends jobs made of immutable data (arrays it no longer writes, tuples, ``Params``); the
worker thread alone owns the engine's state (prepared meshes, target sessions, geodesic path
solvers) and hands back plain results (``LandmarkResult``, vertex arrays, polylines). Jobs run one
at a time in submission order; between the steps of a job (the ``Progress`` events of the engine's
generators) the worker checks whether the job was cancelled, and a cancelled job emits nothing
more. Only the GUI thread touches VTK.
"""

from __future__ import annotations

import logging
import queue
import threading
import traceback
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from qtpy import QtCore

from ltmg_core import Params, Progress
from ltmg_core.errors import LtmgError
from ltmg_core.prepare import PreparedMesh, iter_prepare
from ltmg_core.surface import SurfacePoint
from ltmg_core.transfer import Landmark, LandmarkResult, TargetSession, plan_landmark

log = logging.getLogger(__name__)


def frozen(a: np.ndarray) -> np.ndarray:
    """A read-only copy, safe to share with the worker thread."""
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


@dataclass(frozen=True)
class Paths:
    """Geodesic polylines on one mesh, for drawing a graph."""

    mesh_key: str
    tag: str
    polylines: tuple[np.ndarray, ...]


class Job:
    """A unit of work: ``run(state)`` is a generator of Progress and results."""

    kind = "job"

    def __init__(self):
        self.cancelled = threading.Event()

    def run(self, state: WorkerState) -> Iterator[object]:  # pragma: no cover - interface
        raise NotImplementedError


class WorkerState:
    """Engine objects owned by the worker thread."""

    def __init__(self):
        self.prepared: dict[str, PreparedMesh] = {}
        self.failed: dict[str, str] = {}
        self.sessions: dict[tuple[str, str], TargetSession] = {}
        self.path_solvers: dict[str, object] = {}
        self.params = Params()

    def forget(self, key: str) -> None:
        self.prepared.pop(key, None)
        self.failed.pop(key, None)
        self.path_solvers.pop(key, None)
        for k in [k for k in self.sessions if key in k]:
            del self.sessions[k]

    def set_params(self, params: Params) -> None:
        if params != self.params:
            self.params = params
            self.prepared.clear()
            self.failed.clear()
            self.sessions.clear()


class PrepareJob(Job):
    kind = "prepare"

    def __init__(self, mesh: MeshData, params: Params, index: int | None):
        super().__init__()
        self.mesh, self.params, self.index = mesh, params, index

    def run(self, state: WorkerState):
        state.set_params(self.params)
        if self.mesh.key in state.prepared or self.mesh.key in state.failed:
            return
        gen = iter_prepare(np.asarray(self.mesh.V), np.asarray(self.mesh.F), self.params, self.mesh.name, self.index)
        while True:
            try:
                ev = next(gen)
            except StopIteration as stop:
                prepared = stop.value
                break
            yield ev
        state.prepared[self.mesh.key] = prepared
        yield PreparedInfo(self.mesh.key, frozen(prepared.feature_vertices), prepared.n_features,
                           dict(prepared.timings))


class TransferJob(Job):
    """Transfer some source landmarks to one target (preparing the target session if needed)."""

    kind = "transfer"

    def __init__(self, source_key: str, target_key: str, target_index: int, params: Params,
                 landmarks: tuple[tuple[str, int, int, tuple[float, float, float]], ...]):
        super().__init__()
        self.source_key, self.target_key, self.index = source_key, target_key, target_index
        self.params = params
        self.landmarks = landmarks  # (label, version, face, bary)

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
                (ver, LandmarkResult(lab, None, 0.0, status=msg)) for lab, ver, _, _ in self.landmarks), msg)
            return
        key = (self.source_key, self.target_key)
        session = state.sessions.get(key)
        if session is None:
            yield Progress("refine", self.index, 0.5, f"{target.name}: matching and refining")
            session = TargetSession(source, target, self.params)
            session.anchors() if self.params.method == "refined" else None
            state.sessions[key] = session
        out = []
        for label, version, face, bary in self.landmarks:
            lm = Landmark(label, SurfacePoint.on(source.V, source.F, face, bary))
            out.append((version, session.transfer(plan_landmark(source, lm, self.params))))
        yield TransferBatch(self.target_key, tuple(out), None)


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


class EngineWorker(QtCore.QThread):
    """Runs jobs one after the other; ``event`` carries (job, payload) to the GUI thread."""

    event = QtCore.Signal(object, object)
    failed = QtCore.Signal(object, str)
    finished_job = QtCore.Signal(object)

    def __init__(self, parent=None):
        super().__init__(parent)
        self._queue: queue.Queue[Job | None] = queue.Queue()
        self._current: Job | None = None
        self._lock = threading.Lock()
        self.state = WorkerState()

    def submit(self, job: Job) -> Job:
        self._queue.put(job)
        return job

    def cancel_all(self, kinds: tuple[str, ...] | None = None) -> None:
        """Cancel the running job and drop the queued ones (of the given kinds)."""
        with self._lock:
            pending = []
            while True:
                try:
                    pending.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            for job in pending:
                if job is None or (kinds is not None and job.kind not in kinds):
                    self._queue.put(job)
                else:
                    job.cancelled.set()
            if self._current is not None and (kinds is None or self._current.kind in kinds):
                self._current.cancelled.set()

    def busy(self) -> bool:
        return self._current is not None or not self._queue.empty()

    def stop(self) -> None:
        self.cancel_all()
        self._queue.put(None)
        self.wait(10_000)

    def run(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            if job.cancelled.is_set():
                continue
            with self._lock:
                self._current = job
            try:
                for payload in job.run(self.state):
                    if job.cancelled.is_set():
                        break
                    self.event.emit(job, payload)
            except LtmgError as exc:
                if not job.cancelled.is_set():
                    self.failed.emit(job, str(exc))
            except Exception as exc:  # a bug in one job must not kill the worker
                log.error("job %s failed:\n%s", job.kind, traceback.format_exc())
                if not job.cancelled.is_set():
                    self.failed.emit(job, f"internal error: {exc.__class__.__name__}: {exc}")
            finally:
                with self._lock:
                    self._current = None
                self.finished_job.emit(job)
