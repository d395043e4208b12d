"""Whether a map keeps left and right, as a whole and patch by patch.

A map that keeps the surface's orientation keeps the turning sense of small triangles around the
normal; a mirror map reverses it. :func:`map_orientation` judges a whole map by the share of small
triangles that keep it (about 0.7-0.8 for a right map, 0.2-0.3 for a mirror). A map can also be
right on most of the body and mirrored on one nearly symmetric part: a cat's turned head, whose
left ear lands on the right one, while the neck and body are right. Distances cannot see that (the
mirrored head keeps them), but the turning sense can: :func:`mirrored_samples` finds the samples
whose neighbourhood mostly turns the wrong way.

A part sent to the other side without mirroring it (a leg onto the other leg: a cylinder maps
onto a cylinder keeping its turning sense) is torn from the body instead: :func:`torn_parts`
finds the parts a map holds together.

Such a patch is repaired with the source's own intrinsic symmetry: if the map T sends the patch to
the mirror side, T(x) = truth(sym(x)), then T(sym(x)) = truth(x); when the source has no clean
symmetry (a pose that bends its two sides differently), the target's serves: sym_t(T(x)) =
truth(x). :func:`mirror_copy` gives the
reflected copy of a mesh, whose orientation-keeping map from the mesh is that symmetry (the engine
finds it as it finds any map; see ``map_repair.source_symmetry``), and :func:`mirrored` the copy of a
prepared mesh, which shares everything intrinsic (feature points, distance fields, eigenbasis)
with it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .prepare import PreparedMesh

# Ranks of the two neighbours that make each sample's small triangle: far enough that the map's
# vertex-level noise does not decide the sign.
ORIENTATION_RANKS = (4, 7)


def sample_turning(P_s: np.ndarray, P_t: np.ndarray, N_s: np.ndarray, N_t: np.ndarray,
                   neighbours: tuple[int, int] = ORIENTATION_RANKS, nearest: np.ndarray | None = None) -> np.ndarray:
    """For each sample, whether its small triangle keeps its turning sense under the map.

    Each sample forms a triangle with two of its nearest samples (ranks ``neighbours``); the sign
    of the triangle around the normal is compared before and after the map.

    Parameters
    ----------
    P_s, P_t : (p, 3) float
        Sample positions on the source and their images on the target.
    N_s, N_t : (p, 3) float
        Normals there.
    neighbours : (int, int)
    nearest : (p, > max(neighbours)) int, optional
        The samples nearest each source sample, nearest first (when several maps of the same
        samples are judged); found here otherwise.

    Returns
    -------
    (p,) float
        1 where the sense is kept, 0 where it is reversed, 0.5 where a triangle is flat (no sign),
        and all 0.5 when there are too few samples.
    """
    k = max(neighbours) + 1
    nb = nearest if nearest is not None else cKDTree(P_s).query(P_s, k=min(k, len(P_s)))[1]
    if nb.ndim < 2 or nb.shape[1] <= max(neighbours):
        return np.full(len(P_s), 0.5)
    i = np.arange(len(P_s))
    j, l = nb[:, neighbours[0]], nb[:, neighbours[1]]
    s_sign = np.einsum("ij,ij->i", np.cross(P_s[j] - P_s[i], P_s[l] - P_s[i]), N_s)
    t_sign = np.einsum("ij,ij->i", np.cross(P_t[j] - P_t[i], P_t[l] - P_t[i]), N_t)
    kept = np.where(np.sign(s_sign) == np.sign(t_sign), 1.0, 0.0)
    return np.where((s_sign != 0) & (t_sign != 0), kept, 0.5)


def map_orientation(P_s: np.ndarray, P_t: np.ndarray, N_s: np.ndarray, N_t: np.ndarray,
                    neighbours: tuple[int, int] = ORIENTATION_RANKS, nearest: np.ndarray | None = None) -> float:
    """Share of small source triangles whose image keeps its turning sense (see
    :func:`sample_turning`, same parameters): about 0.7 for a right map, 0.3 for a mirror; 1 when
    nothing can be judged.

    Returns
    -------
    float in [0, 1]
    """
    kept = sample_turning(P_s, P_t, N_s, N_t, neighbours, nearest)
    valid = kept != 0.5
    if not np.any(valid):
        return 1.0
    return float(np.mean(kept[valid]))


def mirrored_samples(turning: np.ndarray, neighbourhoods: np.ndarray, threshold: float) -> np.ndarray:
    """Samples in a patch that the map mirrors: the share of their neighbourhood that keeps its
    turning sense is below ``threshold`` (a right map keeps 0.7-0.8 everywhere; a mirrored
    patch 0.1-0.25; thin parts, where triangles are nearly flat, about 0.5).

    Parameters
    ----------
    turning : (p,) float
        :func:`sample_turning` of the map.
    neighbourhoods : (p, c) int
        For each sample, its c nearest samples (itself included).
    threshold : float

    Returns
    -------
    (p,) bool
    """
    return turning[neighbourhoods].mean(axis=1) < threshold


def torn_parts(P_s: np.ndarray, P_t: np.ndarray, neighbours: int = 8, stretch: float = 3.0,
               nearest: np.ndarray | None = None) -> np.ndarray:
    """Parts of a map that hold together: the samples connected by neighbour pairs whose images
    lie at most ``stretch`` times farther apart than they do (a map that sends one leg to the
    other side tears it from the body at a seam).

    Parameters
    ----------
    P_s, P_t : (p, 3) float
        Sample positions and their images.
    neighbours : int
        Nearest samples (in space) each one is compared with.
    stretch : float
    nearest : (p, > neighbours) int, optional
        The samples nearest each sample, itself first (when several maps of the same samples
        are judged); found here otherwise.

    Returns
    -------
    (p,) int
        Label of each sample's part, 0 for the largest.
    """
    k = min(neighbours + 1, len(P_s))
    nb = (nearest if nearest is not None else cKDTree(P_s).query(P_s, k=k)[1])[:, 1:k]
    d_s = np.linalg.norm(P_s[nb] - P_s[:, None], axis=2)
    d_t = np.linalg.norm(P_t[nb] - P_t[:, None], axis=2)
    held = d_t <= stretch * np.maximum(d_s, 1e-12)
    rows = np.repeat(np.arange(len(P_s)), nb.shape[1])[held.ravel()]
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, nb.ravel()[held.ravel()])), shape=(len(P_s),) * 2)
    _, labels = connected_components(graph, directed=False)
    rank = np.argsort(np.argsort(-np.bincount(labels), kind="stable"))
    return rank[labels]


def mirror_copy(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mesh reflected across the plane x = 0, its faces turned so that normals still point
    outwards: the same intrinsic surface with left and right exchanged.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    V : (n, 3) float
    F : (m, 3) int
        Vertex i of the copy is the reflection of vertex i.
    """
    return V * np.array([-1.0, 1.0, 1.0]), np.ascontiguousarray(F[:, ::-1])


