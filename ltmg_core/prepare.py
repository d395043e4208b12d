"""Per-mesh preparation, computed once and reused for every landmark (paper 7.1).

A :class:`PreparedMesh` holds the heat-method solver (4.1), the convexity field and feature points
(4.2), the distance fields of the feature points and the full graph (4.3 / 6.1). Source and
target meshes are prepared the same way. :func:`iter_prepare` is a generator that yields
:class:`Progress` between stages so a caller can report and cancel; :func:`prepare_mesh` runs it
to the end.
"""

from __future__ import annotations

import time
from collections.abc import Generator
from dataclasses import dataclass, field

import numpy as np

from .descriptor import grid_samples, vertex_convexity
from .eigen_helper import EigenbasisBeside
from .features import average_geodesic_distance, feature_clusters, representatives
from .geodesics import GeodesicSolver, sqrt_area
from .holes import fill_holes
from .idw import quantile_function, quantile_levels
from .mesh import face_normals, vertex_adjacency, vertex_areas, vertex_normals
from .orientation import face_gradient_basis, triple_orientation, vertex_gradient_operator
from .params import Params
from .proxy import ProxyLink, simplify
from .spectral import wave_kernel_signature
from .surface import SurfacePoint


@dataclass(frozen=True)
class Progress:
    """A step of a long computation.

    Attributes
    ----------
    stage : str
        Short machine-readable name ("geodesics", "features", "graph", "match", "localize", ...).
    mesh : int or None
        Target index, or None for the source.
    fraction : float
        Completed share of that mesh's work, in [0, 1].
    message : str
        Human-readable.
    """

    stage: str
    mesh: int | None
    fraction: float
    message: str = ""


@dataclass
class PreparedMesh:
    """Everything computed once per mesh.

    Attributes
    ----------
    V : (n, 3) float
    F : (m, 3) int
    name : str
    scale : float
        sqrt(total area).
    vertex_area : (n,) float
    solver : GeodesicSolver
    gamma : (n,) float
        Convexity (Eq. 1).
    descriptor : (n, n_isocurves) float
    feature_vertices : (K,) int
    feature_fields : (K, n) float
        Heat-method distances from each feature point.
    weights : (K, K) float
        Full graph G_F: geodesic distances between feature points (symmetrized).
    quantiles : (K, q) float
        Area-weighted quantile functions of the feature fields (for the IDW fit).
    orientation : (K, K, K) float
        Turning sense of every triple of feature points (see :mod:`ltmg_core.orientation`).
    gradient_operator : (3n, n) sparse float
        Per-vertex gradients of per-vertex fields.
    face_gradients : (m, 3, 3) float
        Hat-function gradients per face (:func:`~ltmg_core.orientation.face_gradient_basis`).
    basis : (n, k) float or None
        Laplace-Beltrami eigenvectors, for the spectral refinement (``Params.method == "refined"``).
    wave_kernel : (n, E) float or None
        Wave kernel signature of every vertex (:func:`~ltmg_core.spectral.wave_kernel_signature`,
        ``Params.wks_energies``), for one of the starts of the refinement.
    proxy : ProxyLink or None
        Set when ``V, F`` are a working copy of the mesh as given: its small holes closed
        (:mod:`ltmg_core.holes`) and, for a large mesh, simplified (:mod:`ltmg_core.proxy`).
        Points are carried to and from the mesh as given by :meth:`working_point` and
        :meth:`full_point`.
    timings : dict of str to float
        Seconds per stage.
    """

    V: np.ndarray
    F: np.ndarray
    name: str
    scale: float
    vertex_area: np.ndarray
    solver: GeodesicSolver
    gamma: np.ndarray
    descriptor: np.ndarray
    cluster_labels: np.ndarray
    feature_vertices: np.ndarray
    feature_fields: np.ndarray
    weights: np.ndarray
    quantiles: np.ndarray
    vertex_normals: np.ndarray
    face_normals: np.ndarray
    orientation: np.ndarray
    gradient_operator: object
    face_gradients: np.ndarray
    basis: np.ndarray | None
    wave_kernel: np.ndarray | None = None
    proxy: ProxyLink | None = None
    timings: dict = field(default_factory=dict)
    cache: dict = field(default_factory=dict)

    def working_point(self, point: SurfacePoint) -> SurfacePoint:
        """A point of the mesh as given, on the mesh the engine works on (itself or its proxy)."""
        return self.proxy.to_proxy(point) if self.proxy is not None else point

    def full_point(self, point: SurfacePoint) -> SurfacePoint:
        """A point of the working mesh, on the mesh as given."""
        return self.proxy.to_full(point) if self.proxy is not None else point

    @property
    def full_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """``(V, F)`` of the mesh as given (not of its working proxy)."""
        return (self.proxy.V, self.proxy.F) if self.proxy is not None else (self.V, self.F)

    def full_vertices(self, vertices: np.ndarray) -> np.ndarray:
        """Working-mesh vertex indices as indices of the mesh as given."""
        v = np.asarray(vertices, dtype=np.int64)
        return self.proxy.proxy_to_full[v] if self.proxy is not None else v

    @property
    def n_features(self) -> int:
        return len(self.feature_vertices)

    @property
    def feature_descriptors(self) -> np.ndarray:
        """(K, n_isocurves) float."""
        return self.descriptor[self.feature_vertices]


