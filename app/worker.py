"""The background worker: runs ltmg_core off the GUI thread and reports through Qt signals.

The GUI sends jobs made of immutable data (arrays it no longer writes, tuples, ``Params``); the
worker alone owns the engine's state (prepared meshes, target sessions, geodesic path solvers)
and hands back plain results (``LandmarkResult``, vertex arrays, polylines). Jobs run one at a
time, transfers and paths before preparations and routes, each kind in submission order (see
:func:`app.jobs.next_job`); between the steps of a job (the ``Progress`` events of the engine's
generators) the worker checks whether the job was cancelled, and a cancelled job emits nothing
more. Only the GUI thread touches VTK.

The engine runs in a separate process, not a thread: it is CPU-bound Python and numpy, and in a
thread it competes with the GUI for the interpreter lock, which stalled the event loop for
hundreds of milliseconds (measured). A reader thread in the GUI process turns the worker's
messages into Qt signals. A worker process that dies (a crash in native code) is reported and
restarted; the window survives.
"""

from __future__ import annotations

import logging

from qtpy import QtCore

from .jobs import Job, _worker_main

log = logging.getLogger(__name__)


class _Reader(QtCore.QThread):
    """Forwards the worker process's messages as a Qt signal (runs in the GUI process)."""

    message = QtCore.Signal(str, int, object)

    def __init__(self, results, parent=None):
        super().__init__(parent)
        self.results = results

    def run(self) -> None:
        while True:
            try:
                kind, job_id, payload = self.results.get()
            except (EOFError, OSError):
                return
            if kind == "stop":
                return
            self.message.emit(kind, job_id, payload)


class EngineWorker(QtCore.QObject):
    """Runs jobs one after the other in a worker process; signals carry (job, payload)."""

    event = QtCore.Signal(object, object)
    failed = QtCore.Signal(object, str)
    finished_job = QtCore.Signal(object)
    restarted = QtCore.Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        import multiprocessing as mp

        self._mp = mp.get_context("spawn")
        self._jobs_by_id: dict[int, Job] = {}
        self._next_id = 0
        self._process = None
        self._health = QtCore.QTimer(self)
        self._health.timeout.connect(self._check_alive)

    def start(self) -> None:
        self._job_queue = self._mp.Queue()
        self._result_queue = self._mp.Queue()
        self._cancel_below = self._mp.Value("q", 0)
        self._process = self._mp.Process(
            target=_worker_main, args=(self._job_queue, self._result_queue, self._cancel_below),
            name="ltmg-worker", daemon=True,
        )
        self._process.start()
        self._reader = _Reader(self._result_queue, self)
        self._reader.message.connect(self._on_message)
        self._reader.start()
        self._health.start(1000)

    def submit(self, job: Job) -> Job:
        job.id = self._next_id
        self._next_id += 1
        self._jobs_by_id[job.id] = job
        self._job_queue.put(job)
        return job

    def cancel_all(self) -> None:
        """Cancel the running job and every queued one."""
        with self._cancel_below.get_lock():
            self._cancel_below.value = self._next_id
        for job in self._jobs_by_id.values():
            job.cancelled.set()

    def busy(self) -> bool:
        return bool(self._jobs_by_id)

    def _on_message(self, kind: str, job_id: int, payload) -> None:
        job = self._jobs_by_id.get(job_id)
        if job is None:
            return
        if kind == "event":
            self.event.emit(job, payload)
        elif kind == "failed":
            self.failed.emit(job, payload)
        elif kind == "done":
            del self._jobs_by_id[job_id]
            self.finished_job.emit(job)

    def _check_alive(self) -> None:
        if self._process is not None and not self._process.is_alive():
            log.error("the worker process died (exit code %s); restarting it", self._process.exitcode)
            lost = list(self._jobs_by_id.values())
            self._jobs_by_id.clear()
            self._health.stop()
            self._result_queue.put(("stop", -1, None))
            self._reader.wait(2000)
            self._discard_queues()
            self.start()
            for job in lost:
                self.failed.emit(job, "the worker crashed on this job (restarted)")
                self.finished_job.emit(job)
            self.restarted.emit()

    def stop(self) -> None:
        self._health.stop()
        if self._process is None:
            return
        self.cancel_all()
        self._job_queue.put(None)
        self._process.join(5)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(2)
        self._result_queue.put(("stop", -1, None))
        self._reader.wait(2000)
        self._discard_queues()
        self._process = None

    def _discard_queues(self) -> None:
        """Forget what the dead worker never read: otherwise the queue's feeder thread, blocked on
        a full pipe nobody reads, would keep the whole program from exiting."""
        for q in (self._job_queue, self._result_queue):
            q.cancel_join_thread()
            q.close()
