"""``ltmg evaluate``: accuracy and speed on mesh families with ground truth.

Two layouts are recognized (those of ``shared/data``), in a folder given or any folder below it:

* TOSCA-style: ``NAME.off`` meshes (or ``.obj``, ``.ply``, ``.stl``), ``corres/NAME.vts``
  (1-based vertex per line; line k of two files is the same point) and, where there is one,
  ``corres/NAME.sym.vts`` (the left-right swapped truth; without it flip-forgiven is strict).
  Cases: per class (the name without its trailing digits), the first shape listed in
  ``test_pairs.txt`` as source and its first two partners as targets; without that file, the
  class's first shape with a ``.vts`` file and the next two (names in natural order: 2 before 10).
* Pose families: meshes of any of those formats sharing one triangulation (the same vertices
  and faces after cleaning; truth: vertex i <-> i), in a folder of their own or several
  families mixed in one (grouped by triangulation). Cases: per family, the first pose (natural
  order) as source and the next two as targets; a mesh that shares its triangulation with no
  other has no truth and is left out, with a warning. They are transferred
  geometrically (``TargetSession``), as if their triangulations differed: ``ltmg transfer``
  would carry their landmarks exactly (:mod:`ltmg_core.shared_mesh`), which measures nothing. There is no mirror
  truth in these files; it is derived from the family's most symmetric pose (its reflection
  plane fitted by iterative closest points; the residual is reported).

Landmarks: farthest-point sampling (heat-method geodesics) among the source vertices that have
ground truth, starting from the first one. Errors are exact geodesic distances (pygeodesic, MMP)
on the target from the true point to the transferred point, divided by sqrt(area): strict
(against the truth) and flip-forgiven (the smaller of the errors against truth and mirror truth).
"""

from __future__ import annotations

import glob
import json
import logging
import os
import re
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .confidence import REVIEW_SHARE, review_count
from .errors import LtmgError
from .family import reroute
from .geodesics import GeodesicSolver, sqrt_area
from .mesh import MESH_EXTENSIONS, non_manifold_edges, read_mesh
from .params import Params
from .prepare import prepare_mesh
from .shared_mesh import same_triangulation
from .surface import SurfacePoint
from .transfer import Landmark, TargetSession, plan_landmark

log = logging.getLogger(__name__)

THRESHOLDS = (0.025, 0.05, 0.10)


@dataclass
class Case:
    """One source and its targets, with how to find the truth."""

    set_name: str
    source: str
    targets: list[str]
    kind: str  # "tosca" or "poses"
    mirror: np.ndarray | None = None  # poses: vertex -> mirror vertex
    mirror_residual: float = float("nan")


def natural_key(name: str) -> list:
    """Sort key that orders the digits in a name by their value (``pose2`` before ``pose10``)."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def _shape_class(name: str) -> str:
    """A TOSCA-style shape's class: its name (without a mesh extension) less the trailing digits."""
    stem, ext = os.path.splitext(name)
    return (stem if ext.lower() in MESH_EXTENSIONS else name).rstrip("0123456789")


def _shape_path(root: str, name: str) -> str | None:
    """The mesh file of TOSCA-style shape ``name`` (``.off`` first; a name may carry its
    extension), or None."""
    if os.path.splitext(name)[1].lower() in MESH_EXTENSIONS:
        path = os.path.join(root, name)
        return path if os.path.isfile(path) else None
    for ext in (".off", *(e for e in MESH_EXTENSIONS if e != ".off")):
        path = os.path.join(root, name + ext)
        if os.path.isfile(path):
            return path
    return None


def _is_tosca_style(root: str) -> bool:
    return os.path.isfile(os.path.join(root, "test_pairs.txt")) or bool(
        glob.glob(os.path.join(root, "corres", "*.vts")))


