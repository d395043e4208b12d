"""A helper process for the Laplace-Beltrami eigenbasis of the meshes being prepared.

A preparation (:mod:`ltmg_core.prepare`) computes the eigenbasis beside its other stages. In a
thread it takes the interpreter lock from them: robust-laplacian holds it while it builds the
Laplacian (about 25 ms on a 5k-vertex mesh), and ARPACK's loop runs Python between its steps.
In a process of its own it only takes the core the others leave (and the descriptor's
searches then keep to one thread). Measured on 8 TOSCA-5k targets with 100 landmarks, in one
process, thread and helper in turns (48 pairs): median 0.988 -> 0.943 s per target all-in, the
helper faster in 42 pairs.

The eigenpairs are the same to the bit: the helper runs the same function
(:func:`ltmg_core.spectral.laplacian_eigenbasis`) of the same libraries on the same arrays with
one BLAS thread, and it is used only when this process's BLAS is limited to one thread too (as
``ltmg transfer``, ``ltmg evaluate`` and the app run the engine). Checked by
``tests/test_eigen_helper.py``.

The helper (``_eigen_server.py``) is started on first use, one per process, and says when its
imports and compiled code are loaded (1-2 s). Until then, and wherever it is not used (where
the heat-solve helper is not either, see :func:`ltmg_core.solve_helper.enabled`, or when
``LTMG_EIGEN_HELPER=0``), the eigenbasis is computed in a thread as before; if the helper fails
or ends, the caller computes it itself.
"""

from __future__ import annotations

import itertools
import logging
import os
import sys
import threading
import time
import weakref

import numpy as np
from threadpoolctl import threadpool_info

from . import solve_helper
from .solve_helper import HelperProcess, SharedHelper
from .spectral import laplacian_eigenbasis
from .threads import Background

__all__ = ["EigenHelper", "EigenbasisBeside", "enabled", "shared_helper"]

log = logging.getLogger(__name__)

_PACKAGE_PARENT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def enabled() -> bool:
    """Whether this process computes eigenbases in a helper (see the module docstring)."""
    return os.environ.get("LTMG_EIGEN_HELPER", "1") != "0" and solve_helper.helpers_allowed()


def one_blas_thread_here() -> bool:
    """Whether every BLAS this process has loaded is limited to one thread."""
    pools = [p for p in threadpool_info() if p.get("user_api") == "blas"]
    return bool(pools) and all(p.get("num_threads") == 1 for p in pools)


class EigenHelper(HelperProcess):
    """The eigenbasis helper process and the caller's side of its protocol (one reader at a
    time)."""

    def __init__(self):
        path = os.pathsep.join(p for p in (_PACKAGE_PARENT, os.environ.get("PYTHONPATH", "")) if p)
        super().__init__([sys.executable, "-m", "ltmg_core._eigen_server"], {"PYTHONPATH": path})
        self._ids = itertools.count(1)
        # Reentrant: forget() may run from a finalizer in the thread that holds it (a collection
        # during take()).
        self._lock = threading.RLock()
        self._ready = False
        self._waiting: set[int] = set()  # requests sent and not taken or forgotten
        self._answers: dict[int, tuple] = {}
        self.answered = 0  # eigenbases it computed that were used

    def ready(self) -> bool:
        """Whether the helper has loaded its code and can take a request now (never waits)."""
        if not self._lock.acquire(blocking=False):
            return False  # another thread is reading an answer
        try:
            while not self._ready and self.alive() and self._readable():
                self._read_one()
            return self._ready and self.alive()
        finally:
            self._lock.release()

    def wait_ready(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for :meth:`ready`."""
        deadline = time.monotonic() + timeout
        while not self.ready():
            if not self.alive() or time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        return True

    def submit(self, V: np.ndarray, F: np.ndarray, k: int) -> int | None:
        """Send a request; its number, or None when it could not be sent now."""
        if not self._lock.acquire(blocking=False):
            return None
        try:
            request = next(self._ids)
            message = (request, np.asarray(V, dtype=float), np.asarray(F, dtype=np.int64), int(k))
            if not self.alive() or not self._send(message):
                return None
            self._waiting.add(request)
            return request
        finally:
            self._lock.release()

    def take(self, request: int):
        """The answer to a request, waiting for it: ``(evals, evecs)``, or None when the helper
        failed on it or has ended."""
        with self._lock:
            while request not in self._answers and self.alive():
                self._read_one()
            self._waiting.discard(request)
            value, error = self._answers.pop(request, (None, "the helper ended"))
        if error is not None:
            log.warning("the eigenbasis helper did not compute a basis (%s); computing it here", error)
            return None
        self.answered += 1
        return value

    def forget(self, request: int) -> None:
        """Drop a request whose answer will not be taken (now or when it comes)."""
        with self._lock:
            self._waiting.discard(request)
            self._answers.pop(request, None)

    def _read_one(self) -> None:
        message = self._receive()
        if message == ("ready",):
            self._ready = True
        elif message is not None and message[0] in self._waiting:
            self._answers[message[0]] = message[1:]


class EigenbasisBeside:
    """``laplacian_eigenbasis(V, F, k)`` computed beside the caller: in the helper when it is
    ready, else in a thread (:class:`ltmg_core.threads.Background`); ``result()`` waits for it.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    k : int
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, k: int):
        self._args = (V, F, k)
        self._helper = shared_helper()
        self._request = self._thread = None
        if self._helper is not None and self._helper.ready() and one_blas_thread_here():
            self._request = self._helper.submit(V, F, k)
        if self._request is None:
            self._thread = Background(laplacian_eigenbasis, V, F, k)
        else:
            weakref.finalize(self, self._helper.forget, self._request)  # an abandoned preparation

    @property
    def in_helper(self) -> bool:
        """Whether the helper process computes it."""
        return self._thread is None

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """``(evals (k,), evecs (n, k))``, as :func:`~ltmg_core.spectral.laplacian_eigenbasis`."""
        if self._thread is not None:
            return self._thread.result()
        value = self._helper.take(self._request)
        return value if value is not None else laplacian_eigenbasis(*self._args)


_shared = SharedHelper(EigenHelper, enabled, "eigenbasis", "computing eigenbases in this process")


def shared_helper() -> EigenHelper | None:
    """This process's helper, started on first use; None where it is not used or has ended."""
    return _shared.get()
