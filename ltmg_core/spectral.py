"""Laplace-Beltrami eigenbasis and spectral refinement of a vertex map (beyond the paper).

The paper localizes every landmark from geodesic distances to the feature points only. Those
distances change by 10-30% between poses (its Fig. 7), and even with the IDW correction and perfect
feature correspondences this caps accuracy at about 83% of landmarks within 0.05 on TOSCA
(measured, see docs/architecture.md). We therefore use the paper's result as the initialization
of a dense map that is then refined with ZoomOut (Melzi et al., SIGGRAPH Asia 2019): alternately
fit a functional map between growing spectral bases and recover the point map by nearest
neighbours. The refined map places a set of anchors from which landmarks are localized with short
geodesic coordinates (:mod:`ltmg_core.transfer`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from numba import njit
from scipy.linalg import solve_triangular

from .heat import SparseFactor
from .threads import in_halves


def laplacian_eigenbasis(V: np.ndarray, F: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k lowest eigenpairs of the intrinsic-Delaunay cotan Laplacian, L phi = lambda M phi.

    The plain cotan Laplacian has negative weights on obtuse or sliver triangles (thousands on a
    simplified scan), which made the eigensolver stall; robust-laplacian (Sharp and Crane 2020)
    builds it on an intrinsic Delaunay triangulation, where every weight is non-negative.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    k : int

    Returns
    -------
    evals : (k,) float
    evecs : (n, k) float
        Orthonormal for the mass matrix normalized to unit total area, so that the basis (and
        every functional map built on it) does not depend on the units of the mesh.
    """
    import robust_laplacian

    n = len(V)
    k = int(min(k, n - 2))
    L, M0 = robust_laplacian.mesh_laplacian(np.asarray(V, dtype=float), np.asarray(F, dtype=np.int64))
    L = L.tocsc()
    area = np.asarray(M0.diagonal(), dtype=float)
    area = np.maximum(area, 1e-12 * area.mean())
    area = area / area.sum()
    # With M diagonal, L phi = lambda M phi is the standard problem A psi = lambda psi for
    # A = M^-1/2 L M^-1/2 and phi = M^-1/2 psi: ARPACK then needs no M-inner products, and a
    # symmetric (minimum-degree, no pivoting) factorization of the shifted A has 40% fewer
    # nonzeros than the general one eigsh would make. Same eigenpairs to 1e-13, 20% faster.
    scale = 1.0 / np.sqrt(area)
    A = (sp.diags(scale) @ L @ sp.diags(scale)).tocsc()
    # Shift-invert around a small negative value: L is only positive semi-definite.
    sigma = -1e-6 * float(L.diagonal().mean() / area.mean())
    # Its solves by ltmg_core.heat's substitution: faster than SuperLU's, and without the
    # interpreter lock, which the eigensolver's thread would otherwise take from the others.
    lu = SparseFactor(A - sigma * sp.identity(n, format="csc"))
    shifted_inverse = sla.LinearOperator((n, n), matvec=lu.solve, dtype=float)
    rng = np.random.default_rng(0)
    v0 = rng.standard_normal(n)
    # tol 1e-12 instead of machine precision: 17% fewer solves and restarts (TOSCA cat0 0.37 ->
    # 0.30 s, Sumner cat 03 0.64 -> 0.51 s), the same eigenpairs to 4e-15 (some vectors of
    # opposite sign, which no functional map minds).
    evals, psi = sla.eigsh(A, k=k, sigma=sigma, which="LM", v0=v0, OPinv=shifted_inverse, tol=1e-12)
    evecs = scale[:, None] * psi
    order = np.argsort(evals)
    return evals[order], evecs[:, order]


