"""Where maps are refined and measured: samples, anchors, their fits and neighbourhoods.

Every refined map from a source (:class:`~ltmg_core.map_session.MapSession`) is refined on the
same source samples, measured at the same probe anchors and fitted with the same least squares;
each is made once and cached on the prepared mesh (``PreparedMesh.cache``), so the targets of a
batch, the app's edits and a source's symmetry share them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from .features import farthest_point_sampling
from .mesh import face_areas
from .params import Params
from .prepare import PreparedMesh
from .spectral import WeightedLeastSquares, orientation_operators


@dataclass(frozen=True)
class SourceAnchors:
    """Anchors spread on the source for the refined method (computed once per source).

    Attributes
    ----------
    vertices : (M,) int
    fields : (M, n) float
        Source geodesic distance from each anchor.
    samples : (p,) int
        Source vertices on which the map is refined.
    """

    vertices: np.ndarray
    fields: np.ndarray
    samples: np.ndarray


def random_subset(n: int, count: int, seed: int = 0) -> np.ndarray:
    """``count`` of ``range(n)`` drawn at random with a fixed seed, sorted (all when count >= n)."""
    if count >= n:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, count, replace=False))


def refinement_samples(mesh: PreparedMesh, count: int) -> np.ndarray:
    """A fixed random subset of vertices on which maps are refined (cached on the mesh)."""
    key = ("samples", count)
    if key not in mesh.cache:
        mesh.cache[key] = random_subset(len(mesh.V), count)
    return mesh.cache[key]


def probe_count(params: Params) -> int:
    """How many of the first source anchors a refined map uses (its probes: the screening, the
    coarse maps, the finalists and the repairs); the others only place landmarks."""
    return max(params.n_screen_probes, params.n_probes, params.n_final_probes)


def source_anchors(source: PreparedMesh, params: Params, count: int | None = None) -> SourceAnchors:
    """Anchors and refinement samples of a source, cached on the prepared mesh.

    ``count``: only the first this many anchors (all ``Params.n_anchors`` by default). A map
    that places no landmark (a mesh to its mirror copy,
    :func:`~ltmg_core.map_repair.source_symmetry`) needs only its
    probes (:func:`probe_count`); when all are asked for later, the farthest-point sampling goes
    on from those, so the anchors are the same either way.
    """
    M = min(params.n_anchors if count is None else count, params.n_anchors, len(source.V))
    key = ("anchors", params.zoomout_samples)  # the longest sampling made; shorter ones are its views
    made = source.cache.get(key)
    if made is None or len(made.vertices) < M:
        start = int(source.feature_vertices[0]) if source.n_features else 0
        prefix = None if made is None else (made.vertices, made.fields)
        verts, fields = farthest_point_sampling(source.solver, M, start, return_fields=True, prefix=prefix)
        made = source.cache[key] = SourceAnchors(verts, fields, refinement_samples(source, params.zoomout_samples))
    if len(made.vertices) == M:
        return made
    return replace(made, vertices=made.vertices[:M], fields=made.fields[:M])


def far_samples(source: PreparedMesh, params: Params, count: int | None = None) -> SourceAnchors:
    """The source's anchors (the first ``count``, as :func:`source_anchors`) with the finer
    refinement samples of a far pose: its ``Params.zoomout_samples`` and as many more as make up
    ``Params.far_samples``, cached."""
    src = source_anchors(source, params, count)
    key = ("far_samples", params.zoomout_samples, params.far_samples, len(src.vertices))
    if key not in source.cache:
        rest = np.setdiff1d(np.arange(len(source.V)), src.samples)
        extra = rest[random_subset(len(rest), max(params.far_samples - len(src.samples), 0), seed=3)]
        source.cache[key] = replace(src, samples=np.union1d(src.samples, extra))
    return source.cache[key]


def descriptor_operators(mesh: PreparedMesh, params: Params) -> np.ndarray:
    """Orientation operators (:func:`~ltmg_core.spectral.orientation_operators`) of
    ``Params.orientation_descriptors`` wave kernel energies, evenly spread, in the leading
    ``max(Params.descriptor_start_k)`` basis functions, cached on the mesh, (r, k, k)."""
    k = min(max(params.descriptor_start_k), mesh.basis.shape[1])
    key = ("orientation_operators", k, params.orientation_descriptors)
    if key not in mesh.cache:
        E = mesh.wave_kernel.shape[1]
        picks = np.unique(np.linspace(0, E - 1, max(params.orientation_descriptors, 1)).round().astype(int))
        mesh.cache[key] = orientation_operators(mesh.basis, mesh.F, mesh.face_gradients, mesh.face_normals,
                                                face_areas(mesh.V, mesh.F), mesh.wave_kernel[:, picks], k, mesh.scale)
    return mesh.cache[key]


def sample_fits(mesh: PreparedMesh, samples: np.ndarray, k: int, keep_pinvs: bool = True) -> WeightedLeastSquares:
    """Area-weighted least squares on a mesh's basis at its refinement samples
    (:func:`refinement_samples`), cached: the fits of ZoomOut from that mesh."""
    key = ("zoomout_fits", hash(np.asarray(samples).tobytes()), k)
    if key not in mesh.cache:
        mesh.cache[key] = WeightedLeastSquares(mesh.basis[samples, :k], mesh.vertex_area[samples], keep_pinvs)
    return mesh.cache[key]


def vertex_fits(mesh: PreparedMesh, k: int) -> WeightedLeastSquares:
    """:func:`sample_fits` on every vertex (the refinement of
    :meth:`~ltmg_core.map_session.MapSession._refine_on_vertices`), cached without their
    pseudo-inverses: they serve far poses only, and a batch keeps one per intermediate (45 MB
    each on a 5k mesh with them, 4 MB without). Measured, the Sumner cat and lion families as
    one batch (16 targets): peak RSS 1573 MB with them, 1320 MB without (the same maps), 1223 MB
    before far poses were refined on every vertex."""
    return sample_fits(mesh, refinement_samples(mesh, len(mesh.V)), k, keep_pinvs=False)


def spatial_neighbours(mesh: PreparedMesh, samples: np.ndarray, count: int) -> np.ndarray | None:
    """For each sample, the ``count`` samples nearest to it in space (itself included), cached."""
    if count <= 0 or count >= len(samples):
        return None
    key = ("neighbours", len(samples), count)
    if key not in mesh.cache:
        P = mesh.V[samples]
        _, nb = cKDTree(P).query(P, k=count, workers=-1)
        mesh.cache[key] = nb.astype(np.int32)
    return mesh.cache[key]


def vertex_neighbours(mesh: PreparedMesh, params: Params) -> np.ndarray | None:
    """:func:`spatial_neighbours` of all the mesh's vertices, as the final ZoomOut into the mesh
    (forward into a target, reverse into a source) searches them."""
    return spatial_neighbours(mesh, refinement_samples(mesh, len(mesh.V)), params.zoomout_neighbours)


def sample_neighbourhoods(source: PreparedMesh, samples: np.ndarray, params: Params) -> np.ndarray:
    """For each source sample, its ``Params.mirror_neighbours`` nearest samples in space, itself
    first, (p, c) int; cached on the source (every target's repairs judge the same samples)."""
    key = ("turning_neighbourhoods", len(samples), params.mirror_neighbours)
    if key not in source.cache:
        P_s = source.V[samples]
        source.cache[key] = cKDTree(P_s).query(P_s, k=min(params.mirror_neighbours, len(P_s)))[1]
    return source.cache[key]


def warm_source(source: PreparedMesh, params: Params) -> None:
    """Compute now what every refined-method session from this source needs of it, cached on it:
    its anchors and refinement samples, their ZoomOut fits (and those on every vertex, of
    :meth:`~ltmg_core.map_session.MapSession._refine_on_vertices`) and the spatial neighbours the reverse maps
    search (its symmetry, needed only by a target with a mirrored patch, is
    :func:`~ltmg_core.map_repair.source_symmetry`). A batch hands the warmed source to its worker processes; the app's
    worker does it while the user is still placing landmarks."""
    if params.method != "refined":
        return
    sample_fits(source, source_anchors(source, params).samples, params.spectral_k)
    if params.vertex_refine_k > 0:
        vertex_fits(source, params.spectral_k)
    vertex_neighbours(source, params)