def tosca_cases(root: str) -> list[Case]:
    """Cases of a TOSCA-style folder (see the module docstring)."""
    pairs_file = os.path.join(root, "test_pairs.txt")
    if os.path.isfile(pairs_file):
        with open(pairs_file) as fh:
            pairs = [ln.split()[:2] for ln in fh.read().splitlines() if len(ln.split()) >= 2]
    else:
        names = sorted({os.path.basename(p)[: -len(".vts")] for p in glob.glob(os.path.join(root, "corres", "*.vts"))
                        if not p.endswith(".sym.vts")}, key=natural_key)
        names = [n for n in names if _shape_path(root, n) is not None]
        pairs = []
        for cls in dict.fromkeys(_shape_class(n) for n in names):
            members = [n for n in names if _shape_class(n) == cls]
            pairs += [(members[0], b) for b in members[1:3]]
    cases: dict[str, Case] = {}
    seen_class: set[str] = set()
    for a, b in pairs:
        cls = _shape_class(a)
        if cls in seen_class and a not in cases:
            continue
        source, target = _shape_path(root, a), _shape_path(root, b)
        if source is None or target is None:
            log.warning("%s: no mesh file for %s: pair left out", root, a if source is None else b)
            continue
        seen_class.add(cls)
        case = cases.setdefault(a, Case(os.path.basename(os.path.normpath(root)), source, [], "tosca"))
        if len(case.targets) < 2:
            case.targets.append(target)
    return list(cases.values())


def mesh_files(folder: str) -> list[str]:
    """The mesh files directly in ``folder`` (the formats ``read_mesh`` reads), in natural order."""
    names = [n for n in os.listdir(folder)
             if os.path.splitext(n)[1].lower() in MESH_EXTENSIONS and os.path.isfile(os.path.join(folder, n))]
    return [os.path.join(folder, n) for n in sorted(names, key=natural_key)]


def pose_families(folder: str) -> list[tuple[list[str], list[np.ndarray]]]:
    """The meshes directly in ``folder`` grouped by triangulation: (paths, vertex arrays) of each
    group of two or more, in the order of their first mesh. A mesh alone with its triangulation
    (or unreadable) has no truth and is left out, with a warning."""
    groups: list[tuple[np.ndarray, list[str], list[np.ndarray]]] = []
    for path in mesh_files(folder):
        try:
            V, F, _ = read_mesh(path)
        except LtmgError as exc:
            log.warning("%s: left out (%s)", path, exc)
            continue
        for faces, paths, vertices in groups:
            if same_triangulation(vertices[0], faces, V, F):
                paths.append(path)
                vertices.append(V)
                break
        else:
            groups.append((F, [path], [V]))
    families = []
    for _, paths, vertices in groups:
        if len(paths) < 2:
            log.warning("%s: no other mesh in its folder has its triangulation (no ground truth): left out",
                        paths[0])
        else:
            families.append((paths, vertices))
    return families


def _family_cases(folder: str) -> list[Case]:
    families = pose_families(folder)
    name = os.path.basename(os.path.normpath(folder))
    cases = []
    for paths, vertices in families:
        mirror, residual = family_mirror(vertices)
        set_name = name if len(families) == 1 else f"{name}/{os.path.splitext(os.path.basename(paths[0]))[0]}"
        cases.append(Case(set_name, paths[0], paths[1:3], "poses", mirror, residual))
    return cases


def _subfolders(root: str) -> list[str]:
    return [os.path.join(root, d) for d in sorted(os.listdir(root), key=natural_key)
            if d != "corres" and os.path.isdir(os.path.join(root, d))]


def find_cases(root: str) -> list[Case]:
    """Cases of a data folder and of every folder below it, TOSCA-style or pose families (none
    found: an empty list)."""
    if _is_tosca_style(root):
        return tosca_cases(root)
    cases = _family_cases(root)
    for sub in _subfolders(root):
        cases.extend(find_cases(sub))
    return cases


def detect_cases(root: str) -> list[Case]:
    """Cases of a data folder of either layout (or of a folder holding both), as :func:`find_cases`.

    Raises
    ------
    LtmgError
        When there are none.
    """
    cases = find_cases(root)
    if not cases:
        raise LtmgError(f"{root}: no data with ground truth found (a TOSCA-style folder with corres/NAME.vts, "
                        f"or two or more meshes sharing one triangulation: {', '.join(MESH_EXTENSIONS)})")
    return cases


def _fit_reflection(X: np.ndarray, X_all: np.ndarray, tree: cKDTree, n: np.ndarray, d: float,
                    iterations: int) -> tuple[np.ndarray, float]:
    """Iterative closest points for a reflection plane {x : x . n = d}: each point of ``X`` paired
    with the vertex (of ``X_all``, in ``tree``) nearest to its reflection, the plane fitted to the
    pairs, until the pairs stay the same."""
    previous = None
    for _ in range(iterations):
        R = X - 2.0 * ((X @ n) - d)[:, None] * n[None, :]
        # The queries are most of the time (reflected points off the surface search long).
        _, idx = tree.query(R, workers=-1)
        if previous is not None and np.array_equal(idx, previous):
            break  # the same partners give the same plane again: a fixed point
        previous = idx
        diff = X - X_all[idx]
        ok = np.linalg.norm(diff, axis=1) > 1e-12
        if ok.sum() < 10:
            break
        n2 = np.linalg.svd(diff[ok], full_matrices=False)[2][0]
        n = n2 if n2 @ n >= 0 else -n2
        d = float(np.median((0.5 * (X + X_all[idx]))[ok] @ n))
    return n, d


