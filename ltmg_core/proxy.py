"""Working proxies of large meshes.

Every stage of the engine costs at least linear time in the vertex count and the heat method's
solves grow faster, so a 100k-vertex scan would take minutes. Nothing the method measures needs
that resolution: geodesic distances, feature points and the spectral basis are the same on a
faithful simplification. Meshes larger than ``Params.proxy_vertices`` are therefore prepared on
a quadric-error simplification (fast-simplification, the Garland-Heckbert algorithm), and surface
points are carried between the mesh and its proxy by closest-point projection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .mesh import clean_mesh, vertex_normals
from .surface import ClosestPointFinder, SurfacePoint

#: Share of the mean edge length by which a mesh is jittered before it is simplified (_jittered).
JITTER = 1e-3


def simplify(V: np.ndarray, F: np.ndarray, target_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric-error simplification to about ``target_vertices`` vertices, cleaned.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    target_vertices : int

    Returns
    -------
    V : (n', 3) float
    F : (m', 3) int
    """
    import fast_simplification

    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    reduction = float(np.clip(1.0 - target_vertices / max(len(V), 1), 0.0, 0.999))
    Vs, Fs = fast_simplification.simplify(_jittered(V, F), F, target_reduction=reduction)
    Vs, Fs, _ = clean_mesh(Vs, Fs)
    return Vs, Fs


def _jittered(V: np.ndarray, F: np.ndarray, share: float = JITTER) -> np.ndarray:
    """The vertices moved along their normals by a fixed pseudo-random ``share`` of the mean
    edge length. On a flat tessellation (a mesh subdivided at its edges' midpoints) every
    collapse costs zero and the simplifier stalls: a 1.28M-vertex subdivided TOSCA cat stopped at
    348k vertices after 118 s instead of 12.8k; moved by 0.001 of an edge, it reaches 12.8k in
    8.4 s. The surface moves by a thousandth of an edge, far below anything the engine measures;
    the collapses chosen do change, so the proxy is another triangulation of it (most answers
    alike, a fragile pose's by a few landmarks either way: docs/measurements.md)."""
    edges = V[F[:, 0]] - V[F[:, 1]]
    step = share * float(np.mean(np.linalg.norm(edges, axis=1)))
    rng = np.random.default_rng(0)  # the same proxy on every run
    return V + vertex_normals(V, F) * (step * rng.standard_normal(len(V)))[:, None]


@dataclass
class ProxyLink:
    """How a full-resolution mesh and its working proxy correspond.

    Attributes
    ----------
    V, F : full-resolution mesh
    proxy_to_full : (n_proxy,) int
        Nearest full-resolution vertex of each proxy vertex.
    shared_faces : int
        The proxy's first faces that are the mesh's own, on the same vertices (a mesh whose
        holes were closed, :mod:`ltmg_core.holes`): a point on one of them is the same point on
        both meshes.
    """

    V: np.ndarray
    F: np.ndarray
    proxy_V: np.ndarray
    proxy_F: np.ndarray
    proxy_to_full: np.ndarray
    shared_faces: int = 0
    _full_finder: ClosestPointFinder | None = None
    _proxy_finder: ClosestPointFinder | None = None

    @classmethod
    def build(cls, V, F, proxy_V, proxy_F) -> ProxyLink:
        n, m = len(V), len(F)
        shared = m if (len(proxy_V) >= n and len(proxy_F) >= m and np.array_equal(proxy_V[:n], V)
                       and np.array_equal(proxy_F[:m], F)) else 0
        # The mesh's own vertices are themselves; only the others are looked up.
        first = n if shared else 0
        _, nearest = cKDTree(V).query(proxy_V[first:])
        nearest = np.concatenate([np.arange(first), np.asarray(nearest, dtype=np.int64).reshape(-1)])
        return cls(V, F, proxy_V, proxy_F, nearest, shared)

    def to_proxy(self, point: SurfacePoint) -> SurfacePoint:
        """A full-resolution surface point carried onto the proxy."""
        if point.face < self.shared_faces:
            return SurfacePoint.on(self.proxy_V, self.proxy_F, point.face, point.bary)
        if self._proxy_finder is None:
            self._proxy_finder = ClosestPointFinder(self.proxy_V, self.proxy_F)
        f, b, _ = self._proxy_finder.query(point.xyz[None])
        return SurfacePoint.on(self.proxy_V, self.proxy_F, int(f[0]), b[0])

    def to_full(self, point: SurfacePoint) -> SurfacePoint:
        """A proxy surface point carried onto the full-resolution mesh."""
        if point.face < self.shared_faces:
            return SurfacePoint.on(self.V, self.F, point.face, point.bary)
        if self._full_finder is None:
            self._full_finder = ClosestPointFinder(self.V, self.F)
        f, b, _ = self._full_finder.query(point.xyz[None])
        return SurfacePoint.on(self.V, self.F, int(f[0]), b[0])
