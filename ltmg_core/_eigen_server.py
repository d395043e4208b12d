"""The eigenbasis helper's process (see :mod:`ltmg_core.eigen_helper`), run as
``python -m ltmg_core._eigen_server``.

Messages are pickled frames (as :mod:`ltmg_core._heat_server`'s) on stdin and stdout:

* out, once its imports and compiled code are loaded: ``("ready",)``;
* in: ``(request, V, F, k)``; out: ``(request, (evals, evecs), None)``, or
  ``(request, None, message)`` when :func:`ltmg_core.spectral.laplacian_eigenbasis` raised.

Requests are answered in order; end of input ends the process.
"""

import contextlib
import os
import sys

import numpy as np

from ltmg_core._heat_server import read_in_background, write_frame
from ltmg_core.spectral import laplacian_eigenbasis


def _torus(rings: int = 8, segments: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A small closed grid torus, to load the compiled code before the first request."""
    u, v = np.meshgrid(np.arange(rings) * 2 * np.pi / rings, np.arange(segments) * 2 * np.pi / segments, indexing="ij")
    V = np.stack([(2 + np.cos(v)) * np.cos(u), (2 + np.cos(v)) * np.sin(u), np.sin(v)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a, b = i * segments + j, ((i + 1) % rings) * segments + j
    c, d = ((i + 1) % rings) * segments + (j + 1) % segments, i * segments + (j + 1) % segments
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return V, F.astype(np.int64)


def serve(inp, out) -> None:
    incoming = read_in_background(inp)  # a request is never kept waiting by the one computed
    laplacian_eigenbasis(*_torus(), 5)
    write_frame(out, ("ready",))
    while True:
        message = incoming.get()
        if message is None:
            return
        request, V, F, k = message
        try:
            write_frame(out, (request, laplacian_eigenbasis(V, F, k), None))
        except Exception as exc:  # the caller computes it itself, and sees the error there
            write_frame(out, (request, None, repr(exc)))


if __name__ == "__main__":
    # Frames go out on a copy of stdout; anything the native code prints goes to stderr.
    frames = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    with contextlib.suppress(BrokenPipeError, KeyboardInterrupt):  # the caller has gone (or is stopping)
        serve(sys.stdin.buffer, frames)
