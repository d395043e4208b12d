"""Where the accuracy is lost: the engine's answers against the same localization from true nodes.

On pose families that share one triangulation (truth: vertex i is vertex i; the Sumner
families), for each case of ``ltmg evaluate`` (each family's first pose to the next two, 100
farthest-point-sampled landmarks), three answers per landmark, each measured as ``ltmg
evaluate`` does (exact geodesic error / sqrt(area), strict):

* engine: the answer of ``TargetSession`` (the direct map: no route through the family);
* map image: the vertex the refined map itself sends the landmark to
  (:meth:`TargetSession.map_image`), without the localization from the nodes around it;
* true anchors: the same localization (6.3) from the same nodes, each (matched feature point or
  anchor) placed at its true image instead of where the matching and the map put it (the same
  nodes are left out as unreliable).

What the engine loses against "true anchors" a better map could still win; what "true anchors"
loses is the localization's own (geodesic distances that the pose changes).

    python benchmarks/bench_ceiling.py [DATA ...] [--landmarks 100]    # about 2 minutes

DATA defaults to ``../shared/data/sumner``; targets that do not share the source's
triangulation are skipped (their anchors have no vertex truth).
"""

from __future__ import annotations

import argparse
import os
from dataclasses import replace

import numpy as np

from ltmg_core import Landmark, Params, SurfacePoint, prepare_mesh, read_mesh
from ltmg_core.evaluate import case_landmarks, detect_cases, landmark_errors, target_truth
from ltmg_core.shared_mesh import same_triangulation
from ltmg_core.surface import ClosestPointFinder
from ltmg_core.threads import one_blas_thread
from ltmg_core.transfer import TargetAnchors, TargetSession, plan_landmark

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_DATA = [os.path.join(HERE, "..", "..", "shared", "data", "sumner")]
ANSWERS = ("engine", "map image", "true anchors")


class TrueAnchorSession(TargetSession):
    """A session whose nodes (matched feature points and anchors) sit at their true images: the
    source's own vertex numbers, on a target with the source's triangulation."""

    def anchors(self) -> TargetAnchors | None:
        if self._anchors is None:
            found = super().anchors()
            if found is None:
                return None
            vertices = found.source_vertices.copy()
            self._anchors = replace(found, target_vertices=vertices, target_fields=self._target_fields(vertices))
        return self._anchors


def _errors(case, target_path, Vt, Ft, points, rows) -> np.ndarray:
    truth, mirror = target_truth(case, target_path, rows)
    strict, _ = landmark_errors(Vt, Ft, points, truth, mirror, os.path.basename(target_path))
    return strict


def measure(case, n_landmarks: int, params: Params) -> list[tuple[str, dict[str, np.ndarray]]]:
    """Strict errors of the three answers (module docstring) per target of one case."""
    Vs, Fs, _ = read_mesh(case.source)
    source = prepare_mesh(Vs, Fs, params, os.path.basename(case.source))
    lm_vertices, rows = case_landmarks(case, Vs, Fs, n_landmarks, source.solver if source.proxy is None else None)
    landmarks = [Landmark(f"L{j + 1}", SurfacePoint.at_vertex(Vs, Fs, v)) for j, v in enumerate(lm_vertices)]
    plans = [plan_landmark(source, lm, params) for lm in landmarks]
    out = []
    for target_path in case.targets:
        Vt, Ft, _ = read_mesh(target_path)
        if not same_triangulation(Vs, Fs, Vt, Ft):
            print(f"{os.path.basename(target_path)}: not the source's triangulation, skipped")
            continue
        target = prepare_mesh(Vt, Ft, params, os.path.basename(target_path))
        errors = {}
        for name, session_type in (("engine", TargetSession), ("true anchors", TrueAnchorSession)):
            session = session_type(source, target, params)
            results = session.transfer_many(plans)
            points = [None if r.point is None else (r.point.face, r.point.bary) for r in results]
            errors[name] = _errors(case, target_path, Vt, Ft, points, rows)
            if name == "engine":
                # The prepared target may have small holes closed (vertices added): its map
                # images are carried to the file's surface by their closest points.
                images = target.V[[session.map_image(lm.point) for lm in landmarks]]
                faces, bary, _ = ClosestPointFinder(Vt, Ft).query(images)
                errors["map image"] = _errors(case, target_path, Vt, Ft, list(zip(faces, bary, strict=True)), rows)
        out.append((os.path.basename(target_path), errors))
    return out


def _cell(e: np.ndarray) -> str:
    return f"{100 * np.mean(e < 0.05):.1f}% / {np.mean(e):.4f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="*", default=DEFAULT_DATA)
    ap.add_argument("--landmarks", type=int, default=100)
    args = ap.parse_args(argv)
    one_blas_thread()  # as ltmg transfer runs the engine (ltmg_core/threads.py)
    params = Params()
    print("strict share within 0.05 / mean error (exact geodesic / sqrt(area))\n")
    print("| set | target | " + " | ".join(ANSWERS) + " |")
    print("|---|---|" + "---|" * len(ANSWERS))
    pooled: dict[str, dict[str, list]] = {}
    for root in args.data:
        for case in detect_cases(root):
            if case.kind != "poses":
                continue
            for name, errors in measure(case, args.landmarks, params):
                cells = " | ".join(_cell(errors[a]) for a in ANSWERS)
                print(f"| {case.set_name} | {name} | {cells} |", flush=True)
                for a in ANSWERS:
                    pooled.setdefault(case.set_name, {}).setdefault(a, []).append(errors[a])
    for set_name, errors in pooled.items():
        print(f"| {set_name} | all | " + " | ".join(_cell(np.concatenate(errors[a])) for a in ANSWERS) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
