"""Heat-method distances from many sources at once (Crane et al. 2013), on the mollified
intrinsic Delaunay triangulation of the mesh's tufted cover (Sharp and Crane 2020).

This is the robust heat method of potpourri3d's ``MeshHeatMethodDistanceSolver(use_robust=True)``
(geometry-central), rebuilt on arrays so that one call solves a batch of sources: the two
sparse solves of a batch run as one substitution over all its columns, the unit gradients and
their divergence as one loop over the faces, where potpourri3d walks the mesh once per source.
The fields agree with potpourri3d's to rounding (of the largest distance: 1e-13 on the sample
cat, with and without holes cut out, in tests/test_heat.py; 2e-11 at worst on the 62 TOSCA-5k
and Sumner meshes), at a fraction of the time per source.

The construction, as geometry-central's:

1. The tufted cover: every face twice, once per side. An edge of two faces glues their front
   sides together and their back sides together; a boundary edge glues a face's front to its
   own back. A closed surface is so two copies of itself (handled here as one copy with the
   Poisson shift halved, which gives the same fields); a surface with boundary is doubled
   into a closed one. Faces that disagree on their orientation are glued front to back, and
   the faces around an edge of three or more (a fin, parts that touch along an edge) pairwise
   in the order they stand around it, as Sharp and Crane sort them (and robust-laplacian's
   Laplacian does). potpourri3d's heat solver glues those in the order its mesh lists them:
   the same cover around an edge of three faces (any order of three glues the same pairs),
   another one around an edge of four or more (measured: its fields differ from these by up
   to 2.5e-4 of the largest distance on a remeshed synthetic body with four such edges, 1.2%
   on a sphere with three flat fins on one edge).
2. Intrinsic mollification: every edge length grows by the least amount that makes each
   triangle inequality hold with a margin of 1e-5 of the mean edge length.
3. Intrinsic Delaunay flips: an edge whose opposite angles sum past pi is replaced by the
   other diagonal of its two triangles, its length from their layout in the plane. Two
   triangles may share a second edge (around a vertex of degree two, or an ear of a boundary
   and its back in the cover); the flip then joins a vertex to itself, which an intrinsic
   triangulation allows, as geometry-central's does. Leaving those edges unflipped changed
   the Laplacian by up to 47% of its largest entry on the sample cat with holes cut out.
4. On that triangulation: the lumped mass matrix M, the cotan Laplacian L, the heat step
   (M + t L) u = delta with t the squared mean edge length, the unit gradient of u on each
   face, its divergence, and the Poisson step (L + 1e-6 I) phi = div, shifted to zero at the
   sources.

Meshes it does not cover (a vertex on no face, a flip to a length that is not finite) make
:func:`intrinsic_heat_operators` return None; the caller then uses potpourri3d.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from .mesh import edge_groups

MOLLIFY_FACTOR = 1e-5  # geometry-central's, relative to the mean edge length
DELAUNAY_TOLERANCE = 1e-6  # an edge is flipped when its cotan weight is below minus this
POISSON_SHIFT = 1e-6  # of the tufted cover's Laplacian (semi-definite: shifted to factor it)
_SYMMETRIC_LU = {"permc_spec": "MMD_AT_PLUS_A", "diag_pivot_thresh": 0.0, "options": {"SymmetricMode": True}}


def _cover(F: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Faces and half-edge twins of the tufted cover (one sheet when the surface is closed and
    consistently oriented).

    Half-edge ``3 f + j`` goes from ``faces[f, j]`` to ``faces[f, (j + 1) % 3]``. With two
    sheets, face ``m + f`` is the back of face ``f``, ``(a, c, b)``, and its half-edge ``j`` is
    the reverse of the front's ``2 - j``.

    Around an edge, the faces on it are taken in turn about the edge's direction ``u`` (by the
    angle of their third vertex, as geometry-central's ``buildIntrinsicTuftedCover``), and the
    sheet of each that runs along ``u`` is glued to the sheet of the next that runs against it.
    That glues a boundary edge's front to its own back, the fronts of two consistently oriented
    faces to each other (and their backs), the front of one to the back of the other where two
    faces disagree on their orientation, and the faces around an edge of three or more (a fin,
    two parts that touch along an edge) pairwise in the order they stand around it. The pairs do
    not depend on the direction chosen for ``u`` (the other one reverses the order and swaps the
    sheets of every pair).

    Returns
    -------
    faces : (m', 3) int
    twin : (3 m',) int
    closed : bool
        True when one sheet stands for the two.
    """
    m = len(F)
    he, order, starts, counts = edge_groups(F)  # he row j * m + f: edge j of face f
    # Rows (j * m + f) to half-edge ids (3 f + j).
    hid = (np.arange(3 * m) % m) * 3 + np.arange(3 * m) // m
    faces = np.array(F, dtype=np.int64)  # a copy: the flips rewrite it
    # Edges of two faces, their half-edges ha and hb; along u is ha's direction.
    pair = starts[counts == 2]
    ra, rb = order[pair], order[pair + 1]
    ha, hb = hid[ra], hid[rb]
    same = he[ra, 0] == he[rb, 0]
    if np.all(counts == 2) and not np.any(same):
        twin = np.empty(3 * m, dtype=np.int64)
        twin[ha], twin[hb] = hb, ha
        return faces, twin, True

    def back(h):  # the back sheet's half-edge that reverses front half-edge h
        return 3 * m + (h // 3) * 3 + (2 - h % 3)

    twin = np.full(6 * m, -1, dtype=np.int64)

    def glue(x, y):
        twin[x], twin[y] = y, x

    # Boundary edges: front to its own back.
    one = hid[order[starts[counts == 1]]]
    glue(one, back(one))
    # Edges of two faces.
    glue(ha, np.where(same, back(hb), hb))
    glue(np.where(same, hb, back(hb)), back(ha))
    # Edges of three or more faces, each in turn about u.
    for start, count in zip(starts[counts > 2], counts[counts > 2], strict=True):
        rows = order[start:start + count]
        tail, tip = he[rows[0]]
        u = V[tip] - V[tail]
        bx, by = _tangent_basis(u)
        third = V[faces[hid[rows] // 3, (hid[rows] % 3 + 2) % 3]]
        out = third - V[tail]
        out = out / np.linalg.norm(out, axis=1, keepdims=True)
        angle = np.arctan2(out @ by, out @ bx)
        turn = rows[np.argsort(-angle, kind="stable")]
        along = he[turn, 0] == tail
        h = hid[turn]
        with_u, against_u = np.where(along, h, back(h)), np.where(along, back(h), h)
        glue(with_u, np.roll(against_u, -1))
    return np.vstack([faces, faces[:, [0, 2, 1]]]), twin, False


def _tangent_basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors that make a right-handed frame with ``u`` (geometry-central's
    ``Vector3::buildTangentBasis``, so that faces around an edge are taken in its order)."""
    u = u / np.linalg.norm(u)
    test = np.array([1.0, 0.0, 0.0]) if abs(u[0]) <= 0.9 else np.array([0.0, 1.0, 0.0])
    bx = np.cross(test, u)
    bx /= np.linalg.norm(bx)
    by = np.cross(u, bx)
    return bx, by / np.linalg.norm(by)


@nb.njit(cache=True, nogil=True)
def _area(a, b, c):
    # Heron's formula in the stable ordering (Kahan); 0 for a degenerate triangle.
    x, y, z = a, b, c
    if x < y:
        x, y = y, x
    if y < z:
        y, z = z, y
    if x < y:
        x, y = y, x
    s = (x + (y + z)) * (z - (x - y)) * (z + (x - y)) * (x + (y - z))
    return 0.25 * np.sqrt(max(s, 0.0))


@nb.njit(cache=True, nogil=True)
def _half_cotan(length, h):
    """Half the cotangent of the angle opposite half-edge h in its face."""
    f3 = (h // 3) * 3
    lh, ln, lp = length[h], length[f3 + (h - f3 + 1) % 3], length[f3 + (h - f3 + 2) % 3]
    area = _area(lh, ln, lp)
    if area <= 0.0:
        return 0.0
    return (-lh * lh + ln * ln + lp * lp) / (8.0 * area)


@nb.njit(cache=True, nogil=True)
def _face_quantities(length):
    """Each face's area and each half-edge's half-cotangent (as the flips measure them), (m,)
    and (m, 3)."""
    m = length.shape[0] // 3
    area = np.empty(m)
    w = np.empty((m, 3))
    for f in range(m):
        area[f] = _area(length[3 * f], length[3 * f + 1], length[3 * f + 2])
        for j in range(3):
            w[f, j] = _half_cotan(length, 3 * f + j)
    return area, w


@nb.njit(cache=True, nogil=True)
def _flip_to_delaunay(faces, twin, length, tolerance):
    """Flip edges until every one is intrinsic Delaunay (in place); the number of flips, or -1
    when an edge that should be flipped could not be."""
    n_half = twin.shape[0]
    queue = np.empty(n_half + 1, dtype=np.int64)
    queued = np.ones(n_half, dtype=np.bool_)
    for h in range(n_half):
        queue[h] = h
    head, size, cap = 0, n_half, n_half + 1
    flips = 0
    while size > 0:
        h = queue[head]
        head = (head + 1) % cap
        size -= 1
        queued[h] = False
        t = twin[h]
        if t < 0 or _half_cotan(length, h) + _half_cotan(length, t) >= -tolerance:
            continue
        f1, a = h // 3, h % 3
        f2, b = t // 3, t % 3
        if f1 == f2:
            continue
        i, j, k = faces[f1, a], faces[f1, (a + 1) % 3], faces[f1, (a + 2) % 3]
        l_v = faces[f2, (b + 2) % 3]
        hn, hp = 3 * f1 + (a + 1) % 3, 3 * f1 + (a + 2) % 3  # j -> k, k -> i
        tn, tp = 3 * f2 + (b + 1) % 3, 3 * f2 + (b + 2) % 3  # i -> l, l -> j
        d, l_ik, l_jk, l_il, l_jl = length[h], length[hp], length[hn], length[tn], length[tp]
        # Lay the two triangles out in the plane, i at the origin and j on the x axis.
        xk = (d * d + l_ik * l_ik - l_jk * l_jk) / (2.0 * d)
        yk = np.sqrt(max(l_ik * l_ik - xk * xk, 0.0))
        xl = (d * d + l_il * l_il - l_jl * l_jl) / (2.0 * d)
        yl = -np.sqrt(max(l_il * l_il - xl * xl, 0.0))
        new = np.sqrt((xk - xl) ** 2 + (yk - yl) ** 2)
        if not np.isfinite(new):
            continue
        # The faces (i, l, k) and (l, j, k), counter-clockwise as (i, j, k) and (j, i, l) were:
        # tn, hp, tp, hn become their half-edges 0 and 2, 0 and 1. An outer edge may be one of
        # the two faces' own (the faces share two edges: a vertex of degree two, or an ear of a
        # boundary and its back); its twin is then renamed with it, and the flip can join a
        # vertex to itself, which an intrinsic triangulation allows (as geometry-central does).
        a0, a1, a2 = 3 * f1, 3 * f1 + 1, 3 * f1 + 2
        b0, b1, b2 = 3 * f2, 3 * f2 + 1, 3 * f2 + 2
        olds = (tn, hp, tp, hn)
        news = (a0, a2, b0, b1)
        outer = (twin[tn], twin[hp], twin[tp], twin[hn])
        faces[f1, 0], faces[f1, 1], faces[f1, 2] = i, l_v, k
        faces[f2, 0], faces[f2, 1], faces[f2, 2] = l_v, j, k
        length[a0], length[a1], length[a2] = l_il, new, l_ik
        length[b0], length[b1], length[b2] = l_jl, l_jk, new
        for q in range(4):
            o = outer[q]
            for r in range(4):
                if o == olds[r]:
                    o = news[r]
                    break
            twin[news[q]] = o
            if o >= 0:
                twin[o] = news[q]
        twin[a1], twin[b2] = b2, a1
        flips += 1
        if flips > 100 * n_half:  # the flips always end; this only guards against a bad input
            return -1
        for e in (a0, a2, b0, b1):
            if not queued[e]:
                queued[e] = True
                queue[(head + size) % cap] = e
                size += 1
    # Every edge between two faces is Delaunay now, unless a flip gave a non-finite length
    # (geometry-central does not flip it either): then -1, and the caller keeps potpourri3d.
    for h in range(n_half):
        t = twin[h]
        if t > h and t // 3 != h // 3 and _half_cotan(length, h) + _half_cotan(length, t) < -tolerance:
            return -1
    return flips


@nb.njit(cache=True, nogil=True)
def _unit_gradient_divergence(u, faces, ex, ey, w, out):
    """Add to ``out`` the divergence of the unit gradient of each column of ``u`` (in place).

    On each face: the gradient direction, the sum over its corners of the opposite half-edge
    turned a quarter turn times u there; made unit (a zero one stays zero); then each half-edge
    h gives its half-cotan times <e_h, X> to its tail and takes it from its tip.
    """
    k = u.shape[1]
    for f in range(faces.shape[0]):
        v0, v1, v2 = faces[f, 0], faces[f, 1], faces[f, 2]
        for c in range(k):
            gx = -ey[f, 1] * u[v0, c] - ey[f, 2] * u[v1, c] - ey[f, 0] * u[v2, c]
            gy = ex[f, 1] * u[v0, c] + ex[f, 2] * u[v1, c] + ex[f, 0] * u[v2, c]
            norm = np.sqrt(gx * gx + gy * gy)
            if norm > 0.0:
                r = 1.0 / norm
                gx *= r
                gy *= r
            a = w[f, 0] * (ex[f, 0] * gx + ey[f, 0] * gy)
            b = w[f, 1] * (ex[f, 1] * gx + ey[f, 1] * gy)
            d = w[f, 2] * (ex[f, 2] * gx + ey[f, 2] * gy)
            out[v0, c] += a - d
            out[v1, c] += b - a
            out[v2, c] += d - b


@nb.njit(cache=True, nogil=True)
def _lu_solve(l_ptr, l_idx, l_val, u_ptr, u_idx, u_val, u_diag, perm_r, perm_c, b, out):
    """x with P_r A P_c = L U for each column of b (into ``out``): y = P_r b, then L (unit
    lower, strictly lower part by columns) and U (strictly upper part by columns, and its
    diagonal) solved in place, x = P_c y. The columns are the inner loop, so a batch is read row
    by row; each column gets the operations of :func:`_lu_solve_one` in the same order, so its
    answer does not depend on the batch it is in."""
    n, k = b.shape
    y = np.empty_like(b)
    for i in range(n):
        r = perm_r[i]
        for c in range(k):
            y[r, c] = b[i, c]
    for j in range(n):
        for p in range(l_ptr[j], l_ptr[j + 1]):
            i, v = l_idx[p], l_val[p]
            for c in range(k):
                y[i, c] -= v * y[j, c]
    for j in range(n - 1, -1, -1):
        d = u_diag[j]
        for c in range(k):
            y[j, c] /= d
        for p in range(u_ptr[j], u_ptr[j + 1]):
            i, v = u_idx[p], u_val[p]
            for c in range(k):
                y[i, c] -= v * y[j, c]
    for i in range(n):
        r = perm_c[i]
        for c in range(k):
            out[i, c] = y[r, c]


@nb.njit(cache=True, nogil=True)
def _lu_solve_one(l_ptr, l_idx, l_val, u_ptr, u_idx, u_val, u_diag, perm_r, perm_c, b, out):
    """:func:`_lu_solve` for one right-hand side, (n,)."""
    n = b.shape[0]
    y = np.empty_like(b)
    for i in range(n):
        y[perm_r[i]] = b[i]
    for j in range(n):
        yj = y[j]
        for p in range(l_ptr[j], l_ptr[j + 1]):
            y[l_idx[p]] -= l_val[p] * yj
    for j in range(n - 1, -1, -1):
        yj = y[j] / u_diag[j]
        y[j] = yj
        for p in range(u_ptr[j], u_ptr[j + 1]):
            y[u_idx[p]] -= u_val[p] * yj
    for i in range(n):
        out[i] = y[perm_c[i]]


def _strictly(T: sp.csc_matrix, lower: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """indptr, indices and data of the strictly lower (or upper) part of a CSC matrix."""
    col = np.repeat(np.arange(T.shape[1]), np.diff(T.indptr))
    keep = T.indices > col if lower else T.indices < col
    indptr = np.zeros(T.shape[1] + 1, dtype=np.int64)
    np.cumsum(np.bincount(col[keep], minlength=T.shape[1]), out=indptr[1:])
    return indptr, T.indices[keep].astype(np.int64), T.data[keep]


class SparseFactor:
    """A sparse LU factorization (SuperLU, symmetric mode: a symmetric matrix factored without
    pivoting) solved by :func:`_lu_solve`: 1.5x faster than SuperLU's own solve for one
    right-hand side, 5-10x on a batch, and without the interpreter lock.

    Parameters
    ----------
    A : (n, n) sparse float
    """

    def __init__(self, A: sp.spmatrix):
        lu = sla.splu(A.tocsc(), **_SYMMETRIC_LU)
        U = lu.U.tocsc()
        self._args = (*_strictly(lu.L.tocsc(), lower=True), *_strictly(U, lower=False), U.diagonal().copy(),
                      lu.perm_r.astype(np.int64), lu.perm_c.astype(np.int64))

    def solve(self, b: np.ndarray) -> np.ndarray:
        """A^-1 b for b of shape (n,) or (n, k)."""
        if np.ndim(b) == 1:
            return self.solve(np.asarray(b, dtype=float)[:, None])[:, 0]
        b = np.ascontiguousarray(b, dtype=float)
        out = np.empty_like(b)
        if b.shape[1] < 4:  # the batched kernel's inner loop costs more than it saves
            for c in range(b.shape[1]):
                column = np.empty(len(b))
                _lu_solve_one(*self._args, np.ascontiguousarray(b[:, c]), column)
                out[:, c] = column
        else:
            _lu_solve(*self._args, b, out)
        return out


class HeatOperators:
    """The factored heat method of one mesh (see the module docstring).

    Attributes
    ----------
    n : int
        Vertices.
    n_flips : int
        Edges flipped to make the triangulation intrinsic Delaunay.
    laplacian : (n, n) sparse float
        Its cotan Laplacian (positive semi-definite), of the surface (one sheet of the cover).
    mass : (n,) float
        Its lumped vertex areas, of the surface.
    """

    def __init__(self, n, faces, length, closed, n_flips):
        self.n, self.n_flips = n, n_flips
        m = len(faces)
        l0, l1, l2 = length[0::3], length[1::3], length[2::3]  # v0 -> v1, v1 -> v2, v2 -> v0
        # Each face laid out in the plane: v0 at the origin, v1 on the x axis.
        x2 = (l0 * l0 + l2 * l2 - l1 * l1) / (2.0 * l0)
        y2 = np.sqrt(np.maximum(l2 * l2 - x2 * x2, 0.0))
        ex = np.stack([l0, x2 - l0, -x2], axis=1)  # half-edge vectors in the face, (m, 3)
        ey = np.stack([np.zeros(m), y2, -y2], axis=1)
        area, w = _face_quantities(length)  # w: the half-cotan of each half-edge, 0 on a degenerate face
        tail, tip = faces, faces[:, [1, 2, 0]]
        self._faces, self._ex, self._ey, self._w = faces, ex, ey, w
        ii = np.concatenate([tail.ravel(), tip.ravel(), tail.ravel(), tip.ravel()])
        jj = np.concatenate([tip.ravel(), tail.ravel(), tail.ravel(), tip.ravel()])
        vals = np.concatenate([-w.ravel(), -w.ravel(), w.ravel(), w.ravel()])
        L = sp.csc_matrix((vals, (ii, jj)), shape=(n, n))
        mass = np.bincount(faces.ravel(), weights=np.repeat(area / 3.0, 3), minlength=n)
        short_time = float(np.mean(length)) ** 2  # t = h^2, h the mean (intrinsic) edge length
        shift = POISSON_SHIFT * (0.5 if closed else 1.0)  # one sheet is half the cover's Laplacian
        eye = sp.identity(n, format="csc")
        self._heat = SparseFactor(sp.diags(mass) + short_time * L)
        self._poisson = SparseFactor(L + shift * eye)
        sheets = 1.0 if closed else 2.0
        self.laplacian, self.mass = L / sheets, mass / sheets  # of the surface, one sheet

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Unshifted distance potentials of heat sources, one column each.

        Parameters
        ----------
        rhs : (n, k) float
            Initial heat at the vertices.

        Returns
        -------
        (n, k) float
        """
        u = self._heat.solve(rhs)
        div = np.zeros_like(u)
        _unit_gradient_divergence(u, self._faces, self._ex, self._ey, self._w, div)
        return self._poisson.solve(div)


def intrinsic_heat_operators(V: np.ndarray, F: np.ndarray) -> HeatOperators | None:
    """Build and factor the heat method of a mesh, or None where it does not apply (see the
    module docstring).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    HeatOperators or None
    """
    F = np.asarray(F, dtype=np.int64)
    if len(F) == 0 or np.bincount(F.ravel(), minlength=len(V)).min() == 0:
        return None  # a vertex on no face would make both systems singular
    V = np.asarray(V, dtype=float)
    faces, twin, closed = _cover(F, V)
    tail, tip = faces.ravel(), faces[:, [1, 2, 0]].ravel()
    length = np.linalg.norm(V[tip] - V[tail], axis=1)  # per half-edge (twins equal)
    # Mollification: every triangle inequality holds by at least delta.
    delta = MOLLIFY_FACTOR * float(np.mean(length))
    h = np.arange(len(length))
    nxt, prv = (h // 3) * 3 + (h + 1) % 3, (h // 3) * 3 + (h + 2) % 3
    eps = max(0.0, float(np.max(length[prv] - length - length[nxt] + delta)))
    length = length + eps
    n_flips = _flip_to_delaunay(faces, twin, length, DELAUNAY_TOLERANCE)
    if n_flips < 0:
        return None
    return HeatOperators(len(V), faces, length, closed, int(n_flips))


class BatchHeatSolver:
    """Heat-method distances from vertices, many at once (the robust heat method, see the
    module docstring), prefactored once.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Raises
    ------
    ValueError
        When the mesh is not one the construction covers (see the module docstring).
    """

    def __init__(self, V: np.ndarray, F: np.ndarray):
        ops = intrinsic_heat_operators(V, F)
        if ops is None:
            raise ValueError("the batched heat method does not apply to this mesh (see ltmg_core.heat)")
        self._ops = ops
        self.n = ops.n

    def from_vertices(self, sources) -> np.ndarray:
        """Distance fields, one per source vertex, zero at their source, (k, n) float."""
        sources = np.asarray(sources, dtype=np.int64).reshape(-1)
        rhs = np.zeros((self.n, len(sources)))
        rhs[sources, np.arange(len(sources))] = 1.0
        phi = self._ops.solve(rhs)
        return (phi - phi[sources, np.arange(len(sources))]).T

    def from_set(self, sources) -> np.ndarray:
        """Distance to the nearest of several source vertices, (n,) float: shifted so that it
        averages zero over them, as the heat method places one field from several sources."""
        sources = np.asarray(sources, dtype=np.int64).reshape(-1)
        rhs = np.zeros((self.n, 1))
        np.add.at(rhs[:, 0], sources, 1.0)
        phi = self._ops.solve(rhs)[:, 0]
        return phi - phi[sources].mean()


def batch_solver(V: np.ndarray, F: np.ndarray) -> BatchHeatSolver | None:
    """A :class:`BatchHeatSolver` of the mesh, or None where the construction does not apply."""
    try:
        return BatchHeatSolver(V, F)
    except ValueError:
        return None