def wave_kernel_signature(evals: np.ndarray, evecs: np.ndarray, vertex_area: np.ndarray, n_energies: int,
                          variance: float = 7.0) -> np.ndarray:
    """Wave kernel signature (Aubry, Schlickewei and Cremers 2011) at every vertex.

    The probability of a quantum particle of log-energy e to be found at a vertex: a sum of the
    eigenfunctions squared under a Gaussian window in log-eigenvalue. Intrinsic (blind to left
    and right) and stable under near-isometries, it describes every vertex without any feature
    point, which is what it adds to a map started from a partial matching.

    Parameters
    ----------
    evals : (k,) float
    evecs : (n, k) float
        As :func:`laplacian_eigenbasis` returns them. The constant eigenfunction of each
        connected component (eigenvalue ~ 0) carries no information and is left out.
    vertex_area : (n,) float
    n_energies : int
        Log-energies, evenly spread between the smallest and largest eigenvalue kept.
    variance : float
        Width of the window, in steps between energies (7 as in the paper).

    Returns
    -------
    (n, n_energies) float
        Each column scaled to unit norm in the L2 product of the surface normalized to unit
        area, so that meshes of any size or units compare.
    """
    keep = evals > 1e-6 * max(float(np.max(evals)), 1e-300)
    log_e = np.log(evals[keep])
    energies = np.linspace(log_e.min(), log_e.max() / 1.02, n_energies)
    sigma = variance * (energies[1] - energies[0]) if n_energies > 1 else 1.0
    window = np.exp(-((energies[None, :] - log_e[:, None]) ** 2) / (2.0 * sigma**2))  # (k, E)
    wks = (evecs[:, keep] ** 2) @ window / window.sum(axis=0)[None, :]
    area = vertex_area / vertex_area.sum()
    return wks / np.sqrt(np.maximum((wks**2 * area[:, None]).sum(axis=0), 1e-300))[None, :]


def descriptor_disagreement(source_wks: np.ndarray, target_wks: np.ndarray) -> float:
    """Mean relative L1 difference between the wave kernel signatures of points and of their
    images under a map, ``(p, E)`` each: 0 when the map keeps the descriptor."""
    diff = np.abs(source_wks - target_wks).sum(axis=1)
    size = 0.5 * (np.abs(source_wks).sum(axis=1) + np.abs(target_wks).sum(axis=1))
    return float(np.mean(diff / np.maximum(size, 1e-12)))


