"""Points on a triangle mesh: (face, barycentric coordinates), and closest-point queries."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class SurfacePoint:
    """A point on a mesh surface.

    Attributes
    ----------
    face : int
    bary : (3,) float
        Barycentric coordinates on the face's corners, summing to one.
    xyz : (3,) float
    """

    face: int
    bary: np.ndarray
    xyz: np.ndarray

    @classmethod
    def on(cls, V: np.ndarray, F: np.ndarray, face: int, bary) -> SurfacePoint:
        """Build from a face and barycentric coordinates (clipped and renormalized)."""
        b = np.clip(np.asarray(bary, dtype=float), 0.0, None)
        s = b.sum()
        b = b / s if s > 0 else np.full(3, 1.0 / 3.0)
        return cls(face=int(face), bary=b, xyz=b @ V[F[int(face)]])

    @classmethod
    def at_vertex(cls, V: np.ndarray, F: np.ndarray, vertex: int) -> SurfacePoint:
        """The point at a vertex, on the first face that uses it (inverse of :meth:`nearest_vertex`)."""
        face = int(np.flatnonzero((vertex == F).any(axis=1))[0])
        return cls.on(V, F, face, (F[face] == vertex).astype(float))

    def nearest_vertex(self, F: np.ndarray) -> int:
        """The face corner with the largest barycentric weight."""
        return int(F[self.face][int(np.argmax(self.bary))])


def closest_points_on_triangles(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray):
    """Closest point of each triangle (A, B, C) to each point P (Ericson, Real-Time Collision
    Detection, 5.1.5), vectorized over rows.

    Parameters
    ----------
    P, A, B, C : (k, 3) float

    Returns
    -------
    bary : (k, 3) float
    dist : (k,) float
    """
    ab, ac, ap = B - A, C - A, P - A
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = P - B
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = P - C
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    k = len(P)
    bary = np.zeros((k, 3))
    done = np.zeros(k, dtype=bool)

    def put(mask, b):
        nonlocal done
        m = mask & ~done
        bary[m] = b[m] if b.ndim == 2 else b
        done |= m

    eps = 1e-300
    put((d1 <= 0) & (d2 <= 0), np.array([1.0, 0, 0]))
    put((d3 >= 0) & (d4 <= d3), np.array([0, 1.0, 0]))
    v = d1 / np.where(np.abs(d1 - d3) > eps, d1 - d3, eps)
    put((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - v, v, np.zeros(k)], 1))
    put((d6 >= 0) & (d5 <= d6), np.array([0, 0, 1.0]))
    w = d2 / np.where(np.abs(d2 - d6) > eps, d2 - d6, eps)
    put((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - w, np.zeros(k), w], 1))
    den = (d4 - d3) + (d5 - d6)
    w = (d4 - d3) / np.where(np.abs(den) > eps, den, eps)
    put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), np.stack([np.zeros(k), 1 - w, w], 1))
    denom = va + vb + vc
    denom = np.where(np.abs(denom) > eps, denom, eps)
    v, w = vb / denom, vc / denom
    put(np.ones(k, dtype=bool), np.stack([1 - v - w, v, w], 1))
    Q = bary[:, :1] * A + bary[:, 1:2] * B + bary[:, 2:] * C
    return bary, np.linalg.norm(P - Q, axis=1)


class ClosestPointFinder:
    """Closest surface point queries on one mesh (KD-tree on vertices, then incident faces).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    k_vertices : int
        Nearest vertices whose incident faces are tested per query.
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, k_vertices: int = 12):
        self.V, self.F = V, F
        self.tree = cKDTree(V)
        m = len(F)
        self.inc = sp.csr_matrix(
            (np.ones(3 * m, dtype=bool), (F.ravel(), np.repeat(np.arange(m), 3))), shape=(len(V), m)
        )
        self.k = min(k_vertices, len(V))

    def query(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest points to P.

        Parameters
        ----------
        P : (p, 3) float

        Returns
        -------
        faces : (p,) int
        bary : (p, 3) float
        dist : (p,) float
        """
        P = np.atleast_2d(np.asarray(P, dtype=float))
        _, nn = self.tree.query(P, k=self.k)
        nn = np.asarray(nn).reshape(len(P), -1)
        faces = np.empty(len(P), dtype=np.int64)
        bary = np.empty((len(P), 3))
        dist = np.empty(len(P))
        for i, p in enumerate(P):
            cand = np.unique(self.inc[nn[i]].indices)
            tri = self.V[self.F[cand]]
            rep = np.repeat(p[None], len(cand), axis=0)
            b, d = closest_points_on_triangles(rep, tri[:, 0], tri[:, 1], tri[:, 2])
            j = int(np.argmin(d))
            faces[i], bary[i], dist[i] = cand[j], b[j], d[j]
        return faces, bary, dist


def points_from_bary(V: np.ndarray, F: np.ndarray, faces, bary) -> np.ndarray:
    """xyz of surface points, (p, 3)."""
    faces = np.asarray(faces, dtype=np.int64)
    bary = np.asarray(bary, dtype=float).reshape(-1, 3)
    return np.einsum("pc,pcd->pd", bary, V[F[faces]])
