"""One BLAS thread for the engine, so that its answers do not depend on the process that runs it.

OpenBLAS splits some reductions among its threads, and the rounding of a sum depends on how it
was split. Where that decides between two near-equal maps (a candidate map, the nearest source
vertex of a round trip), a process with two BLAS threads answered otherwise than a ``--jobs``
worker, which has one: measured on TOSCA cat0 -> cat1..cat10 (100 landmarks), 55 answers of cat5
moved by up to 0.04 sqrt(area). With one thread everywhere the rows are the same, and it is not
slower: the engine's matrices are small, and the numba loops already keep both cores busy
(8 TOSCA-5k targets, three runs each: 12.3-13.2 s with one BLAS thread, 12.1-13.8 s with two).
"""

from __future__ import annotations

from threadpoolctl import threadpool_limits


def one_blas_thread() -> threadpool_limits:
    """Limit BLAS to one thread in this process: for the whole process when called, or, used as
    a context manager, until the block ends (the earlier limits are then restored)."""
    return threadpool_limits(limits=1, user_api="blas")