def reflection_map(V: np.ndarray, iterations: int = 40, fit_vertices: int = 10000) -> tuple[np.ndarray, float]:
    """Vertex -> nearest vertex of the mirror image, for the best-fitting reflection plane.

    From each of six starting planes (the principal axes of all the vertices, among which is the
    normal of an exactly symmetric shape, and the coordinate axes), the plane is fitted by
    iterative closest points; on a mesh of more than ``fit_vertices`` vertices, on that many of
    them (a fixed random subset, each paired with its nearest vertex among all: on a 134k-vertex
    pose the fit on every vertex took minutes, the partners of a few changing at each step).

    Returns
    -------
    mirror : (n,) int
    residual : float
        Median distance between reflected vertices and their partners, relative to the bounding
        box diagonal.
    """
    c = V.mean(axis=0)
    X = V - c
    tree = cKDTree(X)
    subset = None
    if len(V) > fit_vertices:
        subset = X[np.sort(np.random.default_rng(0).choice(len(V), fit_vertices, replace=False))]
    _, _, W = np.linalg.svd(X, full_matrices=False)  # a symmetric shape's normal is one of its axes
    best = None
    for normal in [*W, *np.eye(3)]:
        n, d = normal / np.linalg.norm(normal), 0.0
        n, d = _fit_reflection(X if subset is None else subset, X, tree, n, d, iterations)
        R = X - 2.0 * ((X @ n) - d)[:, None] * n[None, :]
        dist, idx = tree.query(R, workers=-1)
        med = float(np.median(dist))
        if best is None or med < best[0]:
            best = (med, idx)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    return best[1], best[0] / diag


def family_mirror(poses: list[str] | list[np.ndarray], screen_vertices: int = 1000,
                  finalists: int = 3) -> tuple[np.ndarray, float]:
    """Mirror truth of a pose family from its most symmetric pose (``poses``: its mesh files,
    or their vertex arrays).

    Every pose is first screened on a fixed random subset of ``screen_vertices`` vertices, and
    only the ``finalists`` most symmetric by that screen get the full search (3-9 s per pose of
    the Sumner families). On the Sumner cat, horse and lion families the screen's best pose is
    the full search's best too, and the mirror maps are the same to the vertex; with the
    search's stop at a fixed point and its parallel queries, their three cases are found in 58 s
    instead of 152 s.
    """
    vertices = [read_mesh(p)[0] if isinstance(p, (str, os.PathLike)) else np.asarray(p) for p in poses]
    if len(poses) > finalists:
        screened = []
        for V in vertices:
            subset = np.random.default_rng(0).choice(len(V), min(screen_vertices, len(V)), replace=False)
            screened.append(reflection_map(V[subset])[1])
        vertices = [vertices[i] for i in np.argsort(screened, kind="stable")[:finalists]]
    best = None
    for V in vertices:
        m, r = reflection_map(V)
        if best is None or r < best[1]:
            best = (m, r)
    return best


