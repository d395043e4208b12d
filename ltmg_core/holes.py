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
A hole is measured by its rim's circle (:func:`rim_circumference`), not its length: a ragged rim,
faces lost one by one, is up to twice as long as a round one, and was left open. Where rims touch
at a vertex (two holes at a corner, a ragged rim pinched on itself), each loop goes on around its
own hole (:func:`boundary_loops`); such loops were left open too. Measured on the TOSCA-5k cases
with five holes cut in each target (`benchmarks/bench_robustness.py`, 2026-12-24): within 0.05,
93.1 -> 94.4%, the rims left open 27 of 52 before, none now. A patch of rings faired to a thin plate
(Liepa's "Filling holes in meshes", 2003) instead of the flat fan did worse there (93.5%) and on
the scan-like targets (within 0.10, 98.8 -> 97.2%).
"""

from __future__ import annotations

import numpy as np

from .mesh import half_edges, undirected_keys, vertex_normals


def boundary_loops(F: np.ndarray, V: np.ndarray | None = None) -> list[np.ndarray]:
    """The closed loops of boundary edges (edges of one face), each in its faces' order.

    Where boundaries touch at a vertex (two holes meeting at a corner, a ragged rim pinched on
    itself), that vertex has several boundary edges leaving it; with ``V``, a loop arriving there
    leaves by the first of them turning around the vertex normal through the hole (the side
    away from the faces of the edge it arrived by), so every loop is simple and goes around one
    hole. Without ``V``, such loops are left out.

    Parameters
    ----------
    F : (m, 3) int
    V : (n, 3) float, optional

    Returns
    -------
    list of (k,) int
        Vertex loops; an edge ``loop[i] -> loop[i + 1]`` is an edge of a face in that face's
        cyclic order. Each boundary edge is in at most one.
    """
    F = np.asarray(F, dtype=np.int64)
    half = half_edges(F)
    key, _ = undirected_keys(half)
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    boundary = half[counts[inverse] == 1]
    if not len(boundary):
        return []
    starts, ends = boundary[:, 0], boundary[:, 1]
    leaving: dict[int, list[int]] = {}
    for e, v in enumerate(starts.tolist()):
        leaving.setdefault(v, []).append(e)
    pinched = any(len(out) > 1 for out in leaving.values())
    normals = vertex_normals(V, F) if pinched and V is not None else None

    def following(e: int) -> int:
        """The boundary edge after edge ``e`` of ``boundary`` (-1 if none can be told)."""
        v = int(ends[e])
        out = leaving.get(v, [])
        if len(out) == 1:
            return out[0]
        if not out or normals is None:
            return -1
        # The faces lie clockwise of the ray v -> u (u the edge's start) around the normal,
        # the hole counterclockwise: the loop goes on along the first ray met that way.
        n = normals[v]
        back = V[starts[e]] - V[v]
        rays = V[ends[out]] - V[v]
        turn = np.mod(np.arctan2(np.cross(back, rays) @ n, rays @ back), 2.0 * np.pi)
        return out[int(np.argmin(np.where(turn > 0.0, turn, 2.0 * np.pi)))]

    loops, seen = [], np.zeros(len(boundary), dtype=bool)
    for first in range(len(boundary)):
        if seen[first]:
            continue
        loop, e = [], first
        while e >= 0 and not seen[e]:
            seen[e] = True
            loop.append(e)
            e = following(e)
        if e == first and len(loop) >= 3:
            loops.append(starts[np.array(loop)])
    return loops


def fill_holes(V: np.ndarray, F: np.ndarray, max_perimeter: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Close every boundary loop whose :func:`rim_circumference` is at most ``max_perimeter``
    with a fan of triangles around a new vertex at the loop's centroid.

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
    for loop in boundary_loops(F, V):
        ring = V[loop]
        if rim_circumference(ring) > max_perimeter:
            continue
        centre = len(V) + len(new_vertices)
        new_vertices.append(ring.mean(axis=0))
        # The rim edge a -> b runs this way in its face, so the fan's face runs b -> a.
        new_faces.append(np.stack([np.roll(loop, -1), loop, np.full(len(loop), centre)], axis=1))
    if not new_vertices:
        return V, F, 0
    return np.vstack([V, new_vertices]), np.vstack([F, *new_faces]), len(new_vertices)


def rim_circumference(rim: np.ndarray) -> float:
    """The size of a hole: 2 pi times its rim's mean distance from the rim's centroid, the
    circumference of a round hole. A ragged rim (a scan's, faces lost one by one) can be twice
    as long as that, so its length would leave small holes open.

    Parameters
    ----------
    rim : (k, 3) float

    Returns
    -------
    float
    """
    return float(2.0 * np.pi * np.linalg.norm(rim - rim.mean(axis=0), axis=1).mean())
