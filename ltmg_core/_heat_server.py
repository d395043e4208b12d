"""The solve helper's process (see :mod:`ltmg_core.solve_helper`): run by path, it imports
nothing of ltmg_core (0.5 s and 56 MB to start, not 1.2 s and 200 MB).

Messages are pickled frames (8-byte little-endian length, then the pickle) on stdin and stdout:

* in: ``("mesh", key, V, F)`` factor a mesh; ``("solve", request, key, sources)`` solve those
  sources in that order (replacing the request in progress); ``("stop", request)``; end of input
  ends the process.
* out: ``(request, i, field)`` for the i-th source of a request, as the solver gives it.
"""

import contextlib
import os
import pickle
import queue
import struct
import sys
import threading
from collections import OrderedDict

MESHES_KEPT = 4  # factorizations kept (least recently used dropped)


def read_frame(stream):
    """One message from a binary stream (buffered or raw: short reads are continued); None at
    its end."""
    head = _read_exactly(stream, 8)
    if head is None:
        return None
    body = _read_exactly(stream, struct.unpack("<Q", head)[0])
    return None if body is None else pickle.loads(body)


def _read_exactly(stream, size: int):
    chunks = []
    while size:
        chunk = stream.read(size)
        if not chunk:
            return None
        chunks.append(chunk)
        size -= len(chunk)
    return b"".join(chunks)


def write_frame(stream, message) -> None:
    body = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(body)) + body)
    stream.flush()


def read_in_background(inp) -> queue.Queue:
    """A queue of the messages read from ``inp`` by a thread of its own (None last, at its end),
    so that a caller's message never waits for the work in progress."""
    incoming: queue.Queue = queue.Queue()

    def read_all():
        while True:
            message = read_frame(inp)
            incoming.put(message)
            if message is None:
                return

    threading.Thread(target=read_all, daemon=True).start()
    return incoming


def heat_solver(V, F):
    """potpourri3d's heat-method solver as the engine uses it (robust mode, t = h^2)."""
    import potpourri3d as pp3d

    return pp3d.MeshHeatMethodDistanceSolver(V, F, t_coef=1.0, use_robust=True)


def serve(inp, out) -> None:
    """Factor the meshes sent; solve the latest request's sources, sending each field, until they
    are done or the request is stopped or replaced."""
    incoming = read_in_background(inp)
    solvers: OrderedDict = OrderedDict()
    current = None  # [request, mesh key, sources, next index]
    while True:
        try:
            message = incoming.get() if current is None else incoming.get_nowait()
        except queue.Empty:
            message = ()
        if message is None:
            return
        if message:
            kind = message[0]
            if kind == "mesh":
                solvers[message[1]] = heat_solver(message[2], message[3])
                while len(solvers) > MESHES_KEPT:
                    solvers.popitem(last=False)
            elif kind == "solve":
                current = [message[1], message[2], message[3], 0]
                if message[2] in solvers:
                    solvers.move_to_end(message[2])  # as the caller counts it (see solve_helper)
            elif kind == "stop" and current is not None and current[0] == message[1]:
                current = None
            continue  # every waiting message is read before the next solve
        request, key, sources, i = current
        solver = solvers.get(key)
        if solver is None or i >= len(sources):
            current = None
            continue
        write_frame(out, (request, i, solver.compute_distance(int(sources[i]))))
        current[3] = i + 1


if __name__ == "__main__":
    # Frames go out on a copy of stdout; anything the native code prints goes to stderr.
    frames = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    with contextlib.suppress(BrokenPipeError, KeyboardInterrupt):  # the caller has gone (or is stopping)
        serve(sys.stdin.buffer, frames)