def iter_prepare(
    V: np.ndarray, F: np.ndarray, params: Params, name: str = "", mesh_index: int | None = None
) -> Generator[Progress, None, PreparedMesh]:
    """Prepare one mesh, yielding progress between stages.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
        A cleaned mesh (see :func:`ltmg_core.mesh.clean_mesh`).
    params : Params
    name : str
    mesh_index : int, optional
        Reported in the progress events.

    Yields
    ------
    Progress

    Returns
    -------
    PreparedMesh
        As the generator's return value (``yield from`` gives it).
    """
    timings: dict[str, float] = {}
    given, working_copy = (V, F), False
    if params.hole_perimeter > 0:
        t0 = time.perf_counter()
        Vf, Ff, n_filled = fill_holes(V, F, params.hole_perimeter * sqrt_area(V, F))
        if n_filled:
            yield Progress("holes", mesh_index, 0.0, f"{name}: {n_filled} hole(s) closed on the working mesh")
            V, F, working_copy = Vf, Ff, True
            timings["holes"] = time.perf_counter() - t0
    if len(V) > 1.25 * params.proxy_vertices:
        t0 = time.perf_counter()
        yield Progress("simplify", mesh_index, 0.0, f"{name}: working proxy of {len(V)} vertices")
        V, F = simplify(V, F, params.proxy_vertices)
        working_copy = True
        timings["simplify"] = time.perf_counter() - t0
    link = ProxyLink.build(*given, V, F) if working_copy else None
    # The eigenbasis needs nothing of the stages before it: it is computed beside them, on the
    # core they leave idle, in a helper process where there is one (ltmg_core/eigen_helper.py),
    # else in a thread (much of its time is spent where the interpreter lock is released: sparse
    # solves, BLAS). In a thread, measured on 8 TOSCA-5k targets: preparation 4.4-4.5 -> 3.55-3.6
    # s, the same basis. A preparation abandoned midway lets it finish on its own.
    spectrum = EigenbasisBeside(V, F, params.spectral_k) if params.method == "refined" else None
    t0 = time.perf_counter()
    yield Progress("geodesics", mesh_index, 0.0, f"{name}: factoring the heat method")
    solver = GeodesicSolver(V, F)
    area = vertex_areas(V, F)
    scale = float(np.sqrt(area.sum()))
    adjacency = vertex_adjacency(F, len(V))
    timings["geodesics"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    yield Progress("descriptor", mesh_index, 0.15, f"{name}: intrinsic wave descriptor")
    # With the eigenbasis in the helper process on the other core, a second thread here would
    # only contend with it (8 TOSCA-5k targets, in turns: 39 ms less per target on one thread).
    gamma, D = vertex_convexity(
        V, F, params.descriptor_radius * scale, params.n_isocurves, params.descriptor_max_samples,
        threads=1 if spectrum is not None and spectrum.in_helper else None,
    )
    timings["descriptor"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    yield Progress("features", mesh_index, 0.5, f"{name}: feature points")
    clusters = feature_clusters(
        gamma, adjacency, area, params.alpha, params.gamma_tolerance, params.min_cluster_area,
        params.min_prominence,
    )
    labels, seeds = clusters.labels, clusters.seeds
    extremity = average_geodesic_distance(solver, area, params.agd_samples)
    features = representatives(labels, len(seeds), extremity)
    timings["features"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    yield Progress("graph", mesh_index, 0.75, f"{name}: full graph on {len(features)} feature points")
    fields = solver.from_vertices(features)
    W = fields[:, features]
    W = 0.5 * (W + W.T)
    np.fill_diagonal(W, 0.0)
    quantiles = quantile_function(fields, area, quantile_levels(params.n_quantiles)) if len(features) else (
        np.zeros((0, params.n_quantiles))
    )
    normals = vertex_normals(V, F)
    grad_op = vertex_gradient_operator(V, F)
    candidates = grid_samples(V, params.descriptor_max_samples)
    orientation = triple_orientation(fields, grad_op, normals, candidates)
    timings["graph"] = time.perf_counter() - t0
    basis = wave_kernel = None
    if params.method == "refined":
        t0 = time.perf_counter()
        yield Progress("spectrum", mesh_index, 0.85, f"{name}: Laplace-Beltrami eigenbasis")
        evals, basis = spectrum.result()
        if params.wks_energies:
            wave_kernel = wave_kernel_signature(evals, basis, area, params.wks_energies)
        timings["spectrum"] = time.perf_counter() - t0
    yield Progress("ready", mesh_index, 1.0, f"{name}: ready ({len(features)} feature points)")
    return PreparedMesh(
        V=V, F=F, name=name, scale=scale, vertex_area=area, solver=solver, gamma=gamma,
        descriptor=D, cluster_labels=labels, feature_vertices=features, feature_fields=fields,
        weights=W, quantiles=quantiles, vertex_normals=normals, face_normals=face_normals(V, F),
        orientation=orientation, gradient_operator=grad_op, face_gradients=face_gradient_basis(V, F),
        basis=basis, wave_kernel=wave_kernel, proxy=link, timings=timings,
    )


def prepare_mesh(V: np.ndarray, F: np.ndarray, params: Params | None = None, name: str = "") -> PreparedMesh:
    """Plain-function form of :func:`iter_prepare`."""
    gen = iter_prepare(V, F, params or Params(), name)
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value
