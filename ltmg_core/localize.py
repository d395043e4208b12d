"""Landmark localization from feature-point coordinates (paper 6.3, steps (1)-(3), Eqs. 6b and 7).

(1) Candidate triangles: those with, for every node i, a corner whose (corrected) distance to
    g^_i lies in [1/2, 3/2] * delta(v, g_i) (widened by one edge length, so a landmark sitting on
    a node still has candidates).
(2) On each candidate, the barycentric weights (summing to one) whose interpolated coordinates
    best fit the source coordinates in the least-squares sense (Eq. 6b). We also keep the weights
    non-negative, so the answer is a point of that triangle: the interior solution when it is
    inside, otherwise the best point of the triangle's edges.
(3) The triangle with the smallest residual (Eq. 7).

Beyond the paper, a candidate can also be required to keep the landmark's turning sense: seen from
the landmark, the directions towards two nodes turn one way on the source; on the mirror side of
the target they turn the other way (see :mod:`ltmg_core.orientation`). Candidates where most of the
reliable node pairs disagree are dropped, which removes local left-right flips.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .mesh import face_normals
from .orientation import face_gradient_basis


@dataclass(frozen=True)
class Localization:
    """Result of :func:`localize`.

    Attributes
    ----------
    face : int
    bary : (3,) float
    residual : float
        RMS of (interpolated coordinates - source coordinates), weighted as requested.
    n_candidates : int
        Triangles that passed the interval test.
    """

    face: int
    bary: np.ndarray
    residual: float
    n_candidates: int
    others: tuple = ()  # (face, bary, residual, disagreement) of the best answers elsewhere, mirror side first
    has_mirror: bool = False  # whether others[0] is the best candidate on the mirror side


def candidate_faces(fields: np.ndarray, F: np.ndarray, coords: np.ndarray, interval, slack: float):
    """Triangles passing the interval test of step (1).

    Parameters
    ----------
    fields : (k, n) float
        Distance from each node to every target vertex.
    F : (m, 3) int
    coords : (k,) float
        Source distances delta(v, g_i).
    interval : (2,) float
    slack : float
        Absolute widening of each interval.

    Returns
    -------
    (c,) int
    """
    lo = interval[0] * coords - slack
    hi = interval[1] * coords + slack
    return np.flatnonzero(_interval_kernel(fields, F, lo, hi))


@njit(cache=True)
def _interval_kernel(fields, F, lo, hi):
    # Compiled, a face stops at its first failing node: the vectorized form gathered every
    # node's test at every corner of every face (1 ms of a 5 ms landmark on a 5k mesh).
    ok = np.zeros(F.shape[0], dtype=np.bool_)
    for f in range(F.shape[0]):
        passed = True
        for i in range(lo.shape[0]):
            a, b, c = fields[i, F[f, 0]], fields[i, F[f, 1]], fields[i, F[f, 2]]
            if not ((lo[i] <= a <= hi[i]) or (lo[i] <= b <= hi[i]) or (lo[i] <= c <= hi[i])):
                passed = False
                break
        ok[f] = passed
    return ok


def _face_fits(fields: np.ndarray, F: np.ndarray, faces: np.ndarray, coords: np.ndarray,
               weights: np.ndarray, gathered: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 6b on every face for every weighting: the best point with non-negative barycentric
    weights, the interior solution when it is inside the face, else the best point of its edges.

    The least squares of a face needs only six weighted sums over the nodes (compiled: the
    vectorized form spent most of its time on (nodes, faces, 6) temporaries).

    Parameters
    ----------
    fields : (k, n) float
    F : (m, 3) int
    faces : (c,) int
    coords : (k,) float
    weights : (d, k) float
        Non-negative; a zero leaves a node out of that fit.
    gathered : tuple, optional
        ``_face_corner_values(fields, F, faces)``, when the caller has it already.

    Returns
    -------
    bary : (d, c, 3) float
    cost : (d, c) float
        Weighted sum of squared residuals.
    """
    values, corners = gathered if gathered is not None else _face_corner_values(fields, F, faces)
    weights = np.ascontiguousarray(weights, dtype=float)
    return _face_fits_kernel(values, corners, np.asarray(coords, dtype=float), weights)


