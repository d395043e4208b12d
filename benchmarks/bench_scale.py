"""Time and peak memory of one transfer (100 landmarks) as the target mesh grows.

The target is a bundled TOSCA cat subdivided 0, 1, 2... times (midpoint subdivision: same shape,
four times the triangles each time); the source is the 5k-vertex cat0. Each size runs in a fresh
process so that its peak RSS is its own.

    python benchmarks/bench_scale.py [--levels 0 1 2] [--source-level 0]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "resources" / "sample"
TARGET = os.environ.get("LTMG_BENCH_TARGET", "cat1")


def helpers_peak_rss_mb() -> float:
    """Peak RSS of this process's helper processes (heat solves, eigenbases), summed (Linux)."""
    from ltmg_core import eigen_helper, solve_helper

    total = 0.0
    for helper in (eigen_helper._shared.helper, solve_helper._shared.helper):
        if helper is None or not helper.alive():
            continue
        try:
            with open(f"/proc/{helper.pid}/status") as fh:
                total += next(int(line.split()[1]) for line in fh if line.startswith("VmHWM:")) / 1024
        except (OSError, StopIteration):
            pass
    return total


def run_one(level: int, source_level: int, n_landmarks: int) -> dict:
    import numpy as np

    from ltmg_core import Landmark, Params, SurfacePoint, clean_mesh, prepare_mesh, read_mesh
    from ltmg_core.evaluate import fps_landmarks
    from ltmg_core.geodesics import GeodesicSolver, sqrt_area
    from ltmg_core.map_samples import source_anchors
    from ltmg_core.mesh import subdivide_midpoint
    from ltmg_core.threads import one_blas_thread
    from ltmg_core.transfer import TargetSession, plan_landmark

    one_blas_thread()  # as ltmg transfer runs the engine (ltmg_core/threads.py)

    def load(name, lev):
        V, F, _ = read_mesh(SAMPLE / name)
        for _ in range(lev):
            V, F = subdivide_midpoint(V, F)
        V, F, _ = clean_mesh(V, F)
        return V, F

    p = Params()
    Vs, Fs = load("cat0.off", source_level)
    t0 = time.perf_counter()
    S = prepare_mesh(Vs, Fs, p, "source")
    source_anchors(S, p)
    t_source = time.perf_counter() - t0
    # landmarks spread on the source as given (its solver may be a proxy's)
    verts = fps_landmarks(GeodesicSolver(Vs, Fs) if S.proxy is not None else S.solver, np.arange(len(Vs)), n_landmarks)
    lms = [Landmark(f"L{j}", SurfacePoint.at_vertex(Vs, Fs, v)) for j, v in enumerate(verts)]
    plans = [plan_landmark(S, lm, p) for lm in lms]
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    Vt, Ft = load(TARGET + ".off", level)
    t_load = time.perf_counter() - t0
    T = prepare_mesh(Vt, Ft, p, "target")
    t1 = time.perf_counter()
    sess = TargetSession(S, T, p)
    results = sess.transfer_many(plans)
    t2 = time.perf_counter()
    ok = sum(r.status == "ok" for r in results)
    # Accuracy against the ground truth of the bundled pair: subdivision keeps the original
    # vertices (and their indices) and the surface, so the truth of cat1 still holds; errors are
    # measured exactly on the original target after projecting the answer onto it.
    from scipy.spatial import cKDTree

    from ltmg_core.evaluate import ExactDistances
    from ltmg_core.surface import ClosestPointFinder

    Vo, Fo, _ = read_mesh(SAMPLE / (TARGET + ".off"))
    scale = sqrt_area(Vo, Fo)
    vs = np.loadtxt(SAMPLE / "corres" / "cat0.vts", dtype=np.int64) - 1
    vt = np.loadtxt(SAMPLE / "corres" / (TARGET + ".vts"), dtype=np.int64) - 1
    Vs0, _, _ = read_mesh(SAMPLE / "cat0.off")
    truth_k = cKDTree(Vs0[vs]).query(Vs[verts])[1]
    finder, exact = ClosestPointFinder(Vo, Fo), ExactDistances(Vo, Fo)
    f, b, _ = finder.query(np.array([r.point.xyz for r in results]))
    err = np.array([exact.to_point(int(vt[k]), int(fi), bi) / scale for k, fi, bi in zip(truth_k, f, b, strict=True)])
    # One more landmark on the prepared target: the cost of an interactive edit.
    t3 = time.perf_counter()
    sess.transfer(plans[0])
    t_one = time.perf_counter() - t3
    return {
        "target_vertices": len(Vt), "source_vertices": len(Vs), "landmarks_ok": ok,
        "within_0.05": float(np.mean(err <= 0.05)), "within_0.10": float(np.mean(err <= 0.10)),
        "mean_error": float(err.mean()),
        "seconds": {"source_prepare": round(t_source, 3), "target_load": round(t_load, 3),
                    "target_prepare": round(t1 - t0 - t_load, 3), "transfer": round(t2 - t1, 3),
                    "all_in_per_target": round(t2 - t0, 3), "one_more_landmark": round(t_one, 4),
                    **{f"stage_{k}": round(v, 3) for k, v in {**T.timings, **sess.timings}.items()}},
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "peak_rss_before_target_mb": round(rss_before, 1),
        "helpers_peak_rss_mb": round(helpers_peak_rss_mb(), 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--levels", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--source-level", type=int, default=0)
    ap.add_argument("--landmarks", type=int, default=100)
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:
        print(json.dumps(run_one(args.one, args.source_level, args.landmarks)))
        return
    rows = []
    for lev in args.levels:
        out = subprocess.run([sys.executable, __file__, "--one", str(lev), "--source-level", str(args.source_level),
                              "--landmarks", str(args.landmarks)], capture_output=True, text=True,
                             env={**os.environ, "PYTHONPATH": str(ROOT)})
        if out.returncode != 0:
            print(out.stderr[-2000:], file=sys.stderr)
            continue
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        s = row["seconds"]
        print(f"target {row['target_vertices']:>7d} vertices: all-in {s['all_in_per_target']:6.2f} s "
              f"(prepare {s['target_prepare']:.2f}, transfer {s['transfer']:.2f}), one more landmark "
              f"{1000 * s['one_more_landmark']:.1f} ms, peak RSS {row['peak_rss_mb']:.0f} MB "
              f"(helper processes {row['helpers_peak_rss_mb']:.0f} MB), "
              f"{row['landmarks_ok']}/{args.landmarks} ok, {100 * row['within_0.05']:.0f}% within 0.05 "
              f"(mean {row['mean_error']:.3f})", flush=True)
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
