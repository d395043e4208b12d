"""A helper process for potpourri3d's heat solves, which threads cannot share.

Most meshes no longer come here: :mod:`ltmg_core.heat` solves a batch of sources at once, 3-10x
faster per source than potpourri3d. The meshes it does not take (more than
``geodesics.BATCH_VERTICES`` vertices, a vertex on no face) are solved by potpourri3d, which
holds the interpreter lock while it solves (2 x 100 solves in two threads take as long as 200 in
one). For those, a batch of solves
(:meth:`ltmg_core.geodesics.GeodesicSolver.from_vertices`) is therefore shared with a second
process that holds its own factorization of the same mesh: the caller solves the sources from
the front, the helper from the back, and they stop where they meet. The caller never waits for
the helper: what the helper has not sent when the caller gets there, the caller solves itself, so
a slow, busy or dead helper costs nothing but the core it would have used.

The fields are the same to the bit: the same library factors the same matrices in both
processes (checked by ``tests/test_solve_helper.py``), so the answers do not change.

The helper (``_heat_server.py``, a plain Python process: it imports no more than numpy and
potpourri3d, and never the caller's main module) is started on first use, one per process. It is
not used where it would only contend: in a process that shares the cores with others like it
(``threads.IN_PLACE``, the ``ltmg transfer --jobs`` workers), on one core, or when
``LTMG_SOLVE_HELPER=0``; nor off POSIX (it reads the pipe by ``select``) or in a frozen app.

Measured when every mesh was solved by potpourri3d (6 check pairs of TOSCA and Sumner, 100
landmarks, interleaved runs on one day): the helper solved 46% of the batched solves and saved
0.18-0.28 s per target, what those solves cost.
"""

from __future__ import annotations

import atexit
import contextlib
import itertools
import logging
import os
import pickle
import select
import subprocess
import sys
import threading
from collections import OrderedDict

import numpy as np

try:
    import fcntl
except ImportError:  # not POSIX: the helper is not used
    fcntl = None

from . import threads
from ._heat_server import MESHES_KEPT, heat_solver, read_frame, write_frame

__all__ = ["MIN_SHARED", "HelperProcess", "SharedHelper", "SolveHelper", "enabled", "heat_solver", "shared_helper"]

log = logging.getLogger(__name__)

PIPE_BYTES = 1 << 20  # the helper's output pipe, where the system allows it (Linux)
MIN_SHARED = 4  # fewer sources are solved in place: the helper's share would not pay its way
_SERVER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_heat_server.py")
# One thread for any BLAS the helper's imports start (the solves themselves use none).
_ONE_THREAD = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}


def enabled() -> bool:
    """Whether this process shares its heat solves with a helper (see the module docstring)."""
    return os.environ.get("LTMG_SOLVE_HELPER", "1") != "0" and helpers_allowed()


def helpers_allowed() -> bool:
    """Whether a helper process may be used here at all: not in a process that shares the cores
    with others like it (``threads.IN_PLACE``), on one core, off POSIX, or in a frozen app."""
    # A frozen app's sys.executable is the app itself, not a Python that could run the helper.
    return (not threads.IN_PLACE and threads.usable_cores() >= 2
            and os.name == "posix" and not getattr(sys, "frozen", False))  # select() on pipes: POSIX


class HelperProcess:
    """A helper process that reads pickled frames on its stdin and writes them on its stdout
    (``_heat_server.read_frame`` / ``write_frame``), with one BLAS thread.

    Parameters
    ----------
    args : list of str
        Its command line.
    env : dict, optional
        Variables added to this process's environment.
    """

    def __init__(self, args: list[str], env: dict | None = None):
        self._process = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         env={**os.environ, **_ONE_THREAD, **(env or {})})
        # Read unbuffered: select() sees what is in the pipe, not what a buffer has read ahead.
        self._out = self._process.stdout.raw
        self._broken = False

    @property
    def pid(self) -> int:
        return self._process.pid

    def alive(self) -> bool:
        return not self._broken and self._process.poll() is None

    def close(self) -> None:
        """End the helper: both pipes closed (it ends at the end of its input, or when it can no
        longer write); killed if it has not ended within a second."""
        try:
            self._process.stdin.close()
            self._process.stdout.close()
            self._process.wait(timeout=1.0)
        except (OSError, ValueError, subprocess.TimeoutExpired):
            self._process.kill()

    def _readable(self) -> bool:
        """Whether the helper has sent something not read yet."""
        try:
            return bool(select.select([self._out], [], [], 0)[0])
        except (OSError, ValueError):
            self._broken = True
            return False

    def _send(self, message) -> bool:
        """Write one frame; False (and the helper marked broken) when it cannot be written."""
        try:
            write_frame(self._process.stdin, message)
            return True
        except (OSError, ValueError):
            self._broken = True
            return False

    def _receive(self):
        """Read one frame (waiting for it); None when the helper has ended (then marked broken)."""
        try:
            message = read_frame(self._out)
        except (OSError, EOFError, ValueError, pickle.UnpicklingError):
            message = None
        if message is None:
            self._broken = True
        return message