class ExactDistances:
    """Exact (MMP) geodesic distances on one mesh through pygeodesic.

    A distance to a surface point is measured on the part of the mesh that can hold its shortest
    path: a path of length d from a vertex stays within the Euclidean ball of radius d around
    it, so on the faces that come that near (a corner within d plus the longest edge) the exact
    distance is the same, whenever it is at most d. The ball is first twice the straight line
    (at least four mean edges) and is grown to the distance found there when that is longer; on
    a 134k-vertex target a distance then takes milliseconds instead of seconds (the whole
    mesh's MMP structure was built for every answer inside a triangle). An answer at a vertex is
    measured the same way (on a 5k-vertex TOSCA cat, 16 ms for a near pair against 110 ms on the
    whole mesh, whose search did not stop at the answer). The same distances as on the whole mesh
    to 1e-12 (tests).
    """

    def __init__(self, V: np.ndarray, F: np.ndarray):
        import pygeodesic.geodesic as geodesic

        self._geodesic = geodesic
        self.V, self.F = np.asarray(V, dtype=float), np.asarray(F, dtype=np.int32)
        self._mesh_algo = None  # for answers at a vertex when the ball holds the whole mesh, made once
        edges = np.linalg.norm(self.V[self.F] - self.V[np.roll(self.F, 1, axis=1)], axis=2)
        self._mean_edge, self._longest_edge = float(edges.mean()), float(edges.max())

    def to_point(self, vertex: int, face: int, bary, cap: float = np.inf) -> float:
        """Geodesic distance from a vertex to a surface point (face, barycentric coordinates).

        With ``cap``, a distance beyond it is not measured exactly: the value returned is then
        some length above ``cap`` (at most the distance within the part of the mesh searched,
        possibly inf).
        """
        b, corners = self._point(face, bary)
        source = self.V[int(vertex)]
        straight = float(np.linalg.norm(b @ self.V[corners] - source))
        if straight > cap:
            return np.inf  # the geodesic is at least the straight line
        near = np.linalg.norm(self.V - source, axis=1)
        radius = min(max(2.0 * straight, 4.0 * self._mean_edge), cap)
        while True:
            kept = np.any(near[self.F] <= radius + self._longest_edge, axis=1)
            if kept.all():
                return self._on_whole_mesh(int(vertex), int(face), b, cap)
            d = self._on_faces(np.flatnonzero(kept), int(vertex), int(face), b)
            if d <= radius or radius >= cap:
                return d  # exact, or beyond the cap
            # d bounds the distance from above: within a ball of that radius it is found.
            radius = min(d if np.isfinite(d) else 2.0 * radius, cap)

    def from_vertices_to_point(self, vertices, face: int, bary) -> np.ndarray:
        """Exact geodesic distance from each vertex to one surface point, (k,) float.

        The point is made a vertex of a copy of the mesh (its triangle split in three, or the
        triangles of its edge in two) and MMP measures the distance to it. Unfolding the point's
        triangle from exact corner distances, as done before, depended on the triangle for points on
        edges (measured: 0.050 and 0.062 from the two triangles of one edge, 0.053 exact).
        """
        return np.array([self.to_point(v, face, bary) for v in vertices])

    def _point(self, face: int, bary) -> tuple[np.ndarray, np.ndarray]:
        """Barycentric coordinates cleaned (tiny ones made 0), and the face's corners."""
        b = np.clip(np.asarray(bary, dtype=float), 0.0, None)
        b = b / b.sum()
        b = np.where(b < 1e-6, 0.0, b)
        b = b / b.sum()
        return b, self.F[int(face)]

    def _with_point(self, verts: np.ndarray, tris: np.ndarray, face: int, b: np.ndarray):
        """(verts, tris) with the point of barycentric coordinates ``b`` on face ``face`` made a vertex:
        (V2, F2, its index); a point at a corner is that vertex."""
        n, corners = len(verts), tris[face]
        inside = np.flatnonzero(b > 0)
        if len(inside) == 1:
            return verts, np.ascontiguousarray(tris, dtype=np.int32), int(corners[inside[0]])
        V2 = np.vstack([verts, b @ verts[corners]])
        if len(inside) == 3:
            a, c, d = corners
            F2 = np.vstack([np.delete(tris, face, axis=0), [[a, c, n], [c, d, n], [d, a, n]]])
        else:
            i, j = corners[inside]
            on_edge = np.any(tris == i, axis=1) & np.any(tris == j, axis=1)
            halves = []
            for f in tris[on_edge]:  # (i, j, k) -> (i, n, k) and (n, j, k): orientation kept
                halves += [np.where(f == j, n, f), np.where(f == i, n, f)]
            F2 = np.vstack([tris[~on_edge], *halves])
        return V2, np.ascontiguousarray(F2, dtype=np.int32), n

    def _distance(self, algo, source: int, target: int, cap: float = np.inf) -> float:
        limit = {"max_distance": float(cap)} if np.isfinite(cap) else {}
        d, _ = algo.geodesicDistances(np.array([source], dtype=np.int32), np.array([target], dtype=np.int32),
                                      **limit)
        d = float(d[0])
        return d if d < 1e90 else np.inf  # not reached (another part of the mesh)

    def _on_whole_mesh(self, vertex: int, face: int, b: np.ndarray, cap: float = np.inf) -> float:
        V2, F2, target = self._with_point(self.V, self.F, face, b)
        if target < len(self.V):  # the point is a vertex: the mesh as it is, its structure made once
            if self._mesh_algo is None:
                self._mesh_algo = self._geodesic.PyGeodesicAlgorithmExact(self.V, self.F)
            algo = self._mesh_algo
        else:
            algo = self._geodesic.PyGeodesicAlgorithmExact(V2, F2)
        return self._distance(algo, vertex, target, cap)

    def _on_faces(self, faces: np.ndarray, vertex: int, face: int, b: np.ndarray) -> float:
        """The distance measured on the given faces alone (they hold ``face``)."""
        used, F_local = np.unique(self.F[faces], return_inverse=True)
        F_local = F_local.reshape(-1, 3)
        V2, F2, target = self._with_point(self.V[used], F_local, int(np.searchsorted(faces, face)), b)
        algo = self._geodesic.PyGeodesicAlgorithmExact(V2, F2)
        return self._distance(algo, int(np.searchsorted(used, vertex)), target)