def mirrored(mesh: PreparedMesh) -> PreparedMesh:
    """The prepared :func:`mirror_copy` of a prepared mesh, without preparing it again.

    Everything intrinsic is the same surface's (shared, not copied: feature points, their
    distance fields and graph, the descriptor, the eigenbasis, the heat-method solver);
    positions, normals and gradients are reflected, and the turning sense of feature point
    triples is reversed. Preparing the copy from scratch could pick other feature points (the
    descriptor's samples lie on a spatial grid, which the reflection moves), and its map from the
    mesh would then have less to go on (TOSCA dog7: 13 of 14 feature points, 7 matched).

    Parameters
    ----------
    mesh : PreparedMesh

    Returns
    -------
    PreparedMesh
        Vertex i is the reflection of the mesh's vertex i; as a mesh on its own (no proxy link).
    """
    V, F = mirror_copy(mesh.V, mesh.F)
    flip = np.array([-1.0, 1.0, 1.0])
    gradient_operator = sp.diags(np.tile(flip, len(V))) @ mesh.gradient_operator
    return replace(
        mesh, V=V, F=F, name=f"{mesh.name} (mirrored)", vertex_normals=mesh.vertex_normals * flip,
        face_normals=mesh.face_normals * flip, orientation=-mesh.orientation,
        gradient_operator=gradient_operator.tocsr(), face_gradients=mesh.face_gradients[:, ::-1] * flip,
        proxy=None, timings={}, cache={},
    )
