"""Small meshes whose geometry is known by hand."""

from __future__ import annotations

import numpy as np


def grid(n: int = 21, size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A flat n x n vertex grid in z = 0 spanning [0, size]^2, two triangles per cell."""
    xs = np.linspace(0.0, size, n)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(n * n)], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, F


def tetrahedron() -> tuple[np.ndarray, np.ndarray]:
    """Regular tetrahedron with unit edges."""
    V = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float) / np.sqrt(8.0)
    F = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    return V, F


def icosphere(subdivisions: int = 3, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Sphere by subdividing an icosahedron (642 vertices at 3 subdivisions)."""
    t = (1.0 + np.sqrt(5.0)) / 2.0
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                  [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(subdivisions):
        edges: dict = {}
        verts = list(V)
        newF = []
        for a, b, c in F:
            ab, bc, ca = (_midpoint(verts, edges, x, y) for x, y in ((a, b), (b, c), (c, a)))
            newF += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        V, F = np.array(verts), np.array(newF)
    return V * radius, F


def _midpoint(verts, edges, a, b):
    key = (min(a, b), max(a, b))
    if key not in edges:
        m = verts[a] + verts[b]
        verts.append(m / np.linalg.norm(m))
        edges[key] = len(verts) - 1
    return edges[key]


def capsule(radius: float = 1.0, length: float = 8.0, n_around: int = 24, n_along: int = 40,
            n_cap: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A cylinder of the given radius along z with hemispherical caps; tips at z = +-(length/2 + radius).

    Built as a surface of revolution: a profile curve (cap, side, cap) revolved around the z axis,
    with one vertex at each pole.
    """
    half = length / 2.0
    prof = []
    for k in range(1, n_cap + 1):  # bottom cap, from the pole up
        a = -np.pi / 2 + (np.pi / 2) * k / n_cap
        prof.append((radius * np.cos(a), -half + radius * np.sin(a)))
    for k in range(1, n_along):
        prof.append((radius, -half + length * k / n_along))
    for k in range(0, n_cap):
        a = (np.pi / 2) * k / n_cap
        prof.append((radius * np.cos(a), half + radius * np.sin(a)))
    rings = len(prof)
    th = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    V = [[0.0, 0.0, -half - radius]]
    for r, z in prof:
        V.extend([[r * np.cos(t), r * np.sin(t), z] for t in th])
    V.append([0.0, 0.0, half + radius])
    V = np.array(V)
    F = []
    top = len(V) - 1
    for j in range(n_around):
        F.append([0, 1 + (j + 1) % n_around, 1 + j])
    for i in range(rings - 1):
        base, nxt = 1 + i * n_around, 1 + (i + 1) * n_around
        for j in range(n_around):
            a, b = base + j, base + (j + 1) % n_around
            c, d = nxt + (j + 1) % n_around, nxt + j
            F.append([a, b, c])
            F.append([a, c, d])
    last = 1 + (rings - 1) * n_around
    for j in range(n_around):
        F.append([last + j, last + (j + 1) % n_around, top])
    return V, np.array(F)


def write_obj(path, V, F, quads=None) -> None:
    """Write an OBJ file (1-based faces; optional extra polygon faces)."""
    with open(path, "w") as fh:
        for v in V:
            fh.write(f"v {v[0]} {v[1]} {v[2]}\n")
        for f in F:
            fh.write("f " + " ".join(str(i + 1) for i in f) + "\n")
        for q in quads or []:
            fh.write("f " + " ".join(str(i + 1) for i in q) + "\n")


def write_off(path, V, F) -> None:
    """Write an OFF file."""
    with open(path, "w") as fh:
        fh.write(f"OFF\n{len(V)} {len(F)} 0\n")
        for v in V:
            fh.write(f"{v[0]} {v[1]} {v[2]}\n")
        for f in F:
            fh.write(f"{len(f)} " + " ".join(map(str, f)) + "\n")


def creature(subdivisions: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """A sphere with a head, a tail and four legs, mirror-symmetric across the plane y = 0.

    Intrinsic distances cannot tell its left (y > 0) from its right: only the surface's
    orientation can. The head is longer than the tail and the front legs than the back legs, so
    the mirror is the only symmetry.
    """
    V, F = icosphere(subdivisions)
    bumps = [((1.0, 0.0, 0.3), 1.3), ((-1.0, 0.0, 0.2), 0.7),
             ((0.5, 0.6, -0.6), 1.0), ((0.5, -0.6, -0.6), 1.0),
             ((-0.5, 0.6, -0.6), 0.8), ((-0.5, -0.6, -0.6), 0.8)]
    r = np.ones(len(V))
    for c, h in bumps:
        c = np.asarray(c) / np.linalg.norm(c)
        r += h * np.exp(-(1.0 - V @ c) / 0.03)
    return V * r[:, None], F


def bent(V: np.ndarray, angle: float = 0.5) -> np.ndarray:
    """A smooth non-rigid pose change: the body bends about the y axis, more towards the ends,
    then the whole is rotated (a rotation keeps left and right)."""
    x, y, z = V.T
    t = angle * np.tanh(x)
    W = np.stack([x * np.cos(t) - z * np.sin(t), y, x * np.sin(t) + z * np.cos(t)], axis=1)
    c, s = np.cos(2.0), np.sin(2.0)
    return W @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T


def mirror_ambiguous_plane(target) -> tuple:
    """A 2 x 2 grid centred at the origin with two nodes on the x axis (Euclidean distance fields):
    a point and its mirror image across the axis have the same distances to both nodes.

    Returns V, F, fields (2, n), coords (2,) of ``target`` and the orientation tuple
    (signature at ``target``, face gradient basis, face normals) for ``localize``.
    """
    from ltmg_core.localize import direction_signature
    from ltmg_core.mesh import face_normals
    from ltmg_core.orientation import face_gradient_basis

    V, F = grid(41, size=2.0)
    V = V - [1.0, 1.0, 0.0]
    nodes = np.array([np.argmin(np.linalg.norm(V - [-0.8, 0, 0], axis=1)),
                      np.argmin(np.linalg.norm(V - [0.8, 0, 0], axis=1))])
    fields = np.linalg.norm(V[None] - V[nodes][:, None], axis=2)
    G, N = face_gradient_basis(V, F), face_normals(V, F)
    face = int(np.argmin(np.linalg.norm(V[F].mean(axis=1) - target, axis=1)))
    sig = direction_signature(fields, F, np.array([face]), G, N)[0]
    return V, F, fields, np.linalg.norm(V[nodes] - target, axis=1), (sig, G, N)


def xyz_cells(p) -> str:
    """A point as the x,y,z cells of a landmark CSV row, exactly (repr of each float)."""
    return ",".join(repr(float(c)) for c in p)