class _HeatDistances:
    """The heat method's distances (``GeodesicSolver``) where MMP cannot run, as ``ExactDistances``."""

    def __init__(self, V: np.ndarray, F: np.ndarray):
        self._solver = GeodesicSolver(V, F)
        self._last = None

    def to_point(self, vertex: int, face: int, bary, cap: float = np.inf) -> float:
        key = (int(face), tuple(np.asarray(bary, dtype=float)))
        if self._last is None or self._last[0] != key:  # the truth and the mirror share one solve
            self._last = (key, self._solver.from_point(face, bary))
        return float(self._last[1][int(vertex)])


def fps_landmarks(solver: GeodesicSolver, candidates: np.ndarray, k: int) -> np.ndarray:
    """k vertices spread by geodesic farthest-point sampling among ``candidates``."""
    candidates = np.asarray(candidates)
    chosen = [int(candidates[0])]
    dmin = solver.from_vertex(chosen[0])
    for _ in range(1, min(k, len(candidates))):
        nxt = int(candidates[np.argmax(dmin[candidates])])
        chosen.append(nxt)
        dmin = np.minimum(dmin, solver.from_vertex(nxt))
    return np.array(chosen, dtype=np.int64)


def _source_truth_ids(case: Case, n_s: int) -> np.ndarray:
    """Row k of the ground truth: the source vertex it is about."""
    if case.kind == "tosca":
        root, name = os.path.split(case.source)
        return np.loadtxt(os.path.join(root, "corres", os.path.splitext(name)[0] + ".vts"), dtype=np.int64) - 1
    return np.arange(n_s)