def _face_corner_values(fields: np.ndarray, F: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nodes' values at the faces' corners, (u, k), and the row of each corner, (c, 3)
    (:func:`_corner_kernel`): one gather for every kernel run on the same faces."""
    return _corner_kernel(fields, F, np.asarray(faces, dtype=np.int64))


@njit(cache=True)
def _corner_kernel(fields, F, faces):
    # Vertex by vertex, not face by face: a vertex is a corner of about six faces, and each
    # read of a long row of ``fields`` at a scattered vertex is a cache miss.
    k = fields.shape[0]
    slot = np.full(fields.shape[1], -1, dtype=np.int64)
    columns = np.empty((3 * faces.shape[0], k))
    count = 0
    for f in range(faces.shape[0]):
        for j in range(3):
            v = F[faces[f], j]
            if slot[v] < 0:
                slot[v] = count
                for i in range(k):
                    columns[count, i] = fields[i, v]
                count += 1
    corners = np.empty((faces.shape[0], 3), dtype=np.int64)
    for f in range(faces.shape[0]):
        for j in range(3):
            corners[f, j] = slot[F[faces[f], j]]
    return columns[:count], corners


@njit(cache=True)
def _face_fits_kernel(values, corners, coords, weights):
    c, k = corners.shape[0], values.shape[1]
    d_count = weights.shape[0]
    bary = np.zeros((d_count, c, 3))
    cost = np.empty((d_count, c))
    for f in range(c):
        a0, a1, a2 = values[corners[f, 0]], values[corners[f, 1]], values[corners[f, 2]]
        for d in range(d_count):
            s00 = s01 = s11 = s0e = s1e = see = 0.0
            for i in range(k):
                w = weights[d, i]
                m0 = a0[i] - a2[i]
                m1 = a1[i] - a2[i]
                e = a2[i] - coords[i]
                s00 += w * m0 * m0
                s01 += w * m0 * m1
                s11 += w * m1 * m1
                s0e += w * m0 * e
                s1e += w * m1 * e
                see += w * e * e
            # Interior: value = a2 + w1 (a0 - a2) + w2 (a1 - a2), residual w.S.w + 2 w.s_e + see.
            det = s00 * s11 - s01 * s01
            best = np.inf
            b0 = b1 = b2 = 0.0
            if abs(det) > 1e-12 * max(s00 * s11, 1e-300):
                w1 = (-s11 * s0e + s01 * s1e) / det
                w2 = (-s00 * s1e + s01 * s0e) / det
                w3 = 1.0 - w1 - w2
                if w1 >= 0.0 and w2 >= 0.0 and w3 >= 0.0:
                    best = w1 * w1 * s00 + 2 * w1 * w2 * s01 + w2 * w2 * s11 + 2 * (w1 * s0e + w2 * s1e) + see
                    b0, b1, b2 = w1, w2, w3
            if best == np.inf:
                # Edges p-q: value = a_q + t (a_p - a_q); sums of (d^2, e_q d, e_q^2) from the same six.
                for edge in range(3):
                    if edge == 0:
                        dd, ed, ee = s00 - 2 * s01 + s11, s01 - s11 + s0e - s1e, s11 + 2 * s1e + see
                    elif edge == 1:
                        dd, ed, ee = s11, s1e, see
                    else:
                        dd, ed, ee = s00, -s00 - s0e, s00 + 2 * s0e + see
                    t = min(max(-ed / max(dd, 1e-300), 0.0), 1.0)
                    edge_cost = ee + 2 * t * ed + t * t * dd
                    if edge_cost < best:
                        best = edge_cost
                        if edge == 0:
                            b0, b1, b2 = t, 1.0 - t, 0.0
                        elif edge == 1:
                            b0, b1, b2 = 0.0, t, 1.0 - t
                        else:
                            b0, b1, b2 = 1.0 - t, 0.0, t
            if best == np.inf:  # non-finite distances: a valid point, never preferred
                b0 = b1 = b2 = 1.0 / 3.0
            bary[d, f, 0], bary[d, f, 1], bary[d, f, 2] = b0, b1, b2
            cost[d, f] = max(best, 0.0)
    return bary, cost


def fit_on_faces(fields: np.ndarray, F: np.ndarray, faces: np.ndarray, coords: np.ndarray,
                 weights: np.ndarray | None = None, gathered: tuple | None = None):
    """Best point of each face for step (2) (Eq. 6b with non-negative weights).

    Parameters
    ----------
    fields : (k, n) float
    F : (m, 3) int
    faces : (c,) int
    coords : (k,) float
    weights : (k,) float, optional
        Per-node weights of the least squares (default all one).
    gathered : tuple, optional
        As for :func:`_face_fits`.

    Returns
    -------
    bary : (c, 3) float
    residual : (c,) float
        Weighted RMS residual.
    """
    weights = np.ones(len(coords)) if weights is None else np.asarray(weights, dtype=float)
    bary, cost = _face_fits(fields, F, faces, coords, weights[None], gathered)
    return bary[0], np.sqrt(cost[0] / len(coords)) / np.sqrt(np.mean(weights))


def locate_many(fields: np.ndarray, F: np.ndarray, faces: np.ndarray, coords: np.ndarray,
                weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steps (2)-(3) for several weightings of the same nodes on the same faces at once (the
    bootstrap draws of a landmark's confidence).

    Parameters are those of :func:`_face_fits`.

    Returns
    -------
    face : (d,) int
        Best face of each weighting.
    bary : (d, 3) float
        Non-negative barycentric coordinates of the best point of that face.
    """
    bary, cost = _face_fits(fields, F, faces, coords, weights)
    best = np.argmin(cost, axis=1)
    return faces[best], bary[np.arange(len(best)), best]


def direction_signature(fields: np.ndarray, F: np.ndarray, faces: np.ndarray,
                        face_grad: np.ndarray, face_normal: np.ndarray) -> np.ndarray:
    """Signed sines between the directions of the node fields' gradients on each face.

    Parameters
    ----------
    fields : (k, n) float
    F : (m, 3) int
    faces : (c,) int
    face_grad : (m, 3, 3) float
        From :func:`ltmg_core.orientation.face_gradient_basis`.
    face_normal : (m, 3) float

    Returns
    -------
    (c, k, k) float
        ``out[f, i, j] = n . (g_i x g_j)`` with g the unit gradients: its sign is the turning
        sense from node i's direction to node j's.
    """
    faces = np.asarray(faces, dtype=np.int64)
    return _signature_kernel(*_face_corner_values(fields, F, faces), faces, face_grad, face_normal)


def turning_disagreement(fields: np.ndarray, F: np.ndarray, faces: np.ndarray, face_grad: np.ndarray,
                         face_normal: np.ndarray, sig_s: np.ndarray, weights: np.ndarray,
                         gathered: tuple | None = None) -> np.ndarray:
    """Weighted share of node pairs whose turning sense on each face differs from the source's.

    The signs of :func:`direction_signature` on the faces compared with those at the landmark,
    each pair weighted by ``|sig_s| sqrt(w_i w_j)`` (a pair whose directions are nearly
    parallel on the source says little), without forming the (c, k, k) signatures.

    Parameters
    ----------
    fields, F, faces, face_grad, face_normal
        As for :func:`direction_signature`.
    sig_s : (k, k) float
        Source signature at the landmark.
    weights : (k,) float
    gathered : tuple, optional
        As for :func:`_face_fits`.

    Returns
    -------
    (c,) float in [0, 1]
    """
    w = np.abs(sig_s) * np.sqrt(weights[:, None] * weights[None, :])
    faces = np.asarray(faces, dtype=np.int64)
    total = w.sum()
    if total <= 0:
        return np.zeros(len(faces))
    values, corners = gathered if gathered is not None else _face_corner_values(fields, F, faces)
    return _disagreement_kernel(values, corners, faces, face_grad, face_normal, np.sign(sig_s), w) / total


@njit(cache=True)
def _unit_directions(a0, a1, a2, face, G, N, g, turned):
    """Unit gradients g (k, 3) of the node fields on one face (their values a0, a1, a2 at its
    corners), and n x g (turned)."""
    for i in range(a0.shape[0]):
        for d in range(3):
            g[i, d] = a0[i] * G[face, 0, d] + a1[i] * G[face, 1, d] + a2[i] * G[face, 2, d]
        norm = max(np.sqrt(g[i, 0] ** 2 + g[i, 1] ** 2 + g[i, 2] ** 2), 1e-300)
        for d in range(3):
            g[i, d] /= norm
        # n . (g_i x g_j) = (n x g_i) . g_j: one cross product per node instead of per pair.
        turned[i, 0] = N[face, 1] * g[i, 2] - N[face, 2] * g[i, 1]
        turned[i, 1] = N[face, 2] * g[i, 0] - N[face, 0] * g[i, 2]
        turned[i, 2] = N[face, 0] * g[i, 1] - N[face, 1] * g[i, 0]


@njit(cache=True)
def _signature_kernel(values, corners, faces, G, N):
    c, k = faces.shape[0], values.shape[1]
    out = np.empty((c, k, k))
    g = np.empty((k, 3))
    turned = np.empty((k, 3))
    for f in range(c):
        _unit_directions(values[corners[f, 0]], values[corners[f, 1]], values[corners[f, 2]], faces[f], G, N, g, turned)
        for i in range(k):
            for j in range(k):
                out[f, i, j] = turned[i, 0] * g[j, 0] + turned[i, 1] * g[j, 1] + turned[i, 2] * g[j, 2]
    return out


@njit(cache=True)
def _disagreement_kernel(values, corners, faces, G, N, sign_s, w):
    c, k = faces.shape[0], values.shape[1]
    out = np.zeros(c)
    g = np.empty((k, 3))
    turned = np.empty((k, 3))
    for f in range(c):
        _unit_directions(values[corners[f, 0]], values[corners[f, 1]], values[corners[f, 2]], faces[f], G, N, g, turned)
        acc = 0.0
        for i in range(k):
            for j in range(k):
                value = turned[i, 0] * g[j, 0] + turned[i, 1] * g[j, 1] + turned[i, 2] * g[j, 2]
                # As np.sign(value) != sign_s (NaN always differs), without branches: the signs
                # are nearly random across faces, and mispredicted branches cost a third.
                differ = (((value > 0) * 1.0 - (value < 0) * 1.0) != sign_s[i, j]) | (value != value)
                acc += w[i, j] * differ
        out[f] = acc
    return out


def localize(fields: np.ndarray, F: np.ndarray, coords: np.ndarray, interval=(0.5, 1.5),
             slack: float = 0.0, weights: np.ndarray | None = None,
             orientation: tuple | None = None, n_others: int = 0, separation: float = 0.0,
             V: np.ndarray | None = None, within: np.ndarray | None = None) -> Localization:
    """Locate a landmark from its feature-point coordinates (6.3 steps (1)-(3)).

    Parameters
    ----------
    fields : (k, n) float
        Target distances (IDW-corrected) from the matched nodes.
    F : (m, 3) int
    coords : (k,) float
        delta(v, g_i) on the source.
    interval : (2,) float
    slack : float
        Absolute widening of the interval test.
    weights : (k,) float, optional
    orientation : (sig_s, face_grad, face_normal), optional
        Keep the landmark's turning sense: the source signature from
        :func:`direction_signature` and the target's face gradient basis and normals.
    n_others : int
        Also return up to this many other plausible answers: the best candidate on the mirror side
        (when orientation is used) first, then the best ones at least ``separation`` apart.
    separation : float
    V : (n, 3) float, optional
        Vertex positions (needed for the separation of other answers).
    within : (c,) int, optional
        Only these faces are candidates (a neighbourhood already known to hold the answer).

    Returns
    -------
    Localization
    """
    faces = np.asarray(within) if within is not None else candidate_faces(fields, F, coords, interval, slack)
    n_cand = len(faces)
    if n_cand == 0:
        faces = np.arange(len(F))
    gathered = _face_corner_values(fields, F, faces)  # shared by the fits and the turning sense
    bary, res = fit_on_faces(fields, F, faces, coords, weights, gathered)
    mirror = None
    dis = np.zeros(len(faces))
    if orientation is not None and len(coords) >= 2:
        sig_s, face_grad, face_normal = orientation
        w = np.ones(len(coords)) if weights is None else weights
        dis = turning_disagreement(fields, F, faces, face_grad, face_normal, sig_s, w, gathered)
        keep = dis <= 0.5
        if np.any(keep):
            flipped = np.where(keep, np.inf, res)
            res = np.where(keep, res, np.inf)
            if not np.all(keep):
                if V is not None and separation > 0:
                    # Near a tip the turning sense is ill-defined on a few faces around the answer:
                    # a mirror answer has to lie elsewhere.
                    xyz = np.einsum("cj,cjd->cd", bary, V[F[faces]])
                    j0 = int(np.argmin(res))
                    flipped = np.where(np.linalg.norm(xyz - xyz[j0], axis=1) >= separation, flipped, np.inf)
                m = int(np.argmin(flipped))
                if np.isfinite(flipped[m]):
                    mirror = (int(faces[m]), bary[m], float(flipped[m]), float(dis[m]))
    j = int(np.argmin(res))
    others = (mirror,) if mirror is not None else ()
    if V is not None and n_others > len(others):
        taken = [(int(faces[j]), bary[j]), *[(o[0], o[1]) for o in others]]
        others = others + _other_minima(V, F, faces, bary, res, dis, taken, n_others - len(others), separation)
    return Localization(face=int(faces[j]), bary=bary[j], residual=float(res[j]), n_candidates=n_cand,
                        others=others[:n_others] if n_others else others, has_mirror=mirror is not None)


def _other_minima(V, F, faces, bary, res, dis, taken, count, separation):
    """The best remaining candidates, each at least ``separation`` (straight line) from the others."""
    xyz = np.einsum("cj,cjd->cd", bary, V[F[faces]])
    picked = [np.einsum("j,jd->d", b, V[F[f]]) for f, b in taken]
    out = []
    for c in np.argsort(res):
        if not np.isfinite(res[c]) or len(out) >= count:
            break
        if all(np.linalg.norm(xyz[c] - q) >= separation for q in picked):
            out.append((int(faces[c]), bary[c], float(res[c]), float(dis[c])))
            picked.append(xyz[c])
    return tuple(out)


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the kernels of :func:`localize` and
    :func:`locate_many` for the array types of prepared meshes, on a two-triangle square.

    The first landmark placed after a fresh install would otherwise wait for them (several
    seconds); a worker runs this while it is idle."""
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    F = np.ascontiguousarray([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    fields = np.ascontiguousarray(np.linalg.norm(V[None] - V[:, None], axis=2)[:3])  # from three corners
    G, N = face_gradient_basis(V, F), face_normals(V, F)
    coords = fields[:, 2].copy()
    sig = direction_signature(fields, F, np.array([0]), G, N)[0]
    localize(fields, F, coords, orientation=(sig, G, N), weights=np.ones(3), n_others=1, separation=0.1, V=V)
    locate_many(fields, F, np.arange(2), coords, np.ones((2, 3)))
