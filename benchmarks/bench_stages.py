"""Per-stage times of a transfer, per target and per landmark (as the paper's Table 1).

For every case of ``ltmg evaluate`` (100 farthest-point-sampled landmarks): the time of each
stage of preparing the target (geodesics, wave descriptor, feature points, graph, spectrum),
of matching it to the source (graph matching, IDW fields, map refinement) and of localizing
the landmarks, and how many heat-method solves the target took (the main cost, and a measure
of the work that does not vary from run to run as the times do). The work done once per
source (its preparation, the landmark plans, the anchors of the refined map, its left-right
symmetry) is listed apart, and so is the share of each target in the routes and second opinions
through the case's targets (:mod:`ltmg_core.family`), as ``ltmg transfer`` adds them to a batch
(not in the total). Then the interactive case: one more landmark placed on the source
of the first data set, transferred to all of its targets already prepared, with and without the
second opinions the app adds. The times vary from hour to hour on a shared machine (by up to
2x), so the run also times potpourri3d's heat solver on the first source, before and after:
its factorization and one solve, which the developers' guide gives for this machine (about 40
and 2 ms on 5k vertices), to tell a slow hour from slower code.

    python benchmarks/bench_stages.py [DATA ...] [--landmarks 100]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from functools import partial

import numpy as np
import potpourri3d as pp3d

from ltmg_core import Landmark, Params, SurfacePoint, eigen_helper, prepare_mesh, read_mesh, solve_helper
from ltmg_core.evaluate import detect_cases, fps_landmarks
from ltmg_core.family import kept_answers, reroute, second_opinion, through
from ltmg_core.geodesics import GeodesicSolver
from ltmg_core.map_repair import source_symmetry
from ltmg_core.map_samples import source_anchors
from ltmg_core.threads import one_blas_thread
from ltmg_core.transfer import TargetSession, plan_landmark

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_DATA = [os.path.join(HERE, "..", "..", "shared", "data", d) for d in ("tosca-5k", "sumner")]
PREPARE = ("load", "geodesics", "descriptor", "features", "graph", "spectrum", "simplify")
SESSION = ("match", "idw", "refine", "localize", "second opinion")


def _vertex_landmark(V, F, v, label):
    return Landmark(label, SurfacePoint.at_vertex(V, F, v))


def machine_speed(V: np.ndarray, F: np.ndarray) -> tuple[float, float]:
    """potpourri3d's heat solver on (V, F): ms to factor it and to solve one source (medians of
    3 and 20)."""
    factor, solve = [], []
    for _ in range(3):
        t0 = time.perf_counter()
        solver = pp3d.MeshHeatMethodDistanceSolver(V, F)
        factor.append(time.perf_counter() - t0)
    for v in np.linspace(0, len(V) - 1, 20).astype(int):
        t0 = time.perf_counter()
        solver.compute_distance(int(v))
        solve.append(time.perf_counter() - t0)
    return 1000 * float(np.median(factor)), 1000 * float(np.median(solve))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="*", default=DEFAULT_DATA)
    ap.add_argument("--landmarks", type=int, default=100)
    args = ap.parse_args(argv)
    one_blas_thread()  # as ltmg transfer runs the engine (ltmg_core/threads.py)
    params = Params()
    rows, sources, interactive = [], [], None
    reference = next(iter(detect_cases(args.data[0])), None) if args.data else None
    if reference is not None:
        V_ref, F_ref, _ = read_mesh(reference.source)
        speed_before = machine_speed(V_ref, F_ref)
    for root in args.data:
        for case in detect_cases(root):
            t0 = time.perf_counter()
            Vs, Fs, _ = read_mesh(case.source)
            source = prepare_mesh(Vs, Fs, params, os.path.basename(case.source))
            t_prepare = time.perf_counter() - t0
            solver = source.solver if source.proxy is None else GeodesicSolver(Vs, Fs)
            lm_vertices = fps_landmarks(solver, np.arange(len(Vs)), args.landmarks)
            # Once per source, as the engine does: landmark plans and the anchors of the map.
            t0 = time.perf_counter()
            plans = [plan_landmark(source, _vertex_landmark(Vs, Fs, v, f"L{j}"), params)
                     for j, v in enumerate(lm_vertices)]
            source_anchors(source, params)
            t_once = time.perf_counter() - t0
            # The left-right symmetry is found when a first target needs it (see
            # map_repair.source_symmetry); it is once per source, so it is timed here.
            t0 = time.perf_counter()
            source_symmetry(source, params)
            sources.append((case.set_name, os.path.basename(case.source), len(Vs), t_prepare, t_once,
                            time.perf_counter() - t0))
            family = []  # (prepared target, direct answers, map distortion)
            for target_path in case.targets:
                t0 = time.perf_counter()
                Vt, Ft, _ = read_mesh(target_path)
                t_load = time.perf_counter() - t0
                target = prepare_mesh(Vt, Ft, params, os.path.basename(target_path))
                session = TargetSession(source, target, params)
                family.append((target, session.transfer_many(plans), session.map_distortion))
                times = {"load": t_load, **target.timings, **session.timings, "total": time.perf_counter() - t0}
                # Heat solves on the target: its preparation and the session.
                rows.append((case.set_name, os.path.basename(target_path), len(Vt), times, target.solver.n_solves))
            if len(family) > 1:  # as ltmg transfer: routes and second opinions, shared out per target
                t0 = time.perf_counter()
                meshes = [f[0] for f in family]
                reroute([f[1] for f in family], [f[2] for f in family], meshes.__getitem__, params)
                per_target = (time.perf_counter() - t0) / len(family)
                for row in rows[-len(family):]:
                    row[3]["second opinion"] = per_target
            if interactive is None:
                interactive = (case, source, Vs, Fs)
    cols = [c for c in (*PREPARE, *SESSION) if any(c in r[3] for r in rows)]
    print("| set | target | vertices | " + " | ".join(cols) + " | total s | ms / landmark | heat solves |")
    print("|---|---|---|" + "---|" * len(cols) + "---|---|---|")
    for name, target, n, t, solves in rows:
        per_lm = 1000 * t.get("localize", 0.0) / args.landmarks
        print(f"| {name} | {target} | {n} | " + " | ".join(f"{t.get(c, 0.0):.2f}" for c in cols)
              + f" | {t['total']:.2f} | {per_lm:.1f} | {solves} |")
    print("\n| set | source | vertices | load + prepare s | plans + anchors s | symmetry s |")
    print("|---|---|---|---|---|---|")
    for name, src, n, t_prep, t_once, t_symmetry in sources:
        print(f"| {name} | {src} | {n} | {t_prep:.2f} | {t_once:.2f} | {t_symmetry:.2f} |")
    totals = np.array([r[3]["total"] for r in rows])
    print(f"\nall-in per target: median {np.median(totals):.2f} s, max {totals.max():.2f} s ({len(rows)} targets)")
    seconds = np.array([r[3]["total"] + r[3].get("second opinion", 0.0) for r in rows])
    print(f"with the routes and second opinions of a batch (ltmg_core.family): median {np.median(seconds):.2f} s, "
          f"max {seconds.max():.2f} s")
    helper = solve_helper.shared_helper()
    print("heat solves shared with the helper process (ltmg_core/solve_helper.py): "
          + (f"{helper.solved_by_helper} solved there" if helper is not None else "none (not used here)"))
    eigen = eigen_helper.shared_helper()
    print("eigenbases computed by the helper process (ltmg_core/eigen_helper.py): "
          + (f"{eigen.answered} of {len(rows) + len(sources)}" if eigen is not None else "none (not used here)"))
    if interactive is not None:
        case, source, Vs, Fs = interactive
        # Eight targets of the same kind as the first source (its pose family or TOSCA class).
        folder, base = os.path.split(case.source)
        stem = os.path.splitext(base)[0].rstrip("0123456789")
        others = sorted(f for f in os.listdir(folder) if f.startswith(stem) and f != base
                        and f.endswith(os.path.splitext(base)[1]))[:8]
        sessions = []
        first = plan_landmark(source, _vertex_landmark(Vs, Fs, 0, "first"), params)
        for name in others:
            Vt, Ft, _ = read_mesh(os.path.join(folder, name))
            session = TargetSession(source, prepare_mesh(Vt, Ft, params, name), params)
            session.transfer(first)  # matching and refinement happen here, before the timing
            sessions.append(session)
        # As the app: each target also reached through the one its second opinion goes through
        # (ltmg_core.family), every target's direct answer computed once and used for both.
        direct = [s.map_distortion for s in sessions]
        vias = [second_opinion(i, direct, params) for i in range(len(sessions))]
        legs = [None if m is None else TargetSession(sessions[m].target, sessions[i].target, params)
                for i, m in enumerate(vias)]
        for i, m in enumerate(vias):  # their maps, before the timing
            if m is not None:
                through(sessions[m].target, sessions[i].target, [sessions[m].transfer(first)], params, legs[i])
        rng = np.random.default_rng(0)
        spent, spent_opinions = [], []
        for k, v in enumerate(rng.choice(len(Vs), 20, replace=False)):
            t0 = time.perf_counter()
            plan = plan_landmark(source, _vertex_landmark(Vs, Fs, int(v), f"new{k}"), params)
            answers = [s.transfer(plan) for s in sessions]
            spent.append(time.perf_counter() - t0)
            for i, m in enumerate(vias):
                others = [] if m is None else [through(sessions[m].target, sessions[i].target, [answers[m]],
                                                       params, legs[i])]
                kept_answers(partial(list, answers[i:i + 1]), others, params)
            spent_opinions.append(time.perf_counter() - t0)
        print(f"one more landmark on {len(sessions)} prepared targets: median {1000 * np.median(spent):.0f} ms, "
              f"max {1000 * np.max(spent):.0f} ms (20 landmarks); with second opinions, median "
              f"{1000 * np.median(spent_opinions):.0f} ms, max {1000 * np.max(spent_opinions):.0f} ms")
    if reference is not None:
        after = machine_speed(V_ref, F_ref)
        print(f"this machine, this hour: potpourri3d factors {os.path.basename(reference.source)} ({len(V_ref)} "
              f"vertices) in {speed_before[0]:.0f} ms and solves one source in {speed_before[1]:.1f} ms before "
              f"the run, {after[0]:.0f} and {after[1]:.1f} ms after it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