def target_truth(case: Case, target_path: str, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Target vertices (truth, mirror truth or None) of the ground-truth rows ``rows``."""
    if case.kind == "tosca":
        root, name = os.path.split(target_path)
        stem = os.path.join(root, "corres", os.path.splitext(name)[0])
        vt = np.loadtxt(stem + ".vts", dtype=np.int64) - 1
        if not os.path.isfile(stem + ".sym.vts"):
            return vt[rows], None
        st = np.loadtxt(stem + ".sym.vts", dtype=np.int64) - 1
        return vt[rows], st[rows]
    return rows, (case.mirror[rows] if case.mirror is not None else None)


def case_landmarks(case: Case, Vs: np.ndarray, Fs: np.ndarray, n: int,
                   solver: GeodesicSolver | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The evaluation's landmarks of a case: ``n`` source vertices spread by farthest-point
    sampling among those with ground truth, and their ground-truth rows.

    ``solver`` must be a solver of (Vs, Fs) itself (not of a proxy); one is built when omitted.
    """
    first: dict[int, int] = {}
    for k, v in enumerate(_source_truth_ids(case, len(Vs))):
        first.setdefault(int(v), k)
    solver = solver if solver is not None else GeodesicSolver(Vs, Fs)
    vertices = fps_landmarks(solver, np.array(sorted(first)), n)
    return vertices, np.array([first[int(v)] for v in vertices], dtype=np.int64)


def landmark_errors(Vt: np.ndarray, Ft: np.ndarray, points, truth: np.ndarray,
                    mirror: np.ndarray | None, name: str = "the target") -> tuple[np.ndarray, np.ndarray]:
    """Strict and flip-forgiven exact geodesic errors / sqrt(area) of (face, bary) points
    (None for a landmark that failed: error inf).

    On a target with non-manifold edges the errors are the heat method's, with a warning: MMP
    (pygeodesic) crashes the process there (measured: a remeshed humanoid with two edges of three
    faces, a segmentation fault before the first distance).
    """
    bad = non_manifold_edges(Ft)
    if bad:
        log.warning("%s: %d edges are shared by three or more faces: its errors are measured with the heat "
                    "method, not exactly", name, bad)
        exact = _HeatDistances(Vt, Ft)
    else:
        exact = ExactDistances(Vt, Ft)
    scale = sqrt_area(Vt, Ft)
    strict, forgiven = [], []
    for k, p in enumerate(points):
        if p is None:
            strict.append(np.inf)
            forgiven.append(np.inf)
            continue
        d = exact.to_point(int(truth[k]), *p)
        # The mirror truth only matters where it is nearer: measured up to the strict error.
        d_mirror = exact.to_point(int(mirror[k]), *p, cap=d) if mirror is not None else np.inf
        strict.append(d / scale)
        forgiven.append(min(d, d_mirror) / scale)
    return np.array(strict), np.array(forgiven)


def summarize(errors: np.ndarray) -> dict:
    """Shares within the thresholds, mean and max of an error array (nan/inf count as failures)."""
    e = np.asarray(errors, dtype=float)
    finite = np.where(np.isfinite(e), e, np.inf)
    out = {f"within_{t}": float(np.mean(finite <= t)) for t in THRESHOLDS}
    capped = np.where(np.isfinite(e), e, 1.0)
    out["mean"] = float(np.mean(capped)) if len(e) else float("nan")
    out["max"] = float(np.max(capped)) if len(e) else float("nan")
    out["n"] = len(e)
    out["failed"] = int(np.count_nonzero(~np.isfinite(e)))
    return out


@dataclass
class TargetEvaluation:
    """Errors and timings of one source-target pair."""

    set_name: str
    source: str
    target: str
    strict: np.ndarray
    forgiven: np.ndarray
    confidence: np.ndarray
    labels: list[str]
    source_vertices: np.ndarray
    diagnostics: list[dict]
    timings: dict = field(default_factory=dict)


def evaluate_case(case: Case, params: Params, n_landmarks: int = 100, report=None) -> list[TargetEvaluation]:
    """Transfer FPS landmarks of one case and measure them (see the module docstring)."""
    Vs, Fs, _ = read_mesh(case.source)
    t0 = time.perf_counter()
    source = prepare_mesh(Vs, Fs, params, os.path.basename(case.source))
    t_source = time.perf_counter() - t0
    lm_vertices, rows = case_landmarks(case, Vs, Fs, n_landmarks, source.solver if source.proxy is None else None)
    landmarks = [Landmark(f"L{j + 1}", SurfacePoint.at_vertex(Vs, Fs, v)) for j, v in enumerate(lm_vertices)]
    t2 = time.perf_counter()
    plans = [plan_landmark(source, lm, params) for lm in landmarks]
    t_plan = time.perf_counter() - t2
    done = []
    for target_path in case.targets:
        t_load = time.perf_counter()
        Vt, Ft, _ = read_mesh(target_path)
        t1 = time.perf_counter()
        target = prepare_mesh(Vt, Ft, params, os.path.basename(target_path))
        t3 = time.perf_counter()
        session = TargetSession(source, target, params)
        results = session.transfer_many(plans)
        t4 = time.perf_counter()
        timings = {"load": t1 - t_load, **target.timings, **session.timings, "plan_source": t_plan,
                   "prepare_source": t_source, "transfer": t4 - t3, "total": (t1 - t_load) + (t3 - t1) + (t4 - t3)}
        done.append((target_path, (Vt, Ft), target, results,
                     session.map_distortion if target.n_features else float("nan"), timings))
    # As `ltmg transfer` does: far poses through milder ones, second opinions (ltmg_core.family).
    direct = [d[4] for d in done]
    if len(done) > 1:
        t5 = time.perf_counter()
        routes = reroute([d[3] for d in done], direct, lambda i: done[i][2], params)
        # Shared out among the targets that took other answers (each leg is one of theirs).
        route_seconds = (time.perf_counter() - t5) / max(1, sum(bool(r.opinions) for r, _ in routes))
        for i, (route, answers) in enumerate(routes):
            if route.opinions:
                path, mesh, target, _, dist, timings = done[i]
                timings = {**timings, "route": route_seconds, "total": timings["total"] + route_seconds}
                done[i] = (path, mesh, target, answers, dist, timings)
    out = []
    for target_path, (Vt, Ft), _, results, _, timings in done:
        truth, mirror = target_truth(case, target_path, rows)
        points = [None if r.point is None else (r.point.face, r.point.bary) for r in results]
        strict, forgiven = landmark_errors(Vt, Ft, points, truth, mirror, os.path.basename(target_path))
        conf = np.array([r.confidence if r.point is not None else 0.0 for r in results])
        ev = TargetEvaluation(case.set_name, case.source, target_path, strict, forgiven, conf,
                              [r.label for r in results], lm_vertices, [r.diagnostics for r in results], timings)
        out.append(ev)
        if report is not None:
            report(ev)
    return out


def confidence_quality(errors: np.ndarray, confidence: np.ndarray, bad: float = 0.05,
                       review_share: float = REVIEW_SHARE) -> dict:
    """How well the confidence predicts the real error (issue 4's measures).

    Parameters
    ----------
    errors : (n,) float
        Strict errors (a flip is an error); inf for a failed landmark.
    confidence : (n,) float
    bad : float
        Errors above this count as wrong.
    review_share : float
        The least confident share a user would review.

    Returns
    -------
    dict
        ``spearman``: rank correlation of (1 - confidence) with the error; ``caught``: share of the
        wrong landmarks among the ``review_share`` least confident; ``wrong``: how many are wrong.
    """
    from scipy.stats import spearmanr

    errors = np.where(np.isfinite(errors), errors, 1e9)
    wrong = errors > bad
    n_review = review_count(len(errors), review_share)
    least = np.argsort(confidence, kind="stable")[:n_review]
    caught = float(wrong[least].sum() / wrong.sum()) if wrong.any() else float("nan")
    rho = float(spearmanr(1.0 - confidence, errors).statistic) if len(errors) > 2 else float("nan")
    return {"spearman": rho, "caught": caught, "wrong": int(wrong.sum()), "reviewed": n_review}


def summary_json(evals: list[TargetEvaluation], params: Params, extra: dict | None = None) -> dict:
    """The JSON summary written by ``ltmg evaluate``."""
    per_target = []
    for ev in evals:
        per_target.append({
            "set": ev.set_name, "source": ev.source, "target": ev.target,
            "strict": summarize(ev.strict), "flip_forgiven": summarize(ev.forgiven),
            "seconds": {k: round(float(v), 4) for k, v in ev.timings.items()},
        })
    sets = {}
    for name in sorted({ev.set_name for ev in evals}):
        sel = [ev for ev in evals if ev.set_name == name]
        sets[name] = {
            "strict": summarize(np.concatenate([e.strict for e in sel])),
            "flip_forgiven": summarize(np.concatenate([e.forgiven for e in sel])),
            "seconds_per_target": float(np.mean([e.timings["total"] for e in sel])),
            "confidence": confidence_quality(np.concatenate([e.strict for e in sel]),
                                             np.concatenate([e.confidence for e in sel])),
        }
    allv = evals
    total = {
        "strict": summarize(np.concatenate([e.strict for e in allv])) if allv else {},
        "flip_forgiven": summarize(np.concatenate([e.forgiven for e in allv])) if allv else {},
        "seconds_per_target": float(np.mean([e.timings["total"] for e in allv])) if allv else float("nan"),
        "confidence": confidence_quality(np.concatenate([e.strict for e in allv]),
                                         np.concatenate([e.confidence for e in allv])) if allv else {},
    }
    out = {"params": params.to_dict(), "sets": sets, "total": total, "targets": per_target}
    if extra:
        out.update(extra)
    return out


LANDMARK_COLUMNS = ("set", "source", "target", "label", "source_vertex", "strict", "flip_forgiven", "confidence")


def write_landmark_rows(evals: list[TargetEvaluation], path: str) -> None:
    """One CSV row per landmark and target: its errors, confidence and diagnostics (the measures
    of doubt :func:`ltmg_core.confidence.confidence_of` adds up, raw, and a few others), for
    studying which answers the confidence flags. A failed landmark's errors are ``inf``."""
    import csv

    terms = sorted({k for ev in evals for d in ev.diagnostics for k, v in d.items() if isinstance(v, float)})
    with open(path, "w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow([*LANDMARK_COLUMNS, *terms])
        for ev in evals:
            for j, diag in enumerate(ev.diagnostics):
                out.writerow([ev.set_name, os.path.basename(ev.source), os.path.basename(ev.target), ev.labels[j],
                              int(ev.source_vertices[j]), f"{ev.strict[j]:.6g}", f"{ev.forgiven[j]:.6g}",
                              f"{ev.confidence[j]:.6g}", *(f"{diag[k]:.6g}" if k in diag else "" for k in terms)])


def plot_curves(evals: list[TargetEvaluation], path: str, title: str = "") -> None:
    """Cumulative error curves (error on x, % of landmarks on y), as the paper's Fig. 12."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5), dpi=120)
    xs = np.linspace(0, 0.25, 251)
    names = sorted({ev.set_name for ev in evals})
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, name in enumerate(names):
        sel = [ev for ev in evals if ev.set_name == name]
        for kind, style in (("strict", "-"), ("forgiven", "--")):
            e = np.concatenate([getattr(ev, kind) for ev in sel])
            ys = [100.0 * np.mean(e <= x) for x in xs]
            ax.plot(xs, ys, style, color=colors[i % len(colors)],
                    label=f"{name} ({'strict' if kind == 'strict' else 'flip-forgiven'})")
    ax.set_xlabel("geodesic error / sqrt(area)")
    ax.set_ylabel("% of landmarks")
    ax.set_xlim(0, 0.25)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def add_evaluate_parser(sub) -> None:
    e = sub.add_parser("evaluate", help="measure accuracy and speed on meshes with ground truth")
    e.add_argument("data", nargs="+", help="data folders (TOSCA-style or pose families)")
    e.add_argument("-o", "--output", default="evaluation", help="folder for summary.json, landmarks.csv and curves.png")
    e.add_argument("--landmarks", type=int, default=100, help="landmarks per source (default 100)")
    e.add_argument("--method", choices=("refined", "paper"), default="refined")
    e.add_argument("--dense", action="store_true", help="with --method paper: the full graph as minimal graph")
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=cmd_evaluate)


def cmd_evaluate(args) -> int:
    import sys

    params = Params.paper(dense=args.dense) if args.method == "paper" else Params()
    cases = []
    for root in args.data:
        if not os.path.isdir(root):
            raise LtmgError(f"{root}: not a folder")
        cases.extend(detect_cases(root))
    os.makedirs(args.output, exist_ok=True)
    evals: list[TargetEvaluation] = []

    def report(ev: TargetEvaluation):
        if not args.quiet:
            s, f = summarize(ev.strict), summarize(ev.forgiven)
            print(
                f"{ev.set_name:10s} {os.path.basename(ev.source)} -> {os.path.basename(ev.target)}: "
                f"strict <0.05 {s['within_0.05']:.1%} <0.10 {s['within_0.1']:.1%} mean {s['mean']:.4f} "
                f"max {s['max']:.3f} | flip-forgiven <0.05 {f['within_0.05']:.1%} | "
                f"{ev.timings['total']:.2f} s",
                file=sys.stderr, flush=True,
            )

    for case in cases:
        evals.extend(evaluate_case(case, params, args.landmarks, report))
    mirrors = {c.set_name: c.mirror_residual for c in cases if c.kind == "poses"}
    summary = summary_json(evals, params, {"mirror_truth_residual": mirrors, "landmarks": args.landmarks})
    with open(os.path.join(args.output, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    write_landmark_rows(evals, os.path.join(args.output, "landmarks.csv"))
    plot_curves(evals, os.path.join(args.output, "curves.png"), f"ltmg ({args.method})")
    if not args.quiet:
        for name, s in summary["sets"].items():
            print(f"{name:10s} strict <0.05 {s['strict']['within_0.05']:.1%} | flip-forgiven <0.05 "
                  f"{s['flip_forgiven']['within_0.05']:.1%} | {s['seconds_per_target']:.2f} s/target",
                  file=sys.stderr)
        t = summary["total"]
        c = t["confidence"]
        caught = (f"{c['caught']:.0%} of the {c['wrong']} errors > 0.05 among the {c['reviewed']} least confident"
                  if c["wrong"] else "no error > 0.05")
        print(f"TOTAL      strict <0.05 {t['strict']['within_0.05']:.1%} | flip-forgiven <0.05 "
              f"{t['flip_forgiven']['within_0.05']:.1%} | confidence: rank corr {c['spearman']:.2f}, {caught} "
              f"-> {args.output}/summary.json", file=sys.stderr)
    return 0
