"""Mesh loading and validation (pipeline step 1).

Readers accept OBJ, OFF, PLY and STL (ASCII or binary), see :mod:`ltmg_core.mesh_io`.
Everything downstream can rely on what :func:`clean_mesh` guarantees:

* finite float64 vertex positions, int64 triangles, no unreferenced vertices;
* polygons fan-triangulated, faces with a repeated index dropped, exact duplicate
  positions welded (STL stores a triangle soup);
* one connected component (the one with the largest area, with a warning when there are others,
  which are kept apart: :attr:`CleanReport.dropped_parts`, :mod:`ltmg_core.parts`);
* faces consistently oriented, outward when the surface is closed.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from .errors import MeshError

log = logging.getLogger(__name__)

MESH_EXTENSIONS = (".obj", ".off", ".ply", ".stl")


@dataclass(frozen=True)
class CleanReport:
    """What :func:`clean_mesh` changed, for messages to the user."""

    n_input_vertices: int
    n_input_faces: int
    n_polygons_triangulated: int = 0
    n_degenerate_faces: int = 0
    n_welded_vertices: int = 0
    n_unreferenced_vertices: int = 0
    n_components: int = 1
    n_dropped_component_faces: int = 0
    n_flipped_faces: int = 0
    orientable: bool = True
    warnings: tuple[str, ...] = field(default_factory=tuple)
    #: The smaller components that were dropped, as one mesh ``(V, F)`` (None when there were none),
    #: so that a landmark placed on one of them can be told from one placed on another mesh.
    dropped_parts: tuple[np.ndarray, np.ndarray] | None = field(default=None, compare=False, repr=False)


def read_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, CleanReport]:
    """Read a surface mesh file and clean it.

    Parameters
    ----------
    path : str or PathLike
        An ``.obj``, ``.off``, ``.ply`` or ``.stl`` file.

    Returns
    -------
    V : (n, 3) float
    F : (m, 3) int
    report : CleanReport

    Raises
    ------
    MeshError
        When the file is missing, unreadable or holds no usable surface; the message names the file.
    """
    from .mesh_io import read_polygons

    path = os.fspath(path)
    name = os.path.basename(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in MESH_EXTENSIONS:
        raise MeshError(f"{name}: unsupported mesh format '{ext}' (use one of {', '.join(MESH_EXTENSIONS)})")
    if not os.path.isfile(path):
        raise MeshError(f"{name}: no such file")
    if os.path.getsize(path) == 0:
        raise MeshError(f"{name}: the file is empty")
    try:
        V, polygons = read_polygons(path, ext)
    except MeshError as exc:
        raise MeshError(f"{name}: cannot be read as a mesh: {exc}") from None
    except (ValueError, IndexError, OverflowError, TypeError, OSError) as exc:
        raise MeshError(f"{name}: cannot be read as a mesh ({exc.__class__.__name__}: {exc})") from None
    try:
        return clean_mesh(np.asarray(V, dtype=float), polygons, weld=True)
    except MeshError as exc:
        raise MeshError(f"{name}: {exc}") from None


def triangulate(polygons) -> tuple[np.ndarray, int]:
    """Fan-triangulate a list of polygons.

    Parameters
    ----------
    polygons : (m, k) int array or list of int sequences

    Returns
    -------
    F : (t, 3) int
    n_polygons : int
        How many polygons had more than three corners.
    """
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        if polygons.shape[1] == 3:
            return polygons.astype(np.int64), 0
        if polygons.shape[1] < 3:
            raise MeshError("faces have fewer than three corners")
        polygons = polygons.tolist()
    tris: list[tuple[int, int, int]] = []
    n_poly = 0
    for poly in polygons:
        k = len(poly)
        if k < 3:
            continue
        if k > 3:
            n_poly += 1
        a = poly[0]
        tris.extend((a, poly[i], poly[i + 1]) for i in range(1, k - 1))
    return np.array(tris, dtype=np.int64).reshape(-1, 3), n_poly


def clean_mesh(V, F, weld: bool = False) -> tuple[np.ndarray, np.ndarray, CleanReport]:
    """Validate and repair a mesh so that the geometry stages can rely on it.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int, or a list of polygons
    weld : bool
        Merge vertices with exactly equal positions (needed for STL triangle soups).

    Returns
    -------
    V : (n', 3) float
    F : (m', 3) int
    report : CleanReport

    Raises
    ------
    MeshError
        Empty mesh, no faces, non-finite coordinates, indices out of range.
    """
    V = np.asarray(V, dtype=float)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise MeshError("the mesh has no vertices")
    if not np.all(np.isfinite(V)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(V), axis=1)))
        raise MeshError(f"{bad} vertices have NaN or infinite coordinates")
    n_in_v = len(V)
    F, n_poly = triangulate(F)
    n_in_f = len(F)
    if n_in_f == 0:
        raise MeshError("the mesh has no faces (a point cloud is not a surface)")
    if F.min() < 0 or F.max() >= len(V):
        raise MeshError("face indices refer to vertices that do not exist")
    warnings: list[str] = []

    n_welded = 0
    if weld:
        V, F, n_welded = _weld(V, F)

    degenerate = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    n_degenerate = int(degenerate.sum())
    F = F[~degenerate]
    F = _drop_duplicate_faces(F)
    if len(F) == 0:
        raise MeshError("every face is degenerate (repeated corners)")

    labels = face_components(F, len(V))
    n_comp = int(labels.max()) + 1
    n_dropped = 0
    dropped_parts = None
    if n_comp > 1:
        areas = face_areas(V, F)
        comp_area = np.bincount(labels, weights=areas, minlength=n_comp)
        keep = int(np.argmax(comp_area))
        n_dropped = int(np.count_nonzero(labels != keep))
        dropped_parts = submesh(V, F[labels != keep])
        F = F[labels == keep]
        msg = (
            f"the mesh has {n_comp} connected components; the engine matches the largest "
            f"({comp_area[keep] / comp_area.sum():.0%} of the area); {n_dropped} faces lie on the others"
        )
        warnings.append(msg)
        log.info(msg)  # a warning for the user in the report: the CLI and the app show it, with the file's name

    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    n_unref = int(np.count_nonzero(~used))
    if n_unref:
        V, F = submesh(V, F)

    F, n_flipped, orientable = orient_faces(V, F)
    if not orientable:
        warnings.append("the surface is not orientable; left and right cannot be told apart on it")

    if face_areas(V, F).sum() <= 0:
        raise MeshError("the surface has zero area")

    report = CleanReport(
        n_input_vertices=n_in_v,
        n_input_faces=n_in_f,
        n_polygons_triangulated=n_poly,
        n_degenerate_faces=n_degenerate,
        n_welded_vertices=n_welded,
        n_unreferenced_vertices=n_unref,
        n_components=n_comp,
        n_dropped_component_faces=n_dropped,
        n_flipped_faces=n_flipped,
        orientable=orientable,
        warnings=tuple(warnings),
        dropped_parts=dropped_parts,
    )
    return np.ascontiguousarray(V), np.ascontiguousarray(F, dtype=np.int64), report


def submesh(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The faces F with only the vertices they use, re-indexed (in their order in V).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    V : (n', 3) float
    F : (m, 3) int
    """
    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    return V[used], (np.cumsum(used) - 1)[F]


def _weld(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Vertices with exactly equal positions merged into the first of them, the others keeping
    the file's order (not the sorted order of ``np.unique``): vertex indices then still mean
    what they meant in the file, and two frames of one template with duplicated seam vertices
    keep one vertex order, so that they are still seen to share a triangulation."""
    _, first, inverse = np.unique(V, axis=0, return_index=True, return_inverse=True)
    n_welded = len(V) - len(first)
    if not n_welded:
        return V, F, 0
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(first), dtype=np.int64)
    rank[order] = np.arange(len(first))
    return V[first[order]], rank[inverse.reshape(-1)][F], n_welded


def _drop_duplicate_faces(F: np.ndarray) -> np.ndarray:
    """The faces without repeats of the same three corners (in any order), first kept."""
    S = np.sort(F, axis=1).astype(np.int64)
    n = int(S[:, 2].max(initial=0)) + 1
    if n <= 2_000_000:  # n^3 fits an int64: one key per face, ordered as the sorted rows
        # (a 1-D unique is about 10x faster than np.unique(axis=0) on 640k faces).
        _, first = np.unique((S[:, 0] * n + S[:, 1]) * n + S[:, 2], return_index=True)
    else:
        _, first = np.unique(S, axis=0, return_index=True)
    return F[np.sort(first)]


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Triangle areas.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    (m,) float
    """
    return 0.5 * np.linalg.norm(face_normals(V, F, normalize=False), axis=1)


def face_normals(V: np.ndarray, F: np.ndarray, normalize: bool = True) -> np.ndarray:
    """Triangle normals (right-hand rule on the corner order).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    normalize : bool
        Unit length when True, else twice the area.

    Returns
    -------
    (m, 3) float
    """
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    if normalize:
        N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
    return N


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, unit length.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    (n, 3) float
    """
    N = face_normals(V, F, normalize=False)
    out = np.zeros_like(V)
    for k in range(3):
        np.add.at(out, F[:, k], N)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)


def vertex_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Barycentric vertex areas (a third of each incident triangle).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    (n,) float
    """
    a = face_areas(V, F) / 3.0
    return np.bincount(F.ravel(), weights=np.repeat(a, 3), minlength=len(V))


def half_edges(F: np.ndarray) -> np.ndarray:
    """The directed edges of every face in its cyclic order: all faces' (0, 1), then (1, 2),
    then (2, 0), so row ``j * m + f`` is edge ``j`` of face ``f``.

    Parameters
    ----------
    F : (m, 3) int

    Returns
    -------
    (3m, 2) int
    """
    return np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])


def edges(F: np.ndarray) -> np.ndarray:
    """Unique undirected edges.

    Parameters
    ----------
    F : (m, 3) int

    Returns
    -------
    (e, 2) int
        Each row sorted, rows unique.
    """
    E = half_edges(F)
    key, n = undirected_keys(E)
    key = np.unique(key)  # a 1-D unique is ~10x faster than one with axis=0
    return np.stack([key // n, key % n], axis=1)


def non_manifold_edges(F: np.ndarray) -> int:
    """How many edges three or more faces share (a surface's edges have one face or two).

    Parameters
    ----------
    F : (m, 3) int

    Returns
    -------
    int
    """
    key, _ = undirected_keys(half_edges(F))
    _, count = np.unique(key, return_counts=True)
    return int(np.count_nonzero(count > 2))


def undirected_keys(pairs: np.ndarray) -> tuple[np.ndarray, int]:
    """One int64 per vertex pair, the same for (a, b) and (b, a), ordered as the sorted pairs
    (lexicographically), and the base n with key = min * n + max."""
    lo = np.minimum(pairs[:, 0], pairs[:, 1]).astype(np.int64)
    hi = np.maximum(pairs[:, 0], pairs[:, 1]).astype(np.int64)
    n = int(hi.max(initial=0)) + 1
    return lo * n + hi, n


def vertex_adjacency(F: np.ndarray, n: int) -> sp.csr_matrix:
    """Vertex-vertex adjacency as a symmetric boolean CSR matrix.

    Parameters
    ----------
    F : (m, 3) int
    n : int
        Number of vertices.

    Returns
    -------
    (n, n) sparse bool
    """
    E = edges(F)
    A = sp.coo_matrix((np.ones(len(E), dtype=bool), (E[:, 0], E[:, 1])), shape=(n, n))
    return (A + A.T).tocsr()


def _face_adjacency_pairs(F: np.ndarray):
    """Pairs of faces sharing a manifold edge (one with exactly two faces), with whether they
    traverse it in the same direction.

    An edge of three or more faces (two sheets glued along it: self-contact in a capture, a scan
    artefact) says nothing about which side is out, so it links no faces here.
    """
    he, a, b, _ = two_face_edges(F)
    m = len(F)
    return a % m, b % m, np.all(he[a] == he[b], axis=1)


def edge_groups(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The half-edges of every face grouped by the edge they lie on.

    Parameters
    ----------
    F : (m, 3) int

    Returns
    -------
    he : (3m, 2) int
        :func:`half_edges` of ``F`` (row ``j * m + f``: edge ``j`` of face ``f``).
    order : (3m,) int
        Rows of ``he`` by edge, the edges in the order of their sorted vertex pairs.
    starts, counts : (e,) int
        Where each edge's rows begin in ``order``, and how many there are (its faces).
    """
    he = half_edges(F)
    key, _ = undirected_keys(he)
    order = np.argsort(key, kind="stable")  # the order of a lexsort by (lo, hi)
    key_s = key[order]
    starts = np.flatnonzero(np.r_[True, key_s[1:] != key_s[:-1]])
    counts = np.diff(np.r_[starts, len(key_s)])
    return he, order, starts, counts


def two_face_edges(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The two half-edges of every edge that exactly two faces share.

    Parameters
    ----------
    F : (m, 3) int

    Returns
    -------
    he : (3m, 2) int
        :func:`half_edges` of ``F`` (row ``j * m + f``: edge ``j`` of face ``f``).
    a, b : (p,) int
        Rows of ``he`` on the same edge, ``a < b``, in the order of the edges' sorted pairs.
    most : int
        The largest number of half-edges on one edge (more than 2: an edge of three faces).
    """
    he, order, starts, counts = edge_groups(F)
    pair = starts[counts == 2]
    return he, order[pair], order[pair + 1], int(counts.max(initial=0))


def face_components(F: np.ndarray, n: int) -> np.ndarray:
    """Connected components of faces through shared vertices (not only edges).

    Parameters
    ----------
    F : (m, 3) int
    n : int
        Number of vertices.

    Returns
    -------
    (m,) int
        Component label of each face, 0, 1, ...
    """
    # Vertices joined by the faces' edges: the components of the vertex-face incidence, without
    # its (n, n) product.
    ends = np.concatenate([F[:, 0], F[:, 1]]), np.concatenate([F[:, 1], F[:, 2]])
    graph = sp.coo_matrix((np.ones(2 * len(F), dtype=np.int8), ends), shape=(n, n)).tocsr()
    _, vlabels = csgraph.connected_components(graph, directed=False)
    return vlabels[F[:, 0]]


def orient_faces(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, int, bool]:
    """Orient faces consistently across shared edges, outward when the surface is closed.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    F : (m, 3) int
    n_flipped : int
    orientable : bool
        False when no consistent orientation exists (e.g. a Moebius strip).
    """
    m = len(F)
    fa, fb, same_dir = _face_adjacency_pairs(F)
    # Two faces sharing an edge must traverse it in opposite directions: the flip of a face is the
    # parity of "same direction" relations along its path to the root of a spanning forest.
    # Computed for all faces at once by pointer jumping along the predecessor tree.
    adj = sp.coo_matrix((np.ones(len(fa)), (fa, fb)), shape=(m, m))
    adj = (adj + adj.T).tocsr()
    n_comp, comp = csgraph.connected_components(adj, directed=False)
    pred = np.arange(m)
    for c in range(n_comp):
        root = int(np.argmax(comp == c))
        _, p = csgraph.breadth_first_order(adj, root, directed=False, return_predecessors=True)
        reached = p >= 0
        pred[reached] = p[reached]
    pair_key = np.minimum(fa, fb) * m + np.maximum(fa, fb)
    order = np.argsort(pair_key)
    child = np.arange(m)
    tree_key = np.minimum(child, pred) * m + np.maximum(child, pred)
    pos = np.clip(np.searchsorted(pair_key[order], tree_key), 0, max(len(order) - 1, 0))
    parity = np.zeros(m, dtype=bool)
    if len(order):
        parity = same_dir[order[pos]] & (pred != child)
    anc = pred.copy()
    while np.any(anc != anc[anc]):
        parity = parity ^ parity[anc]
        anc = anc[anc]
    flip = parity
    orientable = True
    # Check consistency after flipping.
    rel = same_dir ^ flip[fa] ^ flip[fb]
    if np.any(rel):
        orientable = False
    F = F.copy()
    F[flip] = F[flip][:, ::-1]
    n_flipped = int(flip.sum())
    # Outward: positive signed volume (meaningful for closed and nearly closed surfaces).
    c = V.mean(axis=0)
    a, b, d = V[F[:, 0]] - c, V[F[:, 1]] - c, V[F[:, 2]] - c
    if np.einsum("ij,ij->i", a, np.cross(b, d)).sum() < 0:
        F = F[:, ::-1].copy()
        n_flipped = m - n_flipped
    return F, n_flipped, orientable


def mesh_area(V: np.ndarray, F: np.ndarray) -> float:
    """Total surface area."""
    return float(face_areas(V, F).sum())


def subdivide_midpoint(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint 1-to-4 subdivision (geometry unchanged, four times the faces).

    Used to make large test meshes from real ones without changing their shape.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    V : (n + e, 3) float
    F : (4m, 3) int
    """
    E = half_edges(F)
    key = np.sort(E, axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    mid = len(V) + inv
    m = len(F)
    m01, m12, m20 = mid[:m], mid[m : 2 * m], mid[2 * m :]
    V2 = np.vstack([V, 0.5 * (V[uniq[:, 0]] + V[uniq[:, 1]])])
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    F2 = np.vstack(
        [
            np.stack([a, m01, m20], 1),
            np.stack([m01, b, m12], 1),
            np.stack([m20, m12, c], 1),
            np.stack([m01, m12, m20], 1),
        ]
    )
    return V2, F2