def nearest_columns(queries: np.ndarray, points: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Index of the nearest column of ``points`` for each column of ``queries``, by a scan in
    float64 (|p|^2 - 2 q.p, one product per block of queries): for a few dozen dimensions or
    fewer and a few thousand points or more, where building a k-d tree costs more than the scan.

    Parameters
    ----------
    queries : (d, q) float
    points : (d, p) float
    chunk : int
        Queries per block (memory O(chunk * p)).

    Returns
    -------
    (q,) int
    """
    norms = np.einsum("kn,kn->n", points, points)
    out = np.empty(queries.shape[1], dtype=np.int64)
    for a in range(0, queries.shape[1], chunk):
        out[a:a + chunk] = np.argmin(norms[:, None] - 2.0 * (points.T @ queries[:, a:a + chunk]), axis=0)
    return out


def nearest_rows(queries: np.ndarray, points: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Index of the nearest row of ``points`` for each row of ``queries`` (brute force, BLAS).

    Parameters
    ----------
    queries : (q, d) float
    points : (p, d) float
    chunk : int
        Queries per block (memory O(chunk * p)).

    Returns
    -------
    (q,) int
    """
    return NearestRows(points)(queries, chunk)


class NearestRows:
    """Fixed points for repeated :func:`nearest_rows` queries (their squared norms made once).

    Parameters
    ----------
    points : (p, d) float
        Kept as float32.
    """

    def __init__(self, points: np.ndarray):
        points = np.asarray(points, dtype=np.float32)
        self.norms = np.einsum("ij,ij->i", points, points)
        # -2 p instead of p: scaling by a power of two is exact, so q . (-2 p) is -2 (q . p) to
        # the bit, and each block needs one pass less (these blocks are megabytes).
        self._minus_twice = -2.0 * points

    @property
    def shape(self) -> tuple[int, int]:
        return self._minus_twice.shape

    def __call__(self, queries: np.ndarray, chunk: int = 2048) -> np.ndarray:
        """Index of the nearest point for each row of ``queries`` (q, d), (q,) int."""
        queries = np.asarray(queries, dtype=np.float32)
        out = np.empty(len(queries), dtype=np.int64)
        for s in range(0, len(queries), chunk):
            block = queries[s : s + chunk] @ self._minus_twice.T
            block += self.norms[None, :]  # in place
            out[s : s + chunk] = np.argmin(block, axis=1)
        return out


class LazyNearestRows:
    """The (n,) int array ``NearestRows(points)(queries)``, each entry found when first read.

    A map kept for every vertex of a mesh may be read at only a few (a symmetry, read where a
    patch is repaired): searching all n rows at once costs n x p x d, 1.3 s for 15k x 15k in 100
    dimensions here, against 0.07 s for the 1000 samples usually read. Indexes like that array
    (an int, int array or bool mask); ``np.asarray`` of it finds every entry.

    Parameters
    ----------
    queries : (n, d) float
    points : (p, d) float
    """

    def __init__(self, queries: np.ndarray, points: np.ndarray):
        self.queries = queries
        self.nearest = NearestRows(points)
        self.found = np.full(len(queries), -1, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.found)

    @property
    def shape(self) -> tuple[int]:
        return self.found.shape

    def __getitem__(self, index):
        rows = np.arange(len(self.found))[index]
        wanted = np.atleast_1d(rows)
        missing = np.unique(wanted[self.found[wanted] < 0])
        if len(missing):
            self.found[missing] = self.nearest(self.queries[missing])
        return self.found[rows]

    def __array__(self, dtype=None, copy=None):
        values = self[:]
        return values if dtype is None else values.astype(dtype)


# fastmath lets the float64 sums be reordered into SIMD lanes: 4x; nogil lets it run in a thread
# beside heat solves (the reverse map of TargetSession.anchors).
@njit(cache=True, fastmath=True, nogil=True)
def nearest_candidates(queries: np.ndarray, points: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """For each query, the nearest of its own candidate rows of ``points``.

    Parameters
    ----------
    queries : (q, d) float32
    points : (p, d) float32
    candidates : (q, c) int
        Rows of ``points`` each query may choose from.

    Returns
    -------
    (q,) int
        The chosen row of ``points`` (first of equals).
    """
    q, d = queries.shape
    out = np.empty(q, dtype=np.int64)
    for i in range(q):
        best, best_j = np.inf, -1
        for c in range(candidates.shape[1]):
            j = candidates[i, c]
            dist = 0.0
            for a in range(d):
                diff = np.float64(points[j, a]) - np.float64(queries[i, a])
                dist += diff * diff
            if dist < best:
                best, best_j = dist, j
        out[i] = best_j
    return out


class WeightedLeastSquares:
    """Weighted least-squares fits of values by the leading k columns of a fixed basis.

    One QR of the (square-root) weighted basis serves every k (the leading k columns of Q R are
    Q_k R_kk), and each k's pseudo-inverse is made once, so the fits of a source basis can be
    shared by every ZoomOut refinement from that source.

    Parameters
    ----------
    basis : (p, K) float
    weights : (p,) float, optional
        Weight of each row (sample areas); all alike by default.
    keep_pinvs : bool
        Keep each k's pseudo-inverse for the next fit (the default), or make it again each time
        (the same numbers, for fits kept long but used rarely: the pseudo-inverses of 5000 rows
        take 41 MB, the QR 4 MB).
    """

    def __init__(self, basis: np.ndarray, weights: np.ndarray | None = None, keep_pinvs: bool = True):
        p = len(basis)
        self.keep_pinvs = keep_pinvs
        self.root = np.ones(p) if weights is None else np.sqrt(weights / np.mean(weights))
        self.Q, self.R = np.linalg.qr(self.root[:, None] * basis)
        # The leading k x k block of R^-1 is the inverse of R's leading block (R is triangular),
        # so one small inverse serves every k; products are cheaper than a triangular solve with
        # p right-hand sides per k (which OpenBLAS runs slower on two threads than on one).
        self.R_inv = solve_triangular(self.R, np.eye(self.R.shape[0]))
        self._pinv: dict[int, np.ndarray] = {}

    def pinv(self, k: int) -> np.ndarray:
        """(k, p) matrix mapping values at the rows to their fit's coefficients."""
        if k in self._pinv:
            return self._pinv[k]
        pinv = (self.R_inv[:k, :k] @ self.Q[:, :k].T) * self.root[None, :]
        if self.keep_pinvs:
            self._pinv[k] = pinv
        return pinv

    def fit(self, k: int, values: np.ndarray) -> np.ndarray:
        """Coefficients c minimizing sum_i w_i ||basis[i, :k] c - values[i]||^2, (k, ...)."""
        return self.pinv(k) @ values


def zoomout(
    basis_s: np.ndarray,
    basis_t: np.ndarray,
    init_map: np.ndarray,
    k_start: int,
    k_end: int,
    step: int,
    neighbours: np.ndarray | None = None,
    weights: np.ndarray | None = None,
    source_fit: WeightedLeastSquares | None = None,
    halves: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """ZoomOut refinement of a map from source samples to target samples.

    Parameters
    ----------
    basis_s : (p, K) float
        Source basis at the source samples.
    basis_t : (q, K) float
        Target basis at the target samples.
    init_map : (p,) int
        Index (into the target samples) of the image of each source sample.
    k_start, k_end, step : int
        Basis sizes visited.
    neighbours : (q, c) int, optional
        For each target sample, the samples around it. When given, each source sample looks for
        its new image only around its current one (c candidates instead of q): a refinement of
        a map that is already right at a coarse scale, much cheaper on large meshes.
    weights : (p,) float, optional
        Area of each source sample: the functional map is then the least-squares fit in the
        surface's L2 inner product (as ZoomOut's mass-matrix projection) instead of one that
        counts every sample alike.
    source_fit : WeightedLeastSquares, optional
        The fits of ``basis_s`` (at least ``k_end`` columns) with these weights, when they are
        shared by several refinements from the same source.
    halves : bool
        With ``neighbours``: each step's product and searches shared out in halves between this
        thread and one beside it (:func:`ltmg_core.threads.in_halves`; the same map to the bit),
        for a caller with the other core idle.

    Returns
    -------
    C : (k_end, k_end) float
        Final functional map, ``basis_s @ C ~ basis_t[p2p]``.
    p2p : (p,) int
        Refined image of each source sample (index into the target samples).
    """
    p2p = np.asarray(init_map, dtype=np.int64)
    k_end = min(k_end, basis_s.shape[1], basis_t.shape[1])
    ks = list(range(k_start, k_end + 1, step))
    if not ks or ks[-1] != k_end:
        ks.append(k_end)
    fits = source_fit if source_fit is not None else WeightedLeastSquares(basis_s[:, :k_end], weights)

    def fit(k, p2p):
        return fits.fit(k, basis_t[p2p, :k])

    for k in ks:
        C = fit(k, p2p)
        # Adjoint recovery: compare each source point with the target points pulled back by C.
        # It is markedly more robust than pushing the source points forward (measured on TOSCA).
        if halves and neighbours is not None:
            p2p = _halved_step(basis_s[:, :k], basis_t[:, :k], C, neighbours[p2p])
            continue
        pulled = (basis_t[:, :k] @ C.T).astype(np.float32)
        if neighbours is None:
            p2p = nearest_rows(basis_s[:, :k], pulled)
        else:
            queries = np.ascontiguousarray(basis_s[:, :k], dtype=np.float32)
            p2p = nearest_candidates(queries, pulled, neighbours[p2p])
    return fit(k_end, p2p), p2p


def _halved_step(basis_s: np.ndarray, basis_t: np.ndarray, C: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """One ZoomOut step of :func:`zoomout` with ``neighbours``, its product and its searches each
    in two halves of rows (a row of a product does not depend on the others: the same bits)."""
    pulled = np.empty((len(basis_t), C.shape[0]), dtype=np.float32)
    queries = np.ascontiguousarray(basis_s, dtype=np.float32)
    p2p = np.empty(len(queries), dtype=np.int64)

    def product(a, b):
        pulled[a:b] = basis_t[a:b] @ C.T

    def search(a, b):
        p2p[a:b] = nearest_candidates(queries[a:b], pulled, candidates[a:b])

    in_halves(product, len(pulled))
    in_halves(search, len(queries))
    return p2p


def fmap_from_functions(
    basis_s: np.ndarray,
    area_s: np.ndarray,
    funcs_s: np.ndarray,
    basis_t: np.ndarray,
    area_t: np.ndarray,
    funcs_t: np.ndarray,
    k: int,
    mu: float = 1e-3,
) -> np.ndarray:
    """Functional map preserving corresponding functions, in our convention basis_s @ C ~ basis_t.

    Solves min ||C^T A - B||^2 + mu sum_ij (i - j)^2 C_ij^2, with A, B the spectral coefficients of
    the source and target functions; the penalty on coefficients far from the diagonal stands in for
    Laplacian commutativity (eigenvalues grow about linearly with their index on a surface).

    Parameters
    ----------
    basis_s : (n_s, >= k) float
    area_s : (n_s,) float
        Vertex areas (normalized here to unit total, as the basis).
    funcs_s : (n_s, q) float
    basis_t : (n_t, >= k) float
    area_t : (n_t,) float
    funcs_t : (n_t, q) float
        Function j on the target corresponds to function j on the source.
    k : int
    mu : float

    Returns
    -------
    (k, k) float
    """
    A = (basis_s[:, :k] * (area_s / area_s.sum())[:, None]).T @ funcs_s
    B = (basis_t[:, :k] * (area_t / area_t.sum())[:, None]).T @ funcs_t
    idx = np.arange(k, dtype=float)
    G = A @ A.T
    Ct = np.empty((k, k))  # rows: target coefficients
    for i in range(k):
        reg = np.diag(mu * (idx - idx[i]) ** 2 + 1e-9)
        Ct[i] = np.linalg.solve(G + reg, A @ B[i])
    return Ct.T


def orientation_operators(basis: np.ndarray, F: np.ndarray, face_gradients: np.ndarray, face_normals: np.ndarray,
                          face_area: np.ndarray, funcs: np.ndarray, k: int, scale: float) -> np.ndarray:
    """The operators g -> <n, grad f x grad g> of some functions f, in the basis (Ren et al. 2018).

    A map that keeps the surface's turning sense commutes with them (X O_s = O_t X for a map of
    coefficients X from source to target), a mirror map anticommutes: what lets a functional map
    built from intrinsic descriptors, blind to left and right, choose the right side.

    Parameters
    ----------
    basis : (n, >= k) float
    F : (m, 3) int
    face_gradients, face_normals : (m, 3, 3), (m, 3) float
        As in :class:`~ltmg_core.prepare.PreparedMesh`.
    face_area : (m,) float
    funcs : (n, q) float
    k : int
    scale : float
        sqrt(area) of the mesh: gradients are taken in that unit, so meshes of any size compare.

    Returns
    -------
    (q, k, k) float
    """
    phi = basis[:, :k]
    grad_phi = np.einsum("fck,fcx->fxk", phi[F], face_gradients) * scale  # (m, 3, k)
    phi_face = phi[F].mean(axis=1) * (face_area / face_area.sum())[:, None]  # (m, k), integration weights
    ops = np.empty((funcs.shape[1], k, k))
    for d in range(funcs.shape[1]):
        grad_f = np.einsum("fc,fcx->fx", funcs[F, d], face_gradients) * scale
        turn = np.einsum("fx,fxk->fk", np.cross(face_normals, grad_f), grad_phi)  # n . (grad f x grad phi_j)
        ops[d] = phi_face.T @ turn
    return ops


def oriented_fmap(A: np.ndarray, B: np.ndarray, ops_s: np.ndarray, ops_t: np.ndarray, weight: float,
                  mu: float = 1e-3) -> np.ndarray:
    """Functional map preserving descriptors and commuting with their orientation operators.

    Minimizes ||X A - B||^2 + mu sum_ij (i - j)^2 X_ij^2 + w sum_d ||X O_s,d - O_t,d X||^2 over the
    map of coefficients X from source to target (as :func:`fmap_from_functions`, whose energy is
    the first two terms); ``w`` is ``weight`` times the ratio of the descriptor term's scale to
    the operators', so that the weight is relative.

    Parameters
    ----------
    A, B : (k, q) float
        Spectral coefficients of the corresponding descriptors on the source and the target.
    ops_s, ops_t : (r, k, k) float
        :func:`orientation_operators` of r corresponding descriptors.
    weight : float
    mu : float

    Returns
    -------
    (k, k) float
        C in our convention (``basis_s @ C ~ basis_t`` at corresponding points), that is X^T.
    """
    k = A.shape[0]
    eye = np.eye(k)
    H = np.kron(A @ A.T, eye)  # vec(X A) = (A^T kron I) vec(X), column-major vec
    idx = np.arange(k, dtype=float)
    H[np.diag_indices_from(H)] += (mu * (idx[:, None] - idx[None, :]) ** 2).ravel(order="F") + 1e-9
    rhs = (B @ A.T).ravel(order="F")
    orient = np.zeros_like(H)
    for Os, Ot in zip(ops_s, ops_t, strict=True):
        M = np.kron(Os.T, eye) - np.kron(eye, Ot)
        orient += M.T @ M
    w = weight * np.trace(A @ A.T) * k / max(np.trace(orient), 1e-300)
    X = np.linalg.solve(H + w * orient, rhs).reshape(k, k, order="F")
    return X.T


def map_points(basis_s_at_points: np.ndarray, basis_t: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Target vertex of source points under the functional map (adjoint recovery).

    Parameters
    ----------
    basis_s_at_points : (q, k) float
    basis_t : (n_t, >= k) float
    C : (k, k) float

    Returns
    -------
    (q,) int
    """
    k = C.shape[0]
    return nearest_rows(basis_s_at_points[:, :k], basis_t[:, :k] @ C.T)
