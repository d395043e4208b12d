"""Holes in a surface, and their filling for the working mesh (beyond the paper).

Scans and captures have holes: where the scanner saw nothing (armpits, between the legs, the
soles), where a part was cut off. Around a hole the isocurves of the wave descriptor (4.2) are cut
short, which is what a tip looks like, so the rim of every hole became a feature point: with five
small holes in a TOSCA target, 1-2 of its 8-12 feature points sat on a rim, the matching lost up
to 3 true ones and the share of landmarks within 0.05 fell from 97.0 to 92.1%. Geodesics also
detour around a hole where the surface they stand for goes straight across.

So the engine works on a copy with its small holes closed (:func:`fill_holes`, a fan around each
rim's centroid; large open boundaries, such as a partial scan's, are left open) and carries the
answers back onto the mesh as given, as it does for a simplified proxy (:mod:`ltmg_core.proxy`).
"""

from __future__ import annotations

import numpy as np

from .mesh import half_edges, undirected_keys


def boundary_loops(F: np.ndarray) -> list[np.ndarray]:
    """The closed loops of boundary edges (edges of one face), each in its faces' order.

    Parameters
    ----------
    F : (m, 3) int

    Returns
    -------
    list of (k,) int
        Vertex loops; an edge ``loop[i] -> loop[i + 1]`` is an edge of a face in that face's
        cyclic order. Boundaries that do not close into simple loops (at non-manifold vertices)
        are left out.
    """
    F = np.asarray(F, dtype=np.int64)
    half = half_edges(F)
    key, _ = undirected_keys(half)
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    boundary = half[counts[inverse] == 1]
    if not len(boundary):
        return []
    starts, ends = boundary[:, 0], boundary[:, 1]
    if len(np.unique(starts)) != len(starts):  # a vertex where two boundaries touch: ambiguous
        keep = np.isin(starts, np.flatnonzero(np.bincount(starts) == 1))
        starts, ends = starts[keep], ends[keep]
    following = dict(zip(starts.tolist(), ends.tolist(), strict=True))
    loops, seen = [], set()
    for first in starts.tolist():
        if first in seen:
            continue
        loop, v = [first], following[first]
        seen.add(first)
        while v != first and v in following and v not in seen:
            loop.append(v)
            seen.add(v)
            v = following[v]
        if v == first and len(loop) >= 3:
            loops.append(np.array(loop, dtype=np.int64))
    return loops


def fill_holes(V: np.ndarray, F: np.ndarray, max_perimeter: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Close every boundary loop shorter than ``max_perimeter`` with a fan of triangles around a
    new vertex at the loop's centroid.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    max_perimeter : float
        In the units of ``V``.

    Returns
    -------
    V : (n + h, 3) float
        The vertices, then one per filled hole.
    F : (m + f, 3) int
        The faces, then the fans (oriented as the faces around them).
    filled : int
        How many holes were filled (h).
    """
    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    new_vertices, new_faces = [], []
    for loop in boundary_loops(F):
        ring = V[loop]
        if np.linalg.norm(ring - np.roll(ring, -1, axis=0), axis=1).sum() > max_perimeter:
            continue
        centre = len(V) + len(new_vertices)
        new_vertices.append(ring.mean(axis=0))
        # The rim edge a -> b runs this way in its face, so the fan's face runs b -> a.
        new_faces.append(np.stack([np.roll(loop, -1), loop, np.full(len(loop), centre)], axis=1))
    if not new_vertices:
        return V, F, 0
    return np.vstack([V, new_vertices]), np.vstack([F, *new_faces]), len(new_vertices)
