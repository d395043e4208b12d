"""Orientation of point triples on an oriented surface: what tells left from right.

Geodesic distances are the same under a mirror symmetry, so graph matching on distances alone
cannot tell the left paw from the right one (the paper's 7.5). An oriented surface can: seen
from a point x between three points a, b, c, the directions towards them turn either
counterclockwise or clockwise around the outward normal, and a map that keeps the surface's
orientation keeps that turning sense, while a mirror map reverses it.

For each triple we look from points between the three: the geodesic Fermat point
x = argmin (d_a + d_b + d_c) and its relatives argmin sum d^p and argmin max d. They are intrinsic
(they map to the same construction on the image triple) and the three directions are well spread
there; we average the orientation seen from each, because any one of them can fall near the cut
locus of a distance field, where its direction is unstable. With u_a, u_b, u_c the unit directions from x
towards a, b, c (minus the gradients of their distance fields), the orientation is

    o(a, b, c) = n . (u_a x u_b + u_b x u_c + u_c x u_a) / (3 sqrt(3) / 2)  in [-1, 1],

+1 for three directions 120 degrees apart turning counterclockwise, near 0 when the directions are
nearly aligned (then the sign is not trusted).
"""

from __future__ import annotations

import itertools

import numpy as np
import scipy.sparse as sp

from .mesh import face_areas, face_normals

_FULL_SPREAD = 1.5 * np.sqrt(3.0)
# Viewpoints between the three points: minimizers of sum d^p for several p, and of max d. Each
# can sit near the cut locus of one of the fields for some triples; their average is robust.
_VIEWPOINTS = (0.5, 1.0, 2.0, 4.0, "max")


def face_gradient_basis(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Gradient of each corner's hat function on each face.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    (m, 3, 3) float
        ``G[f, k]`` is the gradient of corner k's hat function on face f, so the gradient of a
        per-vertex field u on face f is ``u[F[f]] @ G[f]``.
    """
    N = face_normals(V, F, normalize=False)
    dbl_area = np.maximum(np.linalg.norm(N, axis=1), 1e-300)
    n = N / dbl_area[:, None]
    G = np.empty((len(F), 3, 3))
    for k in range(3):
        e = V[F[:, (k + 2) % 3]] - V[F[:, (k + 1) % 3]]
        G[:, k] = np.cross(n, e) / dbl_area[:, None]
    return G


def vertex_gradient_operator(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """Area-weighted average of the incident face gradients, as a (3n, n) sparse matrix.

    Row ``3 v + d`` gives component d of the gradient at vertex v.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    (3n, n) sparse float
    """
    n = len(V)
    G = face_gradient_basis(V, F)
    A = face_areas(V, F)
    rows, cols, vals = [], [], []
    for corner in range(3):  # the vertex whose gradient receives this face's contribution
        v = F[:, corner]
        for k in range(3):  # the hat function
            for d in range(3):
                rows.append(3 * v + d)
                cols.append(F[:, k])
                vals.append(A * G[:, k, d])
    M = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n, n)
    )
    w = np.bincount(F.ravel(), weights=np.repeat(A, 3), minlength=n)
    return sp.diags(np.repeat(1.0 / np.maximum(w, 1e-300), 3)) @ M


def triple_orientation(
    fields: np.ndarray,
    grad_op: sp.csr_matrix,
    normals: np.ndarray,
    candidates: np.ndarray | None = None,
) -> np.ndarray:
    """Orientation of every triple of points given by their distance fields.

    Parameters
    ----------
    fields : (k, n) float
        Geodesic distance from each point.
    grad_op : (3n, n) sparse float
        From :func:`vertex_gradient_operator`.
    normals : (n, 3) float
        Outward unit vertex normals.
    candidates : (c,) int, optional
        Vertices among which Fermat points are searched (all by default; a spread subset is
        enough and keeps large meshes cheap).

    Returns
    -------
    (k, k, k) float
        Antisymmetric in its indices; 0 when two indices are equal.
    """
    k, n = fields.shape
    out = np.zeros((k, k, k))
    if k < 3:
        return out
    cand = np.arange(n) if candidates is None else np.asarray(candidates)
    sub = fields[:, cand]
    triples = np.array(list(itertools.combinations(range(k), 3)), dtype=np.int64)
    sa, sb, sc = sub[triples[:, 0]], sub[triples[:, 1]], sub[triples[:, 2]]
    value = np.zeros(len(triples))
    for crit in _VIEWPOINTS:
        score = np.maximum(np.maximum(sa, sb), sc) if crit == "max" else sa**crit + sb**crit + sc**crit
        x = cand[np.argmin(score, axis=1)]
        value += _orientation_at(x, triples, fields, grad_op, normals)
    value /= len(_VIEWPOINTS)
    for (a, b, c), val in zip(triples, value, strict=True):
        for (p, q, r), sgn in (
            ((a, b, c), 1), ((b, c, a), 1), ((c, a, b), 1),
            ((b, a, c), -1), ((a, c, b), -1), ((c, b, a), -1),
        ):
            out[p, q, r] = sgn * val
    return out


def _orientation_at(x, triples, fields, grad_op, normals):
    k = len(fields)
    rows = (3 * x[:, None] + np.arange(3)[None, :]).ravel()
    g_all = np.asarray(grad_op[rows] @ fields.T).reshape(len(triples), 3, k)
    u = []
    for c in range(3):
        g = g_all[np.arange(len(triples)), :, triples[:, c]]
        u.append(-g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300))
    cross = np.cross(u[0], u[1]) + np.cross(u[1], u[2]) + np.cross(u[2], u[0])
    return np.einsum("td,td->t", cross, normals[x]) / _FULL_SPREAD


def reliable(orient: np.ndarray, threshold: float) -> np.ndarray:
    """Zero out triples whose directions are too aligned to trust the sign."""
    return np.where(np.abs(orient) >= threshold, orient, 0.0)