class SharedHelper:
    """The one helper of a kind in this process: started on first use, given up for good when
    it ends or cannot start (the work is then done in this process), forgotten by a forked child
    (which must not talk to its parent's helper: the answers would cross).

    Parameters
    ----------
    start : callable
        Makes the helper (a :class:`HelperProcess`).
    enabled : callable
        Whether to use one in this process now.
    what : str
        Names it in the warnings ("heat-solve", "eigenbasis").
    instead : str
        What is done without it, for those warnings.
    """

    def __init__(self, start, enabled, what: str, instead: str):
        self._start, self._enabled, self._what, self._instead = start, enabled, what, instead
        self.helper = None
        self._dead = False
        self._lock = threading.Lock()
        if hasattr(os, "register_at_fork"):
            os.register_at_fork(after_in_child=self._forget)

    def _forget(self) -> None:
        self.helper, self._lock = None, threading.Lock()

    def get(self):
        """The helper, started if need be; None where it is not used or has ended."""
        if self._dead or not self._enabled():
            return None
        with self._lock:
            if self.helper is not None and not self.helper.alive():
                log.warning("the %s helper process ended; %s", self._what, self._instead)
                self.helper, self._dead = None, True
                return None
            if self.helper is None:
                try:
                    self.helper = self._start()
                except OSError as exc:
                    log.warning("no %s helper process (%s); %s", self._what, exc, self._instead)
                    self._dead = True
                    return None
                atexit.register(self.helper.close)
            return self.helper


class SolveHelper(HelperProcess):
    """The heat-solve helper process and the caller's side of its protocol."""

    def __init__(self):
        # Run by path through runpy: the server's folder (this package) is not put on its path.
        code = f"import runpy, sys; sys.path[:1] = [p for p in sys.path[:1] if p]; runpy.run_path({_SERVER!r}, " \
               "run_name='__main__')"
        super().__init__([sys.executable, "-c", code])
        if hasattr(fcntl, "F_SETPIPE_SZ"):
            # Room for a batch of fields (40 kB each on a 5k mesh), so that the helper does not
            # wait for this process to read them; Linux only (elsewhere it waits: less shared).
            with contextlib.suppress(OSError):
                fcntl.fcntl(self._process.stdout.fileno(), fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        self._ids = itertools.count(1)
        self._meshes: OrderedDict = OrderedDict()  # keys the helper holds, in its order
        self._lock = threading.Lock()
        self.solved_by_helper = 0  # fields it has sent that were used

    def register(self, key, V: np.ndarray, F: np.ndarray) -> None:
        """Have the helper factor a mesh now (beside this process), before its first batch."""
        with self._lock:
            self._register(key, V, F)

    def _register(self, key, V, F) -> None:
        # The helper keeps the same least-recently-used meshes: both count a mesh as used when it
        # is sent and when it is asked to solve on it.
        if key not in self._meshes:
            self._send(("mesh", key, np.asarray(V, dtype=float), np.asarray(F, dtype=np.int64)))
            self._meshes[key] = True
            while len(self._meshes) > MESHES_KEPT:
                self._meshes.popitem(last=False)

    def share(self, key, V: np.ndarray, F: np.ndarray, sources: np.ndarray, solve_here) -> list:
        """The raw field of each source (as ``solve_here(v)`` gives it), some from the helper.

        Parameters
        ----------
        key : hashable
            Names the mesh (V, F) for the helper, which factors it the first time.
        V : (n, 3) float
        F : (m, 3) int
        sources : (k,) int
        solve_here : callable
            Solves one source (int) in this process.
        """
        if not self._lock.acquire(blocking=False):  # another thread is sharing: not both
            return [solve_here(int(v)) for v in sources]
        try:
            return self._share(key, V, F, sources, solve_here)
        finally:
            self._lock.release()

    def _share(self, key, V, F, sources, solve_here) -> list:
        self._register(key, V, F)
        self._meshes.move_to_end(key)
        k = len(sources)
        request = next(self._ids)
        # The helper goes from the back: its i-th field is that of source k - 1 - i.
        self._send(("solve", request, key, [int(v) for v in sources[::-1]]))
        fields: list = [None] * k
        front, back = 0, k  # this process has solved [0, front), the helper [back, k)
        while front < back:
            fields[front] = solve_here(int(sources[front]))
            front += 1
            back = self._collect(request, fields, front, back)
        self.solved_by_helper += k - front
        self._send(("stop", request))  # what the helper still solves for it is dropped
        return fields

    def _collect(self, request: int, fields: list, front: int, back: int) -> int:
        """Read the fields the helper has sent (an older request's are dropped); the new back."""
        k = len(fields)
        while self._readable():
            message = self._receive()
            if message is None:  # the helper has ended
                return back
            got, i, field = message
            j = k - 1 - i
            if got == request and front <= j < back:
                fields[j] = field
                while back > front and fields[back - 1] is not None:
                    back -= 1
        return back


_shared = SharedHelper(SolveHelper, enabled, "heat-solve", "solving in this process alone")


def shared_helper() -> SolveHelper | None:
    """This process's helper, started on first use; None where it is not used or has died."""
    return _shared.get()
