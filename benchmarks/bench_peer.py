"""Our engine and the best peer we know, on the same cases, in one run.

The peer is automatic orientation-aware functional maps with ZoomOut refinement from pyFM
(``pip install pyfmaps``, a benchmark-only dependency), with the settings of issue 4. Both map
the same 100 farthest-point-sampled landmarks per pair (the cases of ``ltmg evaluate``) and are
measured with the same exact geodesic errors. Each method runs in its own process, so its peak
RSS is its own. ``ours`` runs each case's targets as ``ltmg transfer`` does, with their routes
and second opinions through the family (``ltmg evaluate``'s run of the case, on the same
landmarks; each target's seconds include its share of them); ``ours-direct`` maps each target
alone (its direct map only, as ``ltmg transfer`` with one target), as the peer maps each pair.

    python benchmarks/bench_peer.py [DATA ...] [--landmarks 100] [--methods ours,ours-direct,peer] [--json OUT.json]
    python benchmarks/bench_peer.py ../shared/data/sumner --poses 04,05,06,07 --families cat,lion

DATA defaults to ``../shared/data/tosca-5k`` and ``../shared/data/sumner``. ``--poses`` sends
each pose family's first pose to the named poses instead of the next two (the far poses beyond
the evaluation cases); ``--families`` keeps only the named pose families.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import replace

import numpy as np

from ltmg_core import Params, read_mesh
from ltmg_core.evaluate import case_landmarks, detect_cases, evaluate_case, landmark_errors, summarize, target_truth
from ltmg_core.surface import SurfacePoint

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_DATA = [os.path.join(HERE, "..", "..", "shared", "data", d) for d in ("tosca-5k", "sumner")]


def _vertex_point(V, F, v):
    p = SurfacePoint.at_vertex(V, F, v)
    return p.face, p.bary


def run_ours(case, target_path, lm, Vs, Fs, source_prepared):
    """One target by its direct map alone: (Vt, Ft, points, seconds)."""
    from ltmg_core.prepare import prepare_mesh
    from ltmg_core.transfer import Landmark, TargetSession, plan_landmark

    params = Params()
    t0 = time.perf_counter()
    Vt, Ft, _ = read_mesh(target_path)
    target = prepare_mesh(Vt, Ft, params, os.path.basename(target_path))
    session = TargetSession(source_prepared, target, params)
    plans = [plan_landmark(source_prepared, Landmark(f"L{j}", SurfacePoint.at_vertex(Vs, Fs, v)), params)
             for j, v in enumerate(lm)]
    points = [None if r.point is None else (r.point.face, r.point.bary) for r in session.transfer_many(plans)]
    return Vt, Ft, points, time.perf_counter() - t0


def run_peer(case, target_path, lm):
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh
    from pyFM.refine.zoomout import mesh_zoomout_refine

    t0 = time.perf_counter()
    # pyFM's p2p_21 gives, for each vertex of mesh2, a vertex of mesh1: mesh1 is the target.
    mesh1 = TriMesh.load(target_path).process(k=150, intrinsic=True)
    mesh2 = TriMesh.load(case.source).process(k=150, intrinsic=True)
    model = FunctionalMapping(mesh1, mesh2)
    model.preprocess(n_descr=100, subsample_step=5, descr_type="WKS")
    model.fit(K=(30, 30), w_descr=1, w_lap=1e-2, w_dcomm=1e-1, w_orient=1)
    _, p2p = mesh_zoomout_refine(model.FM_12, model.mesh1, model.mesh2, nit=16, step=5, return_p2p=True)
    elapsed = time.perf_counter() - t0
    Vt, Ft, _ = read_mesh(target_path)
    return Vt, Ft, [_vertex_point(Vt, Ft, int(p2p[v])) for v in lm], elapsed


def select_cases(roots: list[str], poses: str | None, families: str | None) -> list:
    """The cases of ``ltmg evaluate`` in ``roots``, with pose families' targets replaced by the
    poses named in ``poses`` (comma-separated file stems) and only the ``families`` named."""
    cases = [case for root in roots for case in detect_cases(root)]
    if families:
        wanted = families.split(",")
        cases = [c for c in cases if c.kind != "poses" or any(c.set_name.startswith(w) for w in wanted)]
    if poses:
        chosen = []
        for c in cases:
            if c.kind == "poses":
                ext = os.path.splitext(c.source)[1]
                targets = [os.path.join(os.path.dirname(c.source), stem + ext) for stem in poses.split(",")]
                missing = [t for t in targets if not os.path.isfile(t)]
                if missing:
                    print(f"{c.set_name}: no {', '.join(map(os.path.basename, missing))}", file=sys.stderr)
                c = replace(c, targets=[t for t in targets if t not in missing])
            chosen.append(c)
        cases = chosen
    return cases


def method_main(method: str, cases: list, n: int, out_path: str) -> None:
    """One method over every case (runs in a child process)."""
    from ltmg_core.prepare import prepare_mesh
    from ltmg_core.threads import one_blas_thread

    if method != "peer":
        one_blas_thread()  # as ltmg transfer runs the engine; the peer keeps its default
    rows = []

    def add(case, target_path, secs, strict, forgiven):
        rows.append({"set": case.set_name, "target": os.path.basename(target_path), "seconds": secs,
                     "strict": np.asarray(strict).tolist(), "forgiven": np.asarray(forgiven).tolist()})
        print(f"{method:5s} {case.set_name:12s} {os.path.basename(target_path):14s} "
              f"strict<0.05 {np.mean(np.asarray(strict) <= 0.05):6.1%}  {secs:5.1f} s", file=sys.stderr)

    for case in cases:
        if method == "ours":  # as ltmg transfer runs a batch: ltmg evaluate's own run of the case
            for ev in evaluate_case(case, Params(), n):
                add(case, ev.target, ev.timings["total"], ev.strict, ev.forgiven)
            continue
        Vs, Fs, _ = read_mesh(case.source)
        source = prepare_mesh(Vs, Fs, Params(), os.path.basename(case.source)) if method == "ours-direct" else None
        lm, rows_k = case_landmarks(case, Vs, Fs, n)
        for target_path in case.targets:
            truth, mirror = target_truth(case, target_path, rows_k)
            if method == "ours-direct":
                Vt, Ft, points, secs = run_ours(case, target_path, lm, Vs, Fs, source)
            else:
                Vt, Ft, points, secs = run_peer(case, target_path, lm)
            strict, forgiven = landmark_errors(Vt, Ft, points, truth, mirror, os.path.basename(target_path))
            add(case, target_path, secs, strict, forgiven)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    with open(out_path, "w") as fh:
        json.dump({"rows": rows, "peak_rss_mb": peak_mb}, fh)


def table(results: dict) -> str:
    lines = ["| method | cases | strict <0.05 | <0.10 | flip-forgiven <0.05 | mean | max | s/target | peak RSS |",
             "|---|---|---|---|---|---|---|---|---|"]
    for method, data in results.items():
        sets = sorted({r["set"] for r in data["rows"]})
        for name in [*sets, "all"]:
            rows = [r for r in data["rows"] if name in ("all", r["set"])]
            s = summarize(np.concatenate([r["strict"] for r in rows]))
            f = summarize(np.concatenate([r["forgiven"] for r in rows]))
            secs = np.mean([r["seconds"] for r in rows])
            lines.append(f"| {method} | {name} ({len(rows)}) | {s['within_0.05']:.1%} | {s['within_0.1']:.1%} | "
                         f"{f['within_0.05']:.1%} | {s['mean']:.3f} | {s['max']:.3f} | {secs:.1f} | "
                         f"{data['peak_rss_mb']:.0f} MB |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="*", default=DEFAULT_DATA)
    ap.add_argument("--landmarks", type=int, default=100)
    ap.add_argument("--methods", default="ours,peer")
    ap.add_argument("--json", help="write the per-target errors and times here")
    ap.add_argument("--poses", help="pose families: these poses (e.g. 04,05) instead of the next two")
    ap.add_argument("--families", help="pose families: only these (e.g. cat,lion)")
    ap.add_argument("--_child", help=argparse.SUPPRESS)
    ap.add_argument("--_out", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._child:
        method_main(args._child, select_cases(args.data, args.poses, args.families), args.landmarks, args._out)
        return 0
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for method in args.methods.split(","):
            out = os.path.join(tmp, method + ".json")
            extra = [a for opt in ("poses", "families") if getattr(args, opt)
                     for a in (f"--{opt}", getattr(args, opt))]
            subprocess.run([sys.executable, __file__, *args.data, "--landmarks", str(args.landmarks), *extra,
                            "--_child", method, "--_out", out], check=True)
            with open(out) as fh:
                results[method] = json.load(fh)
    print(table(results))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh)
    return 0


if __name__ == "__main__":
    sys.exit(main())
