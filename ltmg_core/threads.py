"""Threads: one BLAS thread for the engine, and steps run in a thread beside the others.

One BLAS thread, so that the engine's answers do not depend on the process that runs it.

OpenBLAS splits some reductions among its threads, and the rounding of a sum depends on how it
was split. Where that decides between two near-equal maps (a candidate map, the nearest source
vertex of a round trip), a process with two BLAS threads answered otherwise than a ``--jobs``
worker, which has one: measured on TOSCA cat0 -> cat1..cat10 (100 landmarks), 55 answers of cat5
moved by up to 0.04 sqrt(area). With one thread everywhere the rows are the same, and it is not
slower: the engine's matrices are small (8 TOSCA-5k targets, three runs each: 12.3-13.2 s with
one BLAS thread, 12.1-13.8 s with two).

The engine is otherwise mostly one thread (those 8 targets used 1.06 s of CPU per second). A step
that releases the interpreter lock (sparse solves, BLAS, a nogil numba loop such as the batched
heat solves of :mod:`ltmg_core.heat`) runs in a :class:`Background` thread beside the others, on
the core they leave idle; potpourri3d's heat solves, which hold the lock, have their batches
shared with a helper process instead (:mod:`ltmg_core.solve_helper`).
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

from threadpoolctl import threadpool_limits


def one_blas_thread() -> threadpool_limits:
    """Limit BLAS to one thread in this process: for the whole process when called, or, used as
    a context manager, until the block ends (the earlier limits are then restored)."""
    return threadpool_limits(limits=1, user_api="blas")


def usable_cores() -> int:
    """The cores this process may run on (its affinity where the system tells it)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


# A process that shares the cores with others like it (an ``ltmg transfer --jobs`` worker) runs
# these steps in place: the processes already keep every core busy, and threads would only
# contend with them.
IN_PLACE = os.environ.get("LTMG_STEPS_IN_PLACE") == "1"


class Background:
    """A function running in a thread of its own (in place, at once, when :data:`IN_PLACE`);
    ``result()`` waits for it and gives its value, or raises what it raised."""

    def __init__(self, fn, *args):
        self._value = self._error = None
        self._thread = None
        if IN_PLACE:
            self._run(fn, args)
        else:
            self._thread = threading.Thread(target=self._run, args=(fn, args), daemon=True)
            self._thread.start()

    def _run(self, fn, args):
        try:
            self._value = fn(*args)
        except BaseException as exc:  # handed to the caller of result()
            self._error = exc

    def wait(self) -> None:
        if self._thread is not None:
            self._thread.join()

    def result(self):
        self.wait()
        if self._error is not None:
            raise self._error
        return self._value


class InOrder:
    """Functions run one after another beside the caller, each in a :class:`Background` that
    starts when the one before has ended; as a context manager, which waits for the last."""

    def __enter__(self) -> InOrder:
        self._last: Background | None = None
        return self

    def submit(self, fn, *args) -> Background:
        before = self._last

        def in_turn():
            if before is not None:
                before.wait()
            return fn(*args)

        self._last = Background(in_turn)
        return self._last

    def __exit__(self, *exc) -> None:
        if self._last is not None:
            self._last.wait()


def map_beside(fn, items) -> list:
    """``[fn(x) for x in items]``, the items shared out between two threads while the caller
    waits (in place when :data:`IN_PLACE`, or with one core). For functions of immutable inputs
    whose work is mostly numpy that releases the interpreter lock (sorts, exponentials, products)."""
    items = list(items)
    if IN_PLACE or len(items) < 2 or usable_cores() < 2:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(pool.map(fn, items))


MIN_HALF_ROWS = 256  # fewer rows are not worth a second thread
_beside: ThreadPoolExecutor | None = None
_beside_lock = threading.Lock()


def _forget_beside() -> None:
    global _beside, _beside_lock
    _beside, _beside_lock = None, threading.Lock()  # a forked child has no such thread


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_beside)


def in_halves(fn, n: int) -> None:
    """``fn(0, n)`` as ``fn(0, n // 2)`` here and ``fn(n // 2, n)`` in a thread beside, at once.

    For a function that fills rows ``[a, b)`` of an output, each row as alone, by work that
    releases the interpreter lock (BLAS products, nogil numba loops), in a step with the other
    core idle. In place when :data:`IN_PLACE`, with one core, or below ``2 * MIN_HALF_ROWS`` rows.
    """
    global _beside
    if IN_PLACE or n < 2 * MIN_HALF_ROWS or usable_cores() < 2:
        fn(0, n)
        return
    with _beside_lock:
        if _beside is None:
            _beside = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ltmg-beside")
        pool = _beside
    other = pool.submit(fn, n // 2, n)
    try:
        fn(0, n // 2)
    finally:
        other.result()
