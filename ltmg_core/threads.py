"""Threads: one BLAS thread for the engine, and steps run in a thread beside the others.

One BLAS thread, so that the engine's answers do not depend on the process that runs it.

OpenBLAS splits some reductions among its threads, and the rounding of a sum depends on how it
was split. Where that decides between two near-equal maps (a candidate map, the nearest source
vertex of a round trip), a process with two BLAS threads answered otherwise than a ``--jobs``
worker, which has one: measured on TOSCA cat0 -> cat1..cat10 (100 landmarks), 55 answers of cat5
moved by up to 0.04 sqrt(area). With one thread everywhere the rows are the same, and it is not
slower: the engine's matrices are small (8 TOSCA-5k targets, three runs each: 12.3-13.2 s with
one BLAS thread, 12.1-13.8 s with two).

The engine is otherwise mostly one thread (those 8 targets used 1.06 s of CPU per second): the
heat solves hold the interpreter lock. A step that releases it (sparse solves, BLAS, a nogil
numba loop) runs in a :class:`Background` thread beside them, on the core they leave idle.
"""

from __future__ import annotations

import threading

from threadpoolctl import threadpool_limits


def one_blas_thread() -> threadpool_limits:
    """Limit BLAS to one thread in this process: for the whole process when called, or, used as
    a context manager, until the block ends (the earlier limits are then restored)."""
    return threadpool_limits(limits=1, user_api="blas")


class Background:
    """A function running in a thread of its own; ``result()`` waits for it (and raises what it
    raised)."""

    def __init__(self, fn, *args):
        self._value = self._error = None
        self._thread = threading.Thread(target=self._run, args=(fn, args), daemon=True)
        self._thread.start()

    def _run(self, fn, args):
        try:
            self._value = fn(*args)
        except BaseException as exc:  # handed to the caller of result()
            self._error = exc

    def result(self):
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value
