"""Accuracy when the targets are not clean: noise, holes, parts that touch, coarser meshes, other
units and poses in space, other proportions, a part missing, and all of a scan's at once (dense,
noisy, with holes).

The cases of ``ltmg evaluate`` on TOSCA-5k (each class's first shape to its first two partners,
100 farthest-point-sampled landmarks with ground truth). Each target is perturbed, the landmarks
are transferred to the perturbed mesh, and each answer is carried back to the clean target (its
closest point, after undoing the rigid motion and scale) where the exact geodesic error to the
truth is measured, divided by sqrt(area), strict (a left-right flip is an error). A stretched
target (other proportions, not a near-isometry of the source) is measured on itself: it keeps the
clean target's triangulation, so the truth is the same vertices. A target with a part missing is
measured on the landmarks whose place it still has.

    python benchmarks/bench_robustness.py [DATA] [--landmarks 100] [--only NAME ...]

DATA defaults to ``../shared/data/tosca-5k``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy.spatial import cKDTree

from ltmg_core import Landmark, Params, SurfacePoint, clean_mesh, prepare_mesh, read_mesh
from ltmg_core.evaluate import case_landmarks, landmark_errors, summarize, target_truth, tosca_cases
from ltmg_core.geodesics import GeodesicSolver, sqrt_area
from ltmg_core.mesh import subdivide_midpoint, vertex_normals
from ltmg_core.proxy import simplify
from ltmg_core.surface import ClosestPointFinder
from ltmg_core.threads import one_blas_thread
from ltmg_core.transfer import TargetSession, plan_landmark

MISSING_RADIUS = 0.2
HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_DATA = os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data", "tosca-5k"))


def noise(V, F, rng, sigma=0.005):
    """Every vertex moved along its normal by Gaussian noise of sigma sqrt(area)."""
    step = sigma * sqrt_area(V, F) * rng.standard_normal(len(V))
    return V + vertex_normals(V, F) * step[:, None], F


def holes(V, F, rng, count=5, radius=0.04):
    """Disks of ``radius`` sqrt(area) around random vertices cut out (3-5% of the faces)."""
    centroids = V[F].mean(axis=1)
    cut = np.zeros(len(F), dtype=bool)
    for c in rng.choice(len(V), count, replace=False):
        cut |= np.linalg.norm(centroids - V[c], axis=1) < radius * sqrt_area(V, F)
    return V, F[~cut]


def contact(V, F, rng, gap=0.02, apart=0.2):
    """Parts that touch: vertices closer than ``gap`` sqrt(area) in space but more than ``apart``
    along the surface are welded into one (a capture with self-contact, fused by the scanner)."""
    scale = sqrt_area(V, F)
    pairs = cKDTree(V).query_pairs(gap * scale, output_type="ndarray")
    solver = GeodesicSolver(V, F)
    into = np.arange(len(V))
    for a in np.unique(pairs[:, 0]) if len(pairs) else []:
        d = solver.from_vertex(int(a))
        for b in pairs[pairs[:, 0] == a, 1]:
            if d[b] > apart * scale and into[b] == b:
                into[b] = into[a]
    G = into[F]
    keep = (G[:, 0] != G[:, 1]) & (G[:, 1] != G[:, 2]) & (G[:, 0] != G[:, 2])
    return V, G[keep]


def coarser(V, F, rng, vertices=2000):
    """Simplified to 2000 vertices (the source keeps its 5000)."""
    return simplify(V, F, vertices)


def moved(V, F, rng, factor=1000.0):
    """Rotated, moved and scaled by 1000 (other units)."""
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    Q *= np.sign(np.linalg.det(Q))  # a rotation, not a reflection
    return (V @ Q.T) * factor + factor * np.array([3.0, -1.0, 2.0]), F


def tip_distances(V, F):
    """Heat-method distance from a tip (the vertex farthest from vertex 0: a tail, a leg or the
    head), relative to sqrt(area), (n,)."""
    solver = GeodesicSolver(V, F)
    return solver.from_vertex(int(np.argmax(solver.from_vertex(0)))) / sqrt_area(V, F)


def missing_part(V, F, rng, radius=MISSING_RADIUS):
    """A part missing, as on a broken specimen or a scan that did not reach it: every face with
    a vertex within ``radius`` sqrt(area) of a tip cut off (4-9% of the vertices; the rim left is
    closed by the engine when it is short). Measured only on the landmarks whose truth lies more
    than ``radius + 0.02`` from the tip."""
    return V, F[~(tip_distances(V, F)[F] < radius).any(axis=1)]


def stretched(V, F, rng, factors=(1.2, 1.0, 0.85)):
    """Other proportions, as of another individual: 20% longer along the mesh's principal axis,
    15% thinner along its third (distances change by up to 20%: not an isometry)."""
    centre = V.mean(axis=0)
    axes = np.linalg.svd(V - centre, full_matrices=False)[2]
    return centre + ((V - centre) @ axes.T * np.asarray(factors)) @ axes, F


def scan_like(V, F, rng, levels=2, sigma=0.005):
    """As a captured frame: the 5 holes of the holes row, then 16 times denser (midpoint
    subdivision twice: 80k vertices from 5k), then the noise row's noise relative to the edge
    length (sigma sqrt(area) / 2^levels: as rough)."""
    V, F = holes(V, F, rng)
    for _ in range(levels):
        V, F = subdivide_midpoint(V, F)
    return noise(V, F, rng, sigma / 2**levels)


PERTURBATIONS = {"clean": None, "noise 0.5%": noise, "5 holes": holes, "touching parts": contact,
                 "2000 vertices": coarser, "rotated, x1000": moved,
                 "stretched": stretched, "missing part": missing_part, "scan-like": scan_like}


def back_to_clean(xyz, perturbed_V, clean_V):
    """Undo a similarity between the perturbed and the clean vertices (identity when the same)."""
    if len(perturbed_V) != len(clean_V):
        return xyz
    a, b = perturbed_V - perturbed_V.mean(0), clean_V - clean_V.mean(0)
    s = np.sqrt((b ** 2).sum() / max((a ** 2).sum(), 1e-300))
    U, _, Wt = np.linalg.svd(a.T @ b)
    R = U @ Wt
    return (xyz - perturbed_V.mean(0)) @ R * s + clean_V.mean(0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("data", nargs="?", default=DEFAULT_DATA)
    ap.add_argument("--landmarks", type=int, default=100)
    ap.add_argument("--only", nargs="*", help="perturbations to run (default: all)")
    args = ap.parse_args()
    one_blas_thread()  # as ltmg transfer runs the engine (ltmg_core/threads.py)
    chosen = {k: v for k, v in PERTURBATIONS.items() if not args.only or k in args.only}
    params = Params()
    errors: dict[str, list] = {k: [] for k in chosen}
    seconds: dict[str, float] = {k: 0.0 for k in chosen}
    for case in tosca_cases(args.data):
        Vs, Fs, _ = read_mesh(case.source)
        source = prepare_mesh(Vs, Fs, params)
        vertices, rows = case_landmarks(case, Vs, Fs, args.landmarks, source.solver)
        plans = [plan_landmark(source, Landmark(f"L{k}", SurfacePoint.at_vertex(Vs, Fs, v)), params)
                 for k, v in enumerate(vertices)]
        for target_path in case.targets:
            Vt, Ft, _ = read_mesh(target_path)
            truth, _ = target_truth(case, target_path, rows)
            finder = ClosestPointFinder(Vt, Ft)
            for name, perturb in chosen.items():
                rng = np.random.default_rng(7)
                Vp, Fp = (Vt, Ft) if perturb is None else perturb(Vt, Ft, rng)
                Vp, Fp, _ = clean_mesh(Vp, Fp)
                t0 = time.perf_counter()
                session = TargetSession(source, prepare_mesh(Vp, Fp, params), params)
                answers = [session.transfer(p).point for p in plans]
                seconds[name] += time.perf_counter() - t0
                if perturb is stretched:
                    assert len(Vp) == len(Vt), "cleaning changed the stretched mesh's vertices"
                    points = [None if a is None else (a.face, a.bary) for a in answers]
                    strict, _ = landmark_errors(Vp, Fp, points, truth, None)
                    errors[name].append(strict)
                    print(f"{os.path.basename(target_path):14s} {name:16s} within 0.05 "
                          f"{summarize(strict)['within_0.05']:.0%}", flush=True)
                    continue
                xyz = np.array([a.xyz if a is not None else [np.nan] * 3 for a in answers])
                if perturb is moved:
                    xyz = back_to_clean(xyz, Vp, Vt)
                ok = np.isfinite(xyz).all(axis=1)
                faces, bary, _ = finder.query(np.where(ok[:, None], xyz, Vt[0]))
                points = [(int(f), b) if k else None for f, b, k in zip(faces, bary, ok, strict=True)]
                strict, _ = landmark_errors(Vt, Ft, points, truth, None)
                if perturb is missing_part:  # a landmark whose place was cut off has no right answer
                    strict = strict[tip_distances(Vt, Ft)[truth] > MISSING_RADIUS + 0.02]
                errors[name].append(strict)
                s = summarize(strict)
                print(f"{os.path.basename(target_path):14s} {name:16s} within 0.05 {s['within_0.05']:.0%}", flush=True)
    n_targets = len(next(iter(errors.values())))
    print("\n| targets | within 0.05 | within 0.10 | max | s/target |\n|---|---|---|---|---|")
    for name in chosen:
        s = summarize(np.concatenate(errors[name]))
        print(f"| {name} | {s['within_0.05']:.1%} | {s['within_0.1']:.1%} | {s['max']:.2f} | "
              f"{seconds[name] / n_targets:.1f} |")


if __name__ == "__main__":
    main()
